"""The NDJSON session log: one file per session, rotation without split lines, errors survived."""

from __future__ import annotations

import json
import os

from movitd.config import FileOutput
from movitd.protocol import Frame, Hello, decode
from movitd.sinks.file import FileSink
from movitd.stream import Streamer

from streaming_helpers import Seconds, free_udp_port, make_config, record, wait_for


def lines_of(paths) -> list[bytes]:
    return [line for p in paths for line in p.read_bytes().splitlines(keepends=True)]



def test_a_session_is_one_ndjson_file_named_by_start_time_and_session(tmp_path):
    folder = tmp_path / "sessions" / "nested"  # missing: created
    cfg = make_config(f"[{{type: file, path: {folder}, rotate_mb: 64}}]")
    streamer = Streamer(cfg, session=0xABCDEF01)
    streamer.start()
    for i in range(30):
        streamer.frame(record(i))
    streamer.close()
    files = sorted(folder.iterdir())
    assert len(files) == 1
    name = files[0].name
    assert name.startswith("movitd-20") and name.endswith("-abcdef01-000.ndjson"), name
    messages = [decode(line) for line in lines_of(files)]
    assert isinstance(messages[0], Hello)
    assert [m.seq for m in messages if isinstance(m, Frame)] == list(range(30))
    assert all(json.loads(line)["class"] for line in lines_of(files))


def test_rotation_starts_a_new_part_and_never_splits_a_line(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=4096 / 2**20), session=1)
    lines = [json.dumps({"class": "FRAME", "n": i, "pad": "x" * (i % 50)}).encode() + b"\n" for i in range(500)]
    for line in lines:
        sink.send(line)
    sink.close()
    assert len(sink.files) > 5 and sink.stats()["rotations"] == len(sink.files) - 1
    assert [p.name for p in sink.files] == sorted(p.name for p in sink.files)  # part 001, 002, ... sort in order
    assert all(p.stat().st_size <= 4096 for p in sink.files)
    assert lines_of(sink.files) == lines  # nothing lost, nothing split, in order


def test_close_writes_out_everything_queued(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=2)
    for i in range(3000):
        sink.send(b'{"n":%d}\n' % i)
    sink.close()
    assert len(lines_of(sink.files)) == 3000 and sink.stats()["lost"] == 0


def test_disk_full_is_reported_counted_and_writing_resumes_when_space_returns(tmp_path, caplog):
    clock = Seconds()
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=3, retry_s=0.05, clock=clock)
    full = sink.part_path(0)
    full.symlink_to("/dev/full")  # every write(2) to it fails with ENOSPC, as on a full SD card
    for i in range(5):
        sink.send(b'{"n":%d}\n' % i)
    assert wait_for(lambda: sink.stats()["lost"] == 5)
    assert "No space left on device" in caplog.text
    full.unlink()  # space again
    clock.t += 0.05  # the retry is due
    for i in range(5, 10):
        sink.send(b'{"n":%d}\n' % i)
    sink.close()
    assert [json.loads(line)["n"] for line in lines_of([full])] == [5, 6, 7, 8, 9]
    assert sink.stats()["errors"] >= 1 and sink.stats()["lost"] == 5


def test_folder_that_cannot_be_created_is_reported_not_raised(tmp_path, caplog):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the session folder should be")
    clock = Seconds()
    sink = FileSink(FileOutput(type="file", path=blocker / "sessions"), session=4, retry_s=0.05, clock=clock)
    sink.send(b'{"n":0}\n')
    assert wait_for(lambda: sink.stats()["lost"] == 1)
    assert "cannot open" in caplog.text
    blocker.unlink()  # someone fixes it
    clock.t += 0.05  # the retry is due
    sink.send(b'{"n":1}\n')
    sink.close()
    assert lines_of(sink.files) == [b'{"n":1}\n']


def test_a_line_cut_short_earlier_does_not_merge_with_the_next(tmp_path):
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=5)
    path = sink.part_path(0)
    path.write_bytes(b'{"n":0}\n{"n":1, "cut sh')  # the previous run died mid-line
    sink.send(b'{"n":2}\n')
    sink.close()
    assert path.read_bytes().splitlines()[-1] == b'{"n":2}'


def test_the_log_keeps_every_frame_while_the_network_receiver_is_down(tmp_path):
    port = free_udp_port()  # nobody listening
    cfg = make_config(f"[{{type: udp, host: 127.0.0.1, port: {port}, format: json}}, "
                      f"{{type: file, path: {tmp_path}, rotate_mb: 1}}]")
    streamer = Streamer(cfg)
    streamer.start()
    for i in range(200):
        streamer.frame(record(i))
    stats = streamer.stats()
    streamer.close()
    udp = next(v for k, v in stats["sinks"].items() if k.startswith("udp"))
    assert udp["refused"] > 0
    frames = [m for m in map(decode, lines_of(sorted(tmp_path.iterdir()))) if isinstance(m, Frame)]
    assert [f.seq for f in frames] == list(range(200))
    assert os.listdir(tmp_path)


def test_disk_full_while_reopening_does_not_stop_the_writer(tmp_path, monkeypatch):
    import errno

    import movitd.sinks.file

    clock = Seconds()
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=64), session=1, retry_s=0.05, clock=clock)
    part = sink.part_path(0)
    part.write_bytes(b'{"n":0}\n{"n":1, "cut')  # a line cut short by an earlier failure

    def full(f, b):
        raise OSError(errno.ENOSPC, "No space left on device")

    real_open = wrap_appends(monkeypatch, full)
    sink.send(b'{"n":2}\n')  # the reopen's newline hits the full disk
    assert wait_for(lambda: sink.stats()["lost"] == 1)
    monkeypatch.setattr(movitd.sinks.file, "open", real_open, raising=False)  # space is back
    clock.t += 0.05  # retry_s later: the next line may try again
    for i in range(3, 6):
        sink.send(b'{"n":%d}\n' % i)
    assert wait_for(lambda: sink.stats()["written"] == 3)
    sink.close()
    assert sink.stats()["written"] == 3 and sink.stats()["lost"] == 1
    assert part.read_bytes() == b'{"n":0}\n{"n":1, "cut\n{"n":3}\n{"n":4}\n{"n":5}\n'


def test_a_line_the_full_disk_took_only_part_of_is_cut_off_again(tmp_path, monkeypatch):
    from movitd.client import Receiver, session_messages

    clock = Seconds()
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=64), session=1, retry_s=0.05, clock=clock)
    lines = [b'{"class":"HEARTBEAT","v":1,"msg_seq":%d,"t_sent_ns":1,"state":"no-reference","frames":0}\n' % i
             for i in range(6)]
    full = [False]

    # the disk fills in the middle of a line: write(2) takes its first 10 bytes
    wrap_appends(monkeypatch, lambda f, b: f.write(b[:10]) if full[0] else f.write(b))
    sink.send(lines[0])
    assert wait_for(lambda: sink.stats()["written"] == 1)
    full[0] = True
    sink.send(lines[1])
    assert wait_for(lambda: sink.stats()["lost"] == 1)
    full[0] = False  # space again
    # time passes: the writer may still be setting its retry after the failure, so no one jump of the
    # clock is sure to land after that; a second a read is
    clock.step = 1.0
    for line in lines[2:]:
        sink.send(line)
    assert wait_for(lambda: sink.stats()["written"] == 5)
    sink.close()
    assert sink.part_path(0).read_bytes() == lines[0] + b"".join(lines[2:])
    rx = Receiver()
    assert [g.message.msg_seq for g in session_messages(sink.files, rx)] == [0, 2, 3, 4, 5] and not rx.rejected


def wrap_appends(monkeypatch, write):
    """Files the sink opens for appending get `write(real_file, data)` in place of theirs; returns open."""
    import builtins

    import movitd.sinks.file

    class Wrapped:
        def __init__(self, f):
            self.f = f

        def write(self, b):
            return write(self.f, b)

        def fileno(self):
            return self.f.fileno()

        def close(self):
            self.f.close()

    real_open = builtins.open
    monkeypatch.setattr(movitd.sinks.file, "open", lambda path, mode="r", **kw:
                        Wrapped(real_open(path, mode, **kw)) if "a" in mode else real_open(path, mode, **kw),
                        raising=False)
    return real_open


def test_the_status_document_counts_every_line_a_full_disk_lost(tmp_path):
    from movitd.status import sink_counters

    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the session folder should be")
    sink = FileSink(FileOutput(type="file", path=blocker / "sessions"), session=6, retry_s=60)
    for i in range(50):
        sink.send(b'{"n":%d}\n' % i)
    assert wait_for(lambda: sink.stats()["lost"] == 50)
    sink.close()
    counted = sink_counters({"sinks": {sink.description: sink.stats()}})[sink.description]
    assert counted["failed"] + counted["dropped"] == 50 and counted["failed"] == 1, counted
