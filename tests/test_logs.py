"""Logs go to the journal when systemd connected stderr to it, to stderr otherwise."""

import logging
import os

import pytest

from movitd import logs


def test_journal_stream_is_believed_only_when_stderr_is_that_stream(tmp_path):
    with open(tmp_path / "stream", "w") as f:
        st = os.fstat(f.fileno())
        assert logs.stderr_is_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}, f)
        # inherited by a child whose stderr went elsewhere (a shell under systemd-run --pty)
        assert not logs.stderr_is_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"}, f)
        assert not logs.stderr_is_journal({}, f)
        assert not logs.stderr_is_journal({"JOURNAL_STREAM": "garbage"}, f)


def test_under_systemd_records_go_to_the_journal_with_their_fields(monkeypatch):
    journal = pytest.importorskip("systemd.journal", reason="systemd-python is not installed")
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", [])
    monkeypatch.setattr(logs, "stderr_is_journal", lambda env=None: True)
    handler = logs.setup()
    assert isinstance(handler, journal.JournalHandler)
    sent = []
    handler.send = lambda MESSAGE, **fields: sent.append((MESSAGE, fields))  # instead of journald's socket
    logging.getLogger("movitd").error("frame %d could not be processed", 17, extra={"FRAME": 17})
    message, fields = sent[-1]
    assert message == "movitd: frame 17 could not be processed"
    assert fields["FRAME"] == 17 and fields["PRIORITY"] == "3" and fields["SYSLOG_IDENTIFIER"] == "movitd"


def test_outside_systemd_records_go_to_stderr(monkeypatch):
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", [])
    handler = logs.setup(env={})
    assert type(handler) is logging.StreamHandler and handler.formatter._fmt == logs.STDERR_FORMAT
