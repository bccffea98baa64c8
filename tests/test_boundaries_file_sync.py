"""The session file's flush policy and its counts, on a clock the test moves: fdatasync once SYNC_S (1 s)
has passed since the last, exactly 1 s included, and never sooner; a failed fdatasync counted once and
said, writing going on; the bytes and lines written, what stats() names; the defaults the README
states (retry every 2 s, a sync a second, a megabyte of rotate_mb is 2**20 bytes); a failed write
said in full, and the recovery said once."""

from __future__ import annotations

import errno
import logging

import pytest

from movitd.config import FileOutput
from movitd.sinks import file as file_module
from movitd.sinks.file import DEFAULT_QUEUE, RETRY_S, SYNC_S, FileSink

from streaming_helpers import Seconds, wait_for
from test_file_sink import wrap_appends

# a line through the writer thread takes milliseconds; 5 s is generous on a loaded machine, and short of
# bench/mutation.py's time limit for these tests (a mutant that never writes fails here, not times out)
WAIT_S = 5.0


@pytest.fixture
def synced(monkeypatch):
    """The fdatasync calls the sink makes (then the real one)."""
    calls = []
    real = file_module.os.fdatasync

    def fdatasync(fd):
        calls.append(fd)
        return real(fd)

    monkeypatch.setattr(file_module.os, "fdatasync", fdatasync)
    return calls


def test_the_defaults_are_a_retry_every_2_s_a_sync_a_second_and_minutes_of_queue():
    assert (RETRY_S, SYNC_S, DEFAULT_QUEUE) == (2.0, 1.0, 10_000)


def test_rotate_mb_is_in_mebibytes(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=3), session=1)
    sink.close()
    assert sink.rotate_bytes == 3 * 2**20


def test_the_file_is_synced_once_a_second_has_passed_since_the_last_sync(tmp_path, synced):
    clock = Seconds(100.0)
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=1, clock=clock)
    for k, t in enumerate((100.0, 100.5, 100.999)):
        clock.t = t
        sink.send(b'{"n":%d}\n' % k)
        assert wait_for(lambda: sink.stats()["written"] == k + 1, WAIT_S)
    assert synced == [] and sink.stats()["syncs"] == 0
    clock.t = 101.0  # exactly SYNC_S after the sink started
    sink.send(b'{"n":3}\n')
    assert wait_for(lambda: sink.stats()["syncs"] == 1, WAIT_S)
    clock.t = 101.5
    sink.send(b'{"n":4}\n')
    assert wait_for(lambda: sink.stats()["written"] == 5, WAIT_S)
    assert sink.stats()["syncs"] == 1 and len(synced) == 1
    sink.close()
    stats = sink.stats()
    assert stats["written"] == 5 and stats["bytes"] == 5 * 8 and stats["errors"] == 0


def test_a_failed_fdatasync_is_counted_once_each_said_and_writing_goes_on(tmp_path, monkeypatch, caplog):
    def fails(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(file_module.os, "fdatasync", fails)
    clock = Seconds(100.0)
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=1, clock=clock)
    with caplog.at_level(logging.WARNING, logger="movitd.sinks.file"):
        for k in range(3):
            clock.t += 1.0
            sink.send(b'{"n":%d}\n' % k)
            assert wait_for(lambda: sink.stats()["errors"] == k + 1, WAIT_S)
        sink.close()
    stats = sink.stats()
    assert stats["written"] == 3 and stats["syncs"] == 0 and stats["errors"] == 3 and stats["lost"] == 0
    assert [r.getMessage() for r in caplog.records][0] == f"file {tmp_path}: fdatasync failed: [Errno 5] Input/output error"


def test_stats_name_the_file_being_written_and_the_queue(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=1)
    assert sink.stats()["file"] is None
    sink.send(b'{"n":0}\n')
    assert wait_for(lambda: sink.stats()["written"] == 1, WAIT_S)
    stats = sink.stats()
    assert stats["file"] == str(sink.part_path(0)) and stats["dropped_queue"] == 0 and stats["queued"] == 0
    sink.close()


def test_a_short_write_is_said_in_full_and_the_recovery_once(tmp_path, monkeypatch, caplog):
    short = [True]
    wrap_appends(monkeypatch, lambda f, b: f.write(b[:3]) if short[0] else f.write(b))
    clock = Seconds(100.0)
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=1, clock=clock, retry_s=0.5)
    with caplog.at_level(logging.INFO, logger="movitd.sinks.file"):
        sink.send(b'{"n":0}\n')
        assert wait_for(lambda: sink.stats()["lost"] == 1, WAIT_S)
        short[0] = False
        clock.step = 1.0  # time passes (past retry_s)
        for k in (1, 2):
            sink.send(b'{"n":%d}\n' % k)
        assert wait_for(lambda: sink.stats()["written"] == 2, WAIT_S)
        sink.close()
    said = [r.getMessage() for r in caplog.records]
    assert f"file {tmp_path}: write failed: short write (3 of 8 bytes); line lost" in said
    assert said.count(f"file {tmp_path}: writing again") == 1
