"""The session file's close: a failure there (the card gone at the last fsync) is said, with the
system's reason, and never raised into the daemon's shutdown or a rotation."""

from __future__ import annotations

import errno
import logging

from movitd.config import FileOutput
from movitd.sinks import file as file_module
from movitd.sinks.file import FileSink


def test_a_close_that_fails_is_said_with_the_reason_and_not_raised(tmp_path, caplog, monkeypatch):
    sink = FileSink(FileOutput(type="file", path=tmp_path), session=1)
    sink.send(b'{"n":0}\n')

    def gone(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(file_module.os, "fsync", gone)
    with caplog.at_level(logging.WARNING, logger="movitd.sinks.file"):
        sink.close()
    said = [r.getMessage() for r in caplog.records]
    assert said == [f"file {tmp_path}: closing failed: [Errno 5] Input/output error"]
    assert sink.stats()["written"] == 1


def test_a_rotation_whose_close_fails_goes_on_into_the_next_part(tmp_path, caplog, monkeypatch):
    sink = FileSink(FileOutput(type="file", path=tmp_path, rotate_mb=16 / 2**20), session=1)
    fails = [1]

    def once(fd, real=file_module.os.fsync):
        if fails[0]:
            fails[0] = 0
            raise OSError(errno.EIO, "Input/output error")
        return real(fd)

    monkeypatch.setattr(file_module.os, "fsync", once)
    for i in range(3):
        sink.send(b'{"n":%d, "p":1}\n' % i)  # 15 bytes: one a part
    sink.close()
    assert [p.read_bytes() for p in sink.files] == [b'{"n":%d, "p":1}\n' % i for i in range(3)]
    assert sum("closing failed" in r.getMessage() for r in caplog.records) == 1
