"""File sink: the session log, NDJSON (one JSON message per line), one file per session, rotated.

This is the record that survives a dead network link. Lines are written and flushed by a
thread, so an SD card pausing for garbage collection cannot stall tracking; the queue is long
(DEFAULT_QUEUE lines, minutes of frames) so only a disk stalled that long drops anything, and
that is counted. A missing folder is created; a full disk or a permission error is reported,
the line is counted as lost, and writing resumes as soon as the disk takes data again.

Flush and fsync policy (README, "Session files"): each line is one write(2), unbuffered, so a
crash or kill -9 loses only the lines still queued in the process and at most cuts the last one
short; the file is fdatasync'ed at most once per SYNC_S (and at rotation and close), so a power
cut loses at most about that much of what the kernel had not yet written back.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from ..config import FileOutput
from .base import QueuedWriter, RateLimitedLog

log = logging.getLogger(__name__)

DEFAULT_QUEUE = 10_000
RETRY_S = 2.0
SYNC_S = 1.0  # a power cut loses at most about this much; each sync costs the card a journal commit


class FileSink:
    format = "json"

    def __init__(self, cfg: FileOutput, session: int = 0, queue: int = DEFAULT_QUEUE, wall_clock=time.time,
                 clock=time.monotonic, retry_s: float = RETRY_S, sync_s: float = SYNC_S):
        self.cfg = cfg
        self.folder = Path(cfg.path)
        self.description = f"file {self.folder}"
        self.rotate_bytes = int(cfg.rotate_mb * 1024 * 1024)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(wall_clock()))
        self.stem = f"movitd-{stamp}-{session & 0xFFFFFFFF:08x}"
        self.clock = clock
        self.retry_s = retry_s
        self.sync_s = sync_s
        self._synced_at = clock()
        self._log = RateLimitedLog(log)
        self._file = None
        self._part = 0
        self._size = 0
        self._retry_at = 0.0
        self.path: Path | None = None  # the file being written
        self.files: list[Path] = []  # all files of this session, in order
        # lost = errors (each failed open or write loses its line) + not_ready (lines while it waits to retry)
        self.counters = {"written": 0, "bytes": 0, "errors": 0, "not_ready": 0, "lost": 0, "rotations": 0, "syncs": 0}
        self._writer = QueuedWriter(f"movitd-file {self.folder}", queue, self._write)
        self._writer.start()

    def send(self, message: bytes) -> None:
        self._writer.put(message)

    def part_path(self, part: int) -> Path:
        """File `part` of this session: parts sort in the order they were written."""
        return self.folder / f"{self.stem}-{part:03d}.ndjson"

    # --- writer thread ---

    def _open(self) -> bool:
        if self._file is not None:
            return True
        if self.clock() < self._retry_at:
            self.counters["not_ready"] += 1  # lost without a failure of its own: /status counts it dropped
            return False
        path = self.part_path(self._part)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._file = open(path, "ab", buffering=0)
            self._size = path.stat().st_size
            if self._size and not _ends_with_newline(path):
                self._file.write(b"\n")  # a line cut short by an earlier failure stays on its own line
                self._size += 1
        except OSError as e:
            self._close_file()
            self.counters["errors"] += 1
            self._retry_at = self.clock() + self.retry_s
            self._log.warning("open", f"{self.description}: cannot open {path}: {e}; lines lost until it can (retry every {self.retry_s:g} s)")
            return False
        self.path = path
        if path not in self.files:
            self.files.append(path)
        self._log.recovered("open", f"{self.description}: writing {path}")
        return True

    def _write(self, line: bytes) -> None:
        if self._size + len(line) > self.rotate_bytes and self._size > 0 and self._file is not None:
            self._close_file()
            self._part += 1
            self.counters["rotations"] += 1
        if not self._open():
            self.counters["lost"] += 1
            return
        try:
            # unbuffered: one write(2) per line, so a crash or power cut loses at most the line in flight
            n = self._file.write(line)
            if n != len(line):
                raise OSError(f"short write ({n} of {len(line)} bytes)")
        except OSError as e:
            self.counters["errors"] += 1
            self.counters["lost"] += 1
            self._log.warning("write", f"{self.description}: write failed: {e}; line lost")
            self._cut_back()
            self._close_file()
            self._retry_at = self.clock() + self.retry_s
            return
        self._size += n
        self.counters["written"] += 1
        self.counters["bytes"] += n
        self._log.recovered("write", f"{self.description}: writing again")
        if self.clock() - self._synced_at >= self.sync_s:
            self._sync()

    def _cut_back(self) -> None:
        """A full disk took part of a line: cut it off, so only a crash can leave a cut-short line."""
        try:
            os.ftruncate(self._file.fileno(), self._size)
        except OSError:
            pass  # then the reopen's newline puts the fragment on a line of its own

    def _sync(self) -> None:
        """What is written so far onto the card, so a power cut loses at most the last SYNC_S."""
        self._synced_at = self.clock()
        try:
            os.fdatasync(self._file.fileno())
        except OSError as e:
            self.counters["errors"] += 1
            self._log.warning("sync", f"{self.description}: fdatasync failed: {e}")
            return
        self.counters["syncs"] += 1

    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            try:
                os.fsync(f.fileno())
                f.close()
            except OSError as e:
                self._log.warning("close", f"{self.description}: closing failed: {e}")

    def stats(self) -> dict:
        return {**self.counters, "dropped_queue": self._writer.dropped, "queued": len(self._writer),
                "file": str(self.path) if self.path else None}

    def close(self) -> None:
        self._writer.close(timeout_s=5.0)
        self._close_file()


def _ends_with_newline(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"
