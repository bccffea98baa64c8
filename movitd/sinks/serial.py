"""Serial sink: binary messages, COBS-framed with a 0x00 delimiter, written by a thread.

The tracking loop only appends to a bounded queue (oldest dropped, counted). The writer thread
owns the port: a missing device at boot or a USB adapter pulled mid-session is reported and
reopened with exponential back-off (capped at 5 s) while new messages are dropped and counted,
since positions from seconds ago are worse than none for a robot moving now.

Every connection starts with the session's HELLO (docs/protocol.md §5): a receiver on the line
alone must never see a FRAME it cannot name. What the session sent before the port first
opened waits in the queue when it begins with the HELLO; otherwise (a reconnect, or a HELLO the
queue dropped) the line takes nothing until the Streamer's next HELLO, which the sink asks for
(`wants_hello`; the Streamer sends one at its next tick, a new number on every output).
"""

from __future__ import annotations

import logging
import threading
import time

import serial

from ..backoff import Backoff
from ..config import SerialOutput
from ..protocol import HELLO, serial_frame
from .base import Delivery, QueuedWriter, RateLimitedLog

log = logging.getLogger(__name__)

BACKOFF_START_S = 0.1
BACKOFF_MAX_S = 5.0
FIRST_OPEN_S = 1.0  # what a session sends within this of its first message waits for the port's first open


class SerialSink:
    format = "binary"
    required = True  # the gesture computer's link: health is degraded while it delivers nothing

    def __init__(self, cfg: SerialOutput, write_timeout_s: float | None = None, serial_factory=serial.Serial):
        self.cfg = cfg
        self.description = f"serial {cfg.port} {cfg.baud} baud"
        # time to send the whole queue at this baud, at least 50 ms: a stalled line fails fast
        self.write_timeout_s = write_timeout_s if write_timeout_s is not None else max(0.05, cfg.queue * 100 * 10 / cfg.baud)
        self._factory = serial_factory
        self._log = RateLimitedLog(log)
        self.delivery = Delivery()
        self._port: serial.Serial | None = None
        self._connected = threading.Event()
        self._stop = threading.Event()
        self._resync = False  # a write was cut short: start the next one with a delimiter
        self._backoff = Backoff(BACKOFF_START_S, BACKOFF_MAX_S)
        self._ever_open = False
        # the session's first message, not the sink's construction: a reload builds the session (camera,
        # tracker, a full collection of the old one's garbage) between the two, seconds on a loaded Pi
        self._first_sent: float | None = None
        self._await_hello = False  # this connection has not had its HELLO yet: nothing else goes first
        self.wants_hello = False  # read by the Streamer: send a HELLO now
        self.counters = {"sent": 0, "bytes": 0, "dropped_disconnected": 0, "dropped_no_hello": 0,
                         "write_timeouts": 0, "errors": 0, "reconnects": 0}
        self._writer = QueuedWriter(f"movitd-serial {cfg.port}", cfg.queue, self._write, idle=self._ensure_open,
                                   idle_s=0.1)
        self._writer.start()  # after the assignment: the thread uses self._writer

    def send(self, message: bytes) -> None:
        is_hello = len(message) > 4 and message[4] == HELLO
        if self._first_sent is None:
            self._first_sent = time.monotonic()
        if not self._connected.is_set():
            if not self._ever_open and time.monotonic() - self._first_sent < FIRST_OPEN_S:
                # the session's first messages, sent while the port opens: they wait for it
                self._writer.put(serial_frame(message))
                return
            self.counters["dropped_disconnected"] += 1  # the writer thread keeps trying to reopen
            self.delivery.failed(self.delivery.reason or "port not open")
            return
        if self._await_hello:
            if not is_hello:
                self.counters["dropped_no_hello"] += 1
                return
            self._await_hello = self.wants_hello = False
        self._writer.put(serial_frame(message))

    def wait_open(self, timeout_s: float) -> bool:
        """Block until the port is open (for start-up checks and tests); False on timeout."""
        return self._connected.wait(timeout_s)

    # --- writer thread ---

    def _ensure_open(self) -> bool:
        if self._port is not None:
            return True
        if self._stop.is_set():
            return False
        try:
            port = self._factory(self.cfg.port, self.cfg.baud, timeout=0, write_timeout=self.write_timeout_s,
                                 exclusive=True)
        except (serial.SerialException, OSError, ValueError) as e:
            self.counters["errors"] += 1
            delay = self._backoff.next()
            self._log.warning("open", f"{self.description}: cannot open: {e}; retrying in {delay:.1f} s "
                              f"(back-off up to {BACKOFF_MAX_S:g} s), messages dropped meanwhile")
            self.delivery.failed(f"cannot open: {e}")
            self._stop.wait(delay)
            return False
        self._port = port
        self._backoff.reset()
        self._resync = True
        if self.counters["errors"] or self.counters["reconnects"]:
            self.counters["reconnects"] += 1
        # what waits is fresh only before the first open, and only if the HELLO heads it
        first = self._first_sent
        fresh = not self._ever_open and first is not None and time.monotonic() - first < FIRST_OPEN_S
        if not (fresh and self._writer.keep_if(_is_hello_frame)):
            self._writer.clear()
            self._await_hello = self.wants_hello = True
        self._ever_open = True
        self._connected.set()
        self._log.recovered("open", f"{self.description}: open")
        log.info("%s: open", self.description)
        return True

    def _write(self, frame: bytes) -> None:
        if not self._ensure_open():
            return
        data = b"\x00" + frame if self._resync else frame
        try:
            n = self._port.write(data)
        except serial.SerialTimeoutException:
            self.counters["write_timeouts"] += 1
            self._resync = True
            self._log.warning("timeout", f"{self.description}: write timed out (reader too slow or line stalled); "
                              "message dropped")
            self.delivery.failed("write timed out: nobody reads the line, or it stalled")
            return
        except (serial.SerialException, OSError) as e:
            self.counters["errors"] += 1
            self._log.warning("lost", f"{self.description}: port lost: {e}; reopening")
            self.delivery.failed(f"port lost: {e}")
            self._drop_port()
            return
        self._resync = False
        self.delivery.ok()
        self.counters["sent"] += 1
        self.counters["bytes"] += n or len(data)

    def _drop_port(self) -> None:
        self._connected.clear()
        port, self._port = self._port, None
        try:
            if port is not None:
                port.close()
        except (serial.SerialException, OSError):
            pass

    def stats(self) -> dict:
        return {**self.counters, "dropped_queue": self._writer.dropped, "queued": len(self._writer),
                "connected": self._connected.is_set()}

    def close(self) -> None:
        self._stop.set()
        self._writer.close()
        self._drop_port()


def _is_hello_frame(frame: bytes) -> bool:
    """A COBS frame of a HELLO: the type byte is the message's 5th (a HELLO's first run is longer than 5)."""
    return len(frame) > 5 and frame[0] > 5 and frame[5] == HELLO
