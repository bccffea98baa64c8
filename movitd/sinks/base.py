"""The sink seam. A sink must never block or raise into the tracking loop: it counts and logs.

Sinks receive messages already encoded by the Streamer (movitd/stream.py), in the encoding they
ask for, so a record goes through json.dumps once however many JSON sinks there are.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable, Literal, Protocol

Format = Literal["json", "binary"]
log = logging.getLogger(__name__)


class Sink(Protocol):
    description: str  # for logs: "udp 127.0.0.1:5005 json"
    format: Format  # the encoding this sink wants from the Streamer

    def send(self, message: bytes) -> None:
        """Queue or send one encoded message; failures are counted and rate-limited in the log, never raised."""
        ...

    def stats(self) -> dict:
        """Counters for the status line and health endpoint (sent, dropped, errors, ...)."""
        ...

    def close(self) -> None: ...


class RateLimitedLog:
    """Logs the first failure of a kind at once, then at most one summary per `interval_s`.

    A receiver that is down makes every send fail; 40 warnings a second would drown the log.
    """

    def __init__(self, logger: logging.Logger, interval_s: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self.logger, self.interval_s, self.clock = logger, interval_s, clock
        self._last: dict[str, float] = {}  # last report per kind
        self._seen: dict[str, float] = {}  # last occurrence per kind, reported or not
        self._suppressed: collections.Counter[str] = collections.Counter()

    def warning(self, kind: str, message: str, exc_info: bool = False, **extra) -> None:
        """`exc_info`: the lines that are logged carry the traceback of the exception being handled."""
        now = self.clock()
        self._seen[kind] = now
        last = self._last.get(kind)
        if last is not None and now - last < self.interval_s:
            self._suppressed[kind] += 1
            return
        more = self._suppressed.pop(kind, 0)
        suffix = f" ({more} more since the last report)" if more else ""
        self._last[kind] = now
        self.logger.warning("%s%s", message, suffix, exc_info=exc_info, extra=extra or None)

    def recovered(self, kind: str, message: str, quiet_s: float = 0.0) -> None:
        """Log a recovery once, if the failure had been reported and has not recurred for `quiet_s`.

        `quiet_s` matters where failures alternate with successes (UDP to a closed port: every
        other send is refused), which is not a recovery."""
        if kind in self._last and self.clock() - self._seen.get(kind, 0.0) >= quiet_s:
            del self._last[kind]
            self._suppressed.pop(kind, None)
            self.logger.info("%s", message)


class Delivery:
    """Whether an output gets its messages through to the receiver: what health reports per output.

    The sink calls `ok` for each message that left and `failed` for each that did not, two stores
    each (O(1) per message, no lock: the health thread reads plain floats). A success counts as a
    delivery only once successes have run `quiet_s` without a failure: UDP to a port nobody listens on has every
    other send accepted (the kernel reports the ICMP refusal on the next one), which delivers
    nothing. So a run of successes counts from its `quiet_s`-th second on: its first datagram,
    taken before the refusal came back, was never proof of a receiver."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, quiet_s: float = 1.0):
        self.clock = clock
        self.quiet_s = quiet_s
        self.started = clock()
        self.last_ok: float | None = None
        self.last_fail: float | None = None
        self.reason = ""
        self._clean_since: float | None = None  # the first success after the last failure

    def ok(self) -> None:
        now = self.clock()
        pending = self._clean_since
        if pending is None:
            self._clean_since = now
        elif now - pending >= self.quiet_s:
            self.last_ok = now

    def failed(self, reason: str) -> None:
        self.reason = reason
        self.last_fail = self.clock()
        self._clean_since = None

    def problem(self, timeout_s: float, now: float | None = None) -> tuple[float, str] | None:
        """None while delivering; else (since when nothing was delivered, monotonic s; why).

        Not delivering = a failure since the last delivery, and that delivery (or the start) more
        than `timeout_s` ago. An output that was sent nothing is not blamed (the loop's own
        health says why nothing was sent)."""
        now = self.clock() if now is None else now
        last_ok, last_fail = self.last_ok, self.last_fail
        since = self.started if last_ok is None else last_ok
        if last_fail is None or last_fail < since or now - since < timeout_s:
            return None
        return since, self.reason


class QueuedWriter:
    """A bounded queue drained by one daemon thread: `put` never blocks, the oldest item is dropped.

    Used by sinks whose writes can block (a serial line, an SD card under load). `write` runs on the
    thread and may block or raise; exceptions are the caller's to catch inside `write`.
    """

    def __init__(self, name: str, maxlen: int, write: Callable[[bytes], None], idle: Callable[[], None] | None = None,
                 idle_s: float = 0.5):
        self._queue: collections.deque[bytes] = collections.deque()
        self._maxlen = maxlen
        self._write = write
        self._idle = idle
        self._idle_s = idle_s
        self._cond = threading.Condition()
        self._closing = False
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> "QueuedWriter":
        self._thread.start()
        return self

    def put(self, item: bytes) -> None:
        with self._cond:
            if len(self._queue) >= self._maxlen:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(item)
            self._cond.notify()

    def clear(self) -> int:
        """Drop everything waiting (stale after a reconnect); returns how many, counted as dropped."""
        with self._cond:
            n = len(self._queue)
            self._queue.clear()
            self.dropped += n
            return n

    def __len__(self) -> int:
        return len(self._queue)

    def keep_if(self, first: Callable[[bytes], bool]) -> bool:
        """Keep what waits if `first` holds for its oldest item, else drop it all (counted); True if kept."""
        with self._cond:
            if self._queue and first(self._queue[0]):
                return True
            self.dropped += len(self._queue)
            self._queue.clear()
            return False

    def _run(self) -> None:
        if self._idle is not None:
            self._idle()
        while True:
            with self._cond:
                if not self._queue and not self._closing:
                    self._cond.wait(self._idle_s)
                if self._closing and not self._queue:
                    return
                item = self._queue.popleft() if self._queue else None
            try:
                if item is None:
                    if self._idle is not None:
                        self._idle()
                    continue
                self._write(item)
            except Exception:  # a sink's bug must not silently stop its writer for the session
                log.exception("writer thread %s: unexpected error; going on", self._thread.name)

    def close(self, timeout_s: float = 2.0) -> None:
        """Let the thread write what is queued (up to `timeout_s`), then stop it."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout_s)
