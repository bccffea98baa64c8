"""The Streamer: what the service calls to send frames, state changes and keep-alives to every sink.

One Streamer per daemon session. It numbers every message (`msg_seq`) and a reload's new Streamer
continues the number where the old one stopped (`first_msg_seq`): the counter belongs to the
daemon process, so a receiver fed by two outputs sees the old session's late copies as older
messages, not as new ones (docs/protocol.md §7). It encodes each message once per
encoding in use, hands the bytes to the sinks and keeps the periodic messages going (HELLO every
5 s for receivers that start late, HEARTBEAT at 1 Hz while no limb or single has been tracked for a
second, whether frames flow or not: that is when the robot has no positions and must still hear why).
Every message reads the clock as it is encoded, so `t_sent_ns` and FRAME latencies say when that
message left, not when the batch it belongs to began. None of its per-frame methods raise or
block: a broken output is a counter, not a stopped tracker.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Callable

from . import __version__
from .config import Config, MarkersConfig, UdpOutput
from .protocol import MAX_MESSAGE, Encoder, Heartbeat, Hello, Status, config_digest, load_key, longest_messages
from .records import FrameRecord
from .sinks import make_sinks
from .sinks.base import Delivery, RateLimitedLog, Sink

log = logging.getLogger(__name__)

HELLO_INTERVAL_NS = 5_000_000_000
HEARTBEAT_INTERVAL_NS = 1_000_000_000


class Streamer:
    def __init__(self, cfg: Config, sinks: list[Sink] | None = None, clock: Callable[[], int] = time.monotonic_ns,
                 session: int | None = None, first_msg_seq: int = 0):
        # the key first: refuse to start before any output is opened
        key = load_key(cfg.auth.key_file) if cfg.auth.key_file is not None else None
        self.session = session if session is not None else int.from_bytes(os.urandom(4), "little")
        self.sinks: list[Sink] = make_sinks(cfg.outputs, session=self.session) if sinks is None else list(sinks)
        self.clock = clock
        self.limbs = tuple(cfg.markers.bracelets)
        self.singles = tuple(cfg.markers.singles)
        self.digest = config_digest(digest_source(cfg.markers))
        self.fps = cfg.camera.fps
        self.authenticated = key is not None
        self.encoder = Encoder(self.limbs, self.singles, key)
        self._formats = tuple(sorted({s.format for s in self.sinks}))
        self._asks_hello = tuple(s for s in self.sinks if hasattr(s, "wants_hello"))
        self._warn_fragmented(cfg, key is not None)
        self._log = RateLimitedLog(log)
        self._first_msg_seq = self._msg_seq = first_msg_seq  # the process's count: a reload passes it on
        self._frames = 0
        self._errors = 0
        self._state: str | None = None  # the last STATUS sent; HEARTBEATs say "starting" before the first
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
        self._state = "starting"  # the camera is being opened (issue 12: documented, was never sent)
        # its own clock read: "after the HELLO" must be visible in t_sent_ns (issue 12)
        self._send(Status(self._next_seq(), self.clock(), self._state, ""))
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
            if _tracks_anything(record):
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
            # a serial line that (re)connected takes nothing before a HELLO (sinks/serial.py)
            if now - self._last_hello >= HELLO_INTERVAL_NS or any(s.wants_hello for s in self._asks_hello):
                self._hello(now)
                now = self.clock()  # the HEARTBEAT that may follow is encoded after the HELLO went out
            if now - self._last_tracked >= HEARTBEAT_INTERVAL_NS and now - self._last_heartbeat >= HEARTBEAT_INTERVAL_NS:
                self._last_heartbeat = now
                self._send(Heartbeat(self._next_seq(), now, self._state or "starting", self._frames))
        except Exception as e:
            self._errors += 1
            self._log.warning("tick", f"periodic message failed: {e!r}")

    def status(self, state: str, detail: str = "") -> None:
        """Report a state change ("starting", "tracking", "camera-lost", ...); repeats are not resent."""
        if state == self._state:
            return
        self._state = state
        try:
            self._send(Status(self._next_seq(), self.clock(), state, detail))
        except Exception as e:
            self._errors += 1
            self._log.warning("status", f"STATUS failed: {e!r}")

    def sink_names(self) -> list[str]:
        """Each sink's description, numbered where two are alike: the names status and health use."""
        names: list[str] = []
        for s in self.sinks:
            name, i = s.description, 2
            while name in names:
                name, i = f"{s.description} #{i}", i + 1
            names.append(name)
        return names

    def deliveries(self) -> list[tuple[str, Delivery]]:
        """The outputs health requires to deliver (the gesture computer's links: udp and serial)."""
        return [(name, s.delivery) for name, s in zip(self.sink_names(), self.sinks)
                if getattr(s, "required", False) and isinstance(getattr(s, "delivery", None), Delivery)]

    def stats(self) -> dict:
        sinks: dict[str, dict] = {}
        for name, s in zip(self.sink_names(), self.sinks):
            try:
                sinks[name] = s.stats()
            except Exception as e:
                sinks[name] = {"stats_error": repr(e)}
        return {"session": f"{self.session:08x}", "state": self._state or "starting",
                "messages": self._msg_seq - self._first_msg_seq,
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

    @property
    def next_msg_seq(self) -> int:
        """The `msg_seq` the next message takes; a reload's new Streamer starts from it."""
        return self._msg_seq

    # --- internals ---

    def _warn_fragmented(self, cfg: Config, keyed: bool) -> None:
        """A JSON FRAME above one Ethernet datagram is sent in IP fragments: one lost fragment loses the frame."""
        json_udp = [s for s in self.sinks if s.format == "json" and isinstance(getattr(s, "cfg", None), UdpOutput)]
        if not json_udp:
            return
        sizes = message_sizes(cfg, keyed)
        if sizes["frame_json"] > MAX_MESSAGE:
            for s in json_udp:
                log.warning("%s: JSON FRAMEs for %d limbs and %d singles can reach %d bytes, above %d (one "
                            "Ethernet datagram): they travel in IP fragments and a lost fragment loses the frame; "
                            "format: binary sends %d bytes (docs/protocol.md §3)", s.description, len(self.limbs),
                            len(self.singles), sizes["frame_json"], MAX_MESSAGE, sizes["frame_binary"])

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
        """Fan one message out; the caller read the clock for its `t_sent_ns` just before."""
        self._fan_out({fmt: self.encoder.encode(message, fmt) for fmt in self._formats})

    def _fan_out(self, encoded: dict[str, bytes]) -> None:
        for s in self.sinks:
            try:
                s.send(encoded[s.format])
            except Exception as e:  # sinks promise not to raise; a bug in one must not starve the others
                self._errors += 1
                self._log.warning(f"sink {s.description}", f"{s.description}: send raised {e!r}")


def message_sizes(cfg: Config, keyed: bool) -> dict[str, int]:
    """The longest FRAME (JSON, binary) and HELLO (binary) this config can send (protocol.longest_messages)."""
    return longest_messages({name: b.ids for name, b in cfg.markers.bracelets.items()},
                            {name: m.id for name, m in cfg.markers.singles.items()}, keyed, f"movitd {__version__}")


def _tracks_anything(record: FrameRecord) -> bool:
    """A position the robot can use: a valid limb or single (which implies a valid reference)."""
    return any(o.valid for objects in (record.limbs, record.singles) for o in objects.values())


def digest_source(markers: MarkersConfig) -> dict:
    """The marker configuration exactly as docs/protocol.md §2.6 spells it for the HELLO digest.

    Built field by field rather than with dataclasses.asdict so that a new config key changes the
    digest only when the recipe in the document says so (tests/test_protocol.py checks both).
    """
    r = markers.reference
    if r.ids is None:  # one flat marker: the form of 1.0, so a commissioned digest stays valid
        reference: dict = {"id": r.id, "size_mm": float(r.size_mm)}
    else:  # a rigid body: every key of its layout, defaults filled in, null where unset
        reference = {"ids": list(r.ids), "layout": r.layout, "size_mm": float(r.size_mm),
                     "fold_deg": float(r.fold_deg), "columns": r.columns,
                     "spacing_mm": None if r.spacing_mm is None else float(r.spacing_mm)}
    return {
        "dictionary": markers.dictionary,
        "reference": reference,
        "bracelets": {name: {"ids": list(b.ids), "diameter_mm": float(b.diameter_mm),
                             "face_size_mm": None if b.face_size_mm is None else float(b.face_size_mm),
                             "thickness_mm": float(b.thickness_mm)}
                      for name, b in markers.bracelets.items()},
        "singles": {name: {"id": m.id, "size_mm": float(m.size_mm)} for name, m in markers.singles.items()},
    }
