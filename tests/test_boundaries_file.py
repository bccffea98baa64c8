"""The session log at its edges: a file that reaches rotate_mb exactly, the byte beyond it, and the
retry after a failed write (on a clock the test moves)."""

from __future__ import annotations

from movitd.config import FileOutput
from movitd.sinks.file import FileSink

from streaming_helpers import Seconds, wait_for

WAIT_S = 5.0  # a line through the writer takes milliseconds: generous, and short of bench/mutation.py's limit



def test_a_part_may_reach_rotate_mb_exactly_and_the_next_byte_starts_a_new_one(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=100 / 2**20), session=1)
    assert sink.rotate_bytes == 100
    sink.send(b"a" * 59 + b"\n")
    sink.send(b"b" * 39 + b"\n")  # 60 + 40 = 100: exactly the limit, same part
    sink.send(b"c\n")  # 102: a new part
    sink.close()
    assert [p.stat().st_size for p in sink.files] == [100, 2]
    assert sink.stats()["rotations"] == 1 and sink.files[1].name.endswith("-001.ndjson")


def test_a_line_longer_than_rotate_mb_gets_a_part_of_its_own_and_an_empty_part_is_never_left(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=10 / 2**20), session=1)
    sink.send(b"x" * 30 + b"\n")  # into the empty first part: no rotation before it
    sink.send(b"y\n")
    sink.close()
    assert [p.stat().st_size for p in sink.files] == [31, 2]
    assert sink.stats()["rotations"] == 1 and sink.files[0].name.endswith("-000.ndjson")


def test_after_a_failed_write_lines_are_lost_without_a_retry_until_retry_s_has_passed(tmp_path):
    clock = Seconds()
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=2, retry_s=2.0, clock=clock)
    sink.part_path(0).symlink_to("/dev/full")  # every write fails with ENOSPC
    for i in range(3):
        sink.send(b'{"n":%d}\n' % i)
    assert wait_for(lambda: sink.stats()["lost"] == 3, WAIT_S)
    assert sink.stats()["errors"] == 1  # one failed write; the next two waited for the retry
    clock.t += 1.99
    sink.send(b'{"n":3}\n')
    assert wait_for(lambda: sink.stats()["lost"] == 4, WAIT_S)
    assert sink.stats()["errors"] == 1
    clock.t += 0.01
    sink.send(b'{"n":4}\n')
    assert wait_for(lambda: sink.stats()["lost"] == 5, WAIT_S)
    assert sink.stats()["errors"] == 2  # retried on time, and failed again
    sink.close()
    assert sink.stats()["written"] == 0


def test_parts_are_named_by_session_in_8_hex_digits(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=0x1_0000_00AB, wall_clock=lambda: 0.0)
    assert sink.part_path(0).name == "movitd-19700101T000000Z-000000ab-000.ndjson"
    assert sink.part_path(12).name.endswith("-012.ndjson")
    sink.close()


def test_a_one_byte_part_rotates_like_any_other(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=10 / 2**20), session=1)
    sink.send(b"\n")
    sink.send(b"x" * 9 + b"\n")  # 1 + 10 > 10
    sink.close()
    assert [p.stat().st_size for p in sink.files] == [1, 10]


def test_a_clock_that_starts_at_zero_writes_the_first_line_at_once(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=1, clock=Seconds(0.0))
    sink.send(b'{"n":0}\n')
    sink.close()
    assert sink.stats()["written"] == 1 and sink.stats()["lost"] == 0


def test_appending_to_a_part_that_ends_its_last_line_adds_nothing_between(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=1)
    sink.part_path(0).write_bytes(b'{"n":0}\n')  # an earlier run of the same second and session
    sink.send(b'{"n":1}\n')
    sink.close()
    assert sink.part_path(0).read_bytes() == b'{"n":0}\n{"n":1}\n'
    assert sink.stats()["bytes"] == 8 and sink.stats()["written"] == 1


def test_writing_again_after_a_failure_is_said_once(tmp_path, caplog):
    import logging

    caplog.set_level(logging.INFO, logger="movitd.sinks.file")
    clock = Seconds()
    blocker = tmp_path / "x"
    blocker.write_text("a file where the folder should be")
    sink = FileSink(FileOutput(type="file", path=blocker / "s"), session=1, retry_s=2.0, clock=clock)
    sink.send(b"1\n")
    assert wait_for(lambda: sink.stats()["lost"] == 1, WAIT_S)
    blocker.unlink()
    clock.t += 2.0
    sink.send(b"2\n")
    sink.close()
    said = [r.getMessage() for r in caplog.records]
    assert said[0].startswith(f"file {blocker / 's'}: cannot open {sink.part_path(0)}: ")
    assert said[0].endswith("; lines lost until it can (retry every 2 s)")
    assert said[1:] == [f"file {blocker / 's'}: writing {sink.part_path(0)}"]
