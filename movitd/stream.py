"""The Streamer: what the service calls to send frames, state changes and keep-alives to every sink.

One Streamer per daemon session. It numbers every message (`msg_seq`), encodes each once per
encoding in use, hands the bytes to the sinks and keeps the periodic messages going (HELLO every
5 s for receivers that start late, HEARTBEAT at 1 Hz while nothing is tracked). None of its
per-frame methods raise or block: a broken output is a counter, not a stopped tracker.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from typing import Callable

from . import __version__
from .config import Config
from .protocol import Encoder, Heartbeat, Hello, Status, config_digest, load_key
from .records import FrameRecord
from .sinks import make_sinks
from .sinks.base import RateLimitedLog, Sink

log = logging.getLogger(__name__)

HELLO_INTERVAL_NS = 5_000_000_000
HEARTBEAT_INTERVAL_NS = 1_000_000_000


class Streamer:
    def __init__(self, cfg: Config, sinks: list[Sink] | None = None, clock: Callable[[], int] = time.monotonic_ns,
                 session: int | None = None):
        # the key first: refuse to start before any output is opened
        key = load_key(cfg.auth.key_file) if cfg.auth.key_file is not None else None
        self.session = session if session is not None else int.from_bytes(os.urandom(4), "little")
        self.sinks: list[Sink] = make_sinks(cfg.outputs, session=self.session) if sinks is None else list(sinks)
        self.clock = clock
        self.limbs = tuple(cfg.markers.bracelets)
        self.singles = tuple(cfg.markers.singles)
        self.digest = config_digest(dataclasses.asdict(cfg.markers))
        self.fps = cfg.camera.fps
        self.authenticated = key is not None
        self.encoder = Encoder(self.limbs, self.singles, key)
        self._formats = tuple(sorted({s.format for s in self.sinks}))
        self._log = RateLimitedLog(log)
        self._msg_seq = 0
        self._frames = 0
        self._errors = 0
        self._state = "starting"
        self._started = False
        self._closed = False
        self._last_hello = self._last_heartbeat = self._last_tracked = 0

    # --- the service's calls ---

    def start(self) -> None:
        """Announce the session (HELLO) to every sink."""
        self._started = True
        now = self.clock()
        self._last_tracked = now  # the first HEARTBEAT comes a second after start if nothing is tracked
        self._hello(now)
        log.info("streaming session %08x to %s (digest %s%s)", self.session,
                 ", ".join(s.description for s in self.sinks) or "no outputs", self.digest,
                 ", HMAC-tagged" if self.authenticated else "")

    def frame(self, record: FrameRecord) -> None:
        """Send one frame record to every sink. Never raises, never blocks."""
        try:
            now = self.clock()
            seq = self._next_seq()
            enc = self.encoder
            encoded = {fmt: (enc.frame_binary if fmt == "binary" else enc.frame_json)(record, seq, now)
                       for fmt in self._formats}
            self._frames += 1
            if record.reference.valid or any(o.valid for o in record.limbs.values()):
                self._last_tracked = now
        except Exception as e:  # a record the encoder cannot handle is a bug to report, not a crash
            self._errors += 1
            self._log.warning("encode", f"cannot encode frame {getattr(record, 'seq', '?')}: {e!r}")
            return
        self._fan_out(encoded)

    def tick(self) -> None:
        """Periodic messages; call at least every 100 ms."""
        if not self._started or self._closed:
            return
        try:
            now = self.clock()
            if now - self._last_hello >= HELLO_INTERVAL_NS:
                self._hello(now)
            if now - self._last_tracked >= HEARTBEAT_INTERVAL_NS and now - self._last_heartbeat >= HEARTBEAT_INTERVAL_NS:
                self._last_heartbeat = now
                self._send(Heartbeat(self._next_seq(), now, self._state, self._frames))
        except Exception as e:
            self._errors += 1
            self._log.warning("tick", f"periodic message failed: {e!r}")

    def status(self, state: str, detail: str = "") -> None:
        """Report a state change ("tracking", "no-reference", "camera-lost", ...); repeats are not resent."""
        if state == self._state:
            return
        self._state = state
        try:
            self._send(Status(self._next_seq(), self.clock(), state, detail))
        except Exception as e:
            self._errors += 1
            self._log.warning("status", f"STATUS failed: {e!r}")

    def stats(self) -> dict:
        sinks: dict[str, dict] = {}
        for s in self.sinks:
            name = s.description
            i = 2
            while name in sinks:
                name, i = f"{s.description} #{i}", i + 1
            try:
                sinks[name] = s.stats()
            except Exception as e:
                sinks[name] = {"stats_error": repr(e)}
        return {"session": f"{self.session:08x}", "state": self._state, "messages": self._msg_seq,
                "frames": self._frames, "errors": self._errors, "sinks": sinks}

    def close(self) -> None:
        """Say "stopped" and close every sink (file sinks write out what is queued)."""
        if self._closed:
            return
        if self._started:
            self.status("stopped", "")
        self._closed = True
        for s in self.sinks:
            try:
                s.close()
            except Exception as e:
                log.warning("%s: close failed: %r", s.description, e)

    # --- internals ---

    def _next_seq(self) -> int:
        seq = self._msg_seq & 0xFFFFFFFF
        self._msg_seq += 1
        return seq

    def hello_message(self, now: int | None = None) -> Hello:
        return Hello(self._msg_seq & 0xFFFFFFFF, self.session, self.clock() if now is None else now, self.digest,
                     self.fps, f"movitd {__version__}", self.limbs, self.singles)

    def _hello(self, now: int) -> None:
        self._last_hello = now
        hello = self.hello_message(now)
        self._next_seq()
        self._send(hello)

    def _send(self, message: Hello | Heartbeat | Status) -> None:
        self._fan_out({fmt: self.encoder.encode(message, fmt) for fmt in self._formats})

    def _fan_out(self, encoded: dict[str, bytes]) -> None:
        for s in self.sinks:
            try:
                s.send(encoded[s.format])
            except Exception as e:  # sinks promise not to raise; a bug in one must not starve the others
                self._errors += 1
                self._log.warning(f"sink {s.description}", f"{s.description}: send raised {e!r}")
