"""Session files as a researcher finds them after a crash: every line parses but a cut-short last one.

The reader (movitd.client.session_messages) skips a last line without its newline and says so;
`kill -9` at random moments, 20 times, leaves files that parse up to the last second before it.
"""

import logging
from pathlib import Path

from movitd.client import Receiver, session_messages

GOLDEN = Path(__file__).parent / "golden" / "json.ndjson"


def golden_lines():
    return [line + b"\n" for line in GOLDEN.read_bytes().splitlines() if line.strip()]


def test_a_cut_short_last_line_is_skipped_and_said(tmp_path, caplog):
    lines = golden_lines()
    path = tmp_path / "s.ndjson"
    path.write_bytes(b"".join(lines[:3]) + lines[3][:40])
    rx = Receiver()
    caplog.set_level(logging.WARNING, logger="movitd")
    got = list(session_messages(path, rx))
    assert [g.message.msg_seq for g in got] == [7, 0]  # line 2 is line 1 tagged: a duplicate
    assert rx.rejected == {"cut-short": 1}
    assert any("last line (4, 40 bytes) was cut short" in r.getMessage() for r in caplog.records)


def test_a_bad_line_inside_a_file_is_counted_as_corruption_with_its_line_number(tmp_path, caplog):
    lines = golden_lines()
    path = tmp_path / "s.ndjson"
    path.write_bytes(lines[2] + b'{"class":"FRAME","v":1,"seq":\n' + lines[3])
    rx = Receiver()
    caplog.set_level(logging.WARNING, logger="movitd")
    got = list(session_messages([path], rx))
    assert [type(g.message).__name__ for g in got] == ["Hello", "Frame"]
    assert sum(rx.rejected.values()) == 1 and "cut-short" not in rx.rejected
    assert any(f"{path}:2: bad line skipped" in r.getMessage() for r in caplog.records)


def test_a_whole_file_reads_without_a_warning(tmp_path, caplog):
    path = tmp_path / "s.ndjson"
    path.write_bytes(b"".join(golden_lines()))
    caplog.set_level(logging.WARNING, logger="movitd")
    rx = Receiver()
    assert len(list(session_messages(path, rx))) == 4 and not rx.rejected
    assert not caplog.records
