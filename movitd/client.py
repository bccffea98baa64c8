"""The receiving side, for the gesture computer: decoded messages from UDP or serial, with counters.

Depends on the standard library only (pyserial for serial), never on OpenCV or numpy::

    from movitd.client import Receiver, udp_messages
    rx = Receiver()
    for got in udp_messages(5005, receiver=rx):
        if isinstance(got.message, Frame) and not got.late:
            positions = got.message.by_name()   # name -> Tracked(valid, pos_mm, ...)

Loss and reordering come from `msg_seq` (see docs/protocol.md, "Loss and reordering"). The
daemon's `msg_seq` runs on across a configuration reload's new session, so one window serves two
outputs (UDP and serial) even when the slower one still delivers the old session's last messages
after the new session's HELLO: they are older numbers, duplicates of copies already taken. Latency
capture→send is measured by the daemon and carried in every FRAME; capture→receive is only
meaningful when sender and receiver read the same CLOCK_MONOTONIC (same machine), so it is
computed only when asked (`same_clock=True`, `listen --same-clock`).
"""

from __future__ import annotations

import collections
import logging
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

from .backoff import Backoff
from .protocol import (Deframer, Frame, Heartbeat, Hello, Message, ProtocolError, Status, Unknown, cobs_decode,
                       decode)

log = logging.getLogger(__name__)

WINDOW = 64  # messages: how late a message may arrive and still count as reordered, not as a restart
HALF = 1 << 31


@dataclass(frozen=True)
class Received:
    message: Message
    t_recv_ns: int  # receiver's CLOCK_MONOTONIC
    late: bool  # arrived after a newer message (reordered); a position in it is already stale
    session: int | None = None  # the HELLO session this message belongs to (None before any HELLO)


class SeqTracker:
    """Counts lost, reordered and duplicate messages from a 32-bit wrapping sequence number.

    A gap counts as lost at once; a late arrival inside the window turns one "lost" into one
    "reordered". A number far behind the newest seen means the sender restarted.
    """

    def __init__(self, window: int = WINDOW):
        self.window = window
        self.highest: int | None = None
        self._seen = 0  # bit i: highest - i was received
        self.received = self.lost = self.reordered = self.duplicates = self.restarts = 0

    def reset(self) -> None:
        self.highest = None
        self._seen = 0

    def is_newer(self, seq: int) -> bool:
        """Ahead of every number seen so far (or nothing seen yet)."""
        return self.highest is None or 0 < (seq - self.highest) & 0xFFFFFFFF < HALF

    def within(self, seq: int) -> bool:
        """Not newer than the highest seen and fewer than `window` behind it: a duplicate or a late arrival."""
        if self.highest is None:
            return False
        behind = (self.highest - seq) & 0xFFFFFFFF
        return behind < self.window

    def update(self, seq: int, restart_allowed: bool = True) -> str:
        """"new", "late", "duplicate", "restart" — or "replay" for a number far behind when restarts
        are not allowed (a receiver with a key), which leaves the books untouched."""
        if self.highest is None:
            self.highest, self._seen = seq, 1
            self.received += 1
            return "new"
        ahead = (seq - self.highest) & 0xFFFFFFFF
        if ahead == 0:
            self.duplicates += 1
            return "duplicate"
        if ahead < HALF:
            self.lost += ahead - 1
            self._seen = ((self._seen << ahead) | 1) & ((1 << self.window) - 1)
            self.highest = seq
            self.received += 1
            return "new"
        behind = (1 << 32) - ahead
        if behind < self.window:
            if self._seen >> behind & 1:
                self.duplicates += 1
                return "duplicate"
            self._seen |= 1 << behind
            self.lost -= 1
            self.reordered += 1
            self.received += 1
            return "late"
        if not restart_allowed:
            return "replay"
        self.restarts += 1
        self.highest, self._seen = seq, 1
        self.received += 1
        return "restart"

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0


class Receiver:
    """Decodes messages and keeps the link's books: HELLO, loss, reordering, latency, rejects."""

    def __init__(self, key: bytes | None = None, same_clock: bool = False, window: int = WINDOW,
                 clock: Callable[[], int] = time.monotonic_ns):
        self.key = key
        self.same_clock = same_clock
        self.clock = clock
        self.seq = SeqTracker(window)
        self.hello: Hello | None = None
        self.sessions = 0  # sessions announced by a HELLO, reloads and restarts alike
        self._session_start: int | None = None  # msg_seq of the current session's first HELLO seen
        self._previous: Hello | None = None  # the session a reload replaced: names its late messages
        self._past_sessions: collections.deque[int] = collections.deque(maxlen=16)
        self.digest_changes = 0
        self.frames = 0
        self.frame_gaps = 0  # camera frames the daemon skipped (FRAME.seq gaps among in-order frames)
        self._last_frame_seq: int | None = None
        self._last_frame_msg_seq = 0
        self._received_at_frame = 0
        self.stale_hellos = 0  # HELLOs of sessions that had ended: dropped
        self.rejected: collections.Counter[str] = collections.Counter()
        self.unknown = 0
        self.state: str | None = None
        self.send_latency_us = _Stat()
        self.recv_latency_us = _Stat()  # only with same_clock

    def feed(self, data: bytes, t_recv_ns: int | None = None) -> Received | None:
        """One datagram / deframed serial message; None if it was rejected, a duplicate or unknown."""
        t_recv = self.clock() if t_recv_ns is None else t_recv_ns
        try:
            msg = decode(data, self.key, self.hello.names if self.hello else None)
            straggler = self._is_from_previous_session(msg)  # of the session a reload replaced
            if straggler and not isinstance(msg, Hello):
                msg = decode(data, self.key, self._previous.names)  # its objects by its own HELLO's names
        except ProtocolError as e:
            self.rejected[_reason(str(e))] += 1
            log.debug("rejected: %s", e)
            return None
        if isinstance(msg, Hello) and msg.session in self._past_sessions and \
                (self.hello is None or msg.session != self.hello.session) and not self.seq.within(msg.msg_seq):
            # an ended session's HELLO (a slower output's copy, or a replay) never moves the window: only
            # one numbered within it is taken, as a late copy (docs/protocol.md §7.1), with or without a key
            self.stale_hellos += 1
            return None
        if straggler:
            session = self._previous.session
        elif isinstance(msg, Hello):
            session = self._on_hello(msg)
        else:
            session = self.hello.session if self.hello else None
        # with a key, a number far behind is a replay until a HELLO announces a new session: it must
        # not move the window, or the genuine messages after it would count as a burst of loss
        order = self.seq.update(msg.msg_seq, restart_allowed=self.key is None)
        if order == "duplicate":
            return None
        if order == "replay":
            self.rejected["replay"] += 1
            return None
        if isinstance(msg, Unknown):
            self.unknown += 1
            return None
        late = order == "late"
        if isinstance(msg, Frame):
            self.frames += 1
            self.send_latency_us.add(msg.send_latency_us)
            if self.same_clock:
                self.recv_latency_us.add((t_recv - msg.t_capture_ns) / 1000)
            if not late:
                # a seq gap is frames the daemon dropped only if every message numbered between the two
                # FRAMEs arrived; across link loss it is not known how many of them were FRAMEs (§7)
                if self._last_frame_seq is not None and msg.seq > self._last_frame_seq + 1 and \
                        (msg.msg_seq - self._last_frame_msg_seq) & 0xFFFFFFFF == self.seq.received - self._received_at_frame:
                    self.frame_gaps += msg.seq - self._last_frame_seq - 1
                self._last_frame_seq, self._last_frame_msg_seq = msg.seq, msg.msg_seq
                self._received_at_frame = self.seq.received
        elif isinstance(msg, (Status, Heartbeat)) and not late:  # a late one's state is already stale
            self.state = msg.state
        return Received(msg, t_recv, late, session)

    def _on_hello(self, msg: Hello) -> int:
        """A HELLO of the current session, or of a session never seen: a reload's or a restart's.

        A reload's session continues `msg_seq` (its HELLO is newer than everything seen), so the
        window goes on and the old session's late copies stay duplicates or late messages. Only a
        HELLO that is not newer -- the daemon process restarted and counts from 0 -- resets it."""
        if self.hello is not None and msg.session == self.hello.session:
            if msg.digest != self.hello.digest:
                self.digest_changes += 1
            self.hello = msg
            return msg.session
        self.sessions += 1
        if self.seq.is_newer(msg.msg_seq):  # a reload (or the first HELLO heard)
            self._previous = self.hello
        else:  # a restart: numbers from 0 again, nothing before it can be told apart
            self.seq.reset()
            self._previous = None
        if self.hello is not None:
            self._past_sessions.append(self.hello.session)
        self._last_frame_seq = None
        self._session_start = msg.msg_seq
        self.hello = msg
        return msg.session

    def _is_from_previous_session(self, msg: Message) -> bool:
        """Numbered before the current session's first HELLO, after a reload: the old session's."""
        if self._previous is None or self._session_start is None:
            return False
        if isinstance(msg, Hello):
            return msg.session == self._previous.session
        behind = (self._session_start - msg.msg_seq) & 0xFFFFFFFF
        return 0 < behind < HALF

    def summary(self) -> dict:
        s = self.seq
        d = {"received": s.received, "frames": self.frames, "sessions": self.sessions, "lost": s.lost,
             "reordered": s.reordered,
             "duplicates": s.duplicates, "restarts": s.restarts, "stale_hellos": self.stale_hellos, "loss_pct": round(100 * s.loss_fraction, 3),
             "frames_skipped_by_daemon": self.frame_gaps, "rejected": dict(self.rejected), "unknown": self.unknown,
             "state": self.state, "send_latency_us": self.send_latency_us.as_dict()}
        if self.same_clock:
            d["recv_latency_us"] = self.recv_latency_us.as_dict()
        if self.hello:
            d["hello"] = {"session": f"{self.hello.session:08x}", "daemon": self.hello.daemon,
                          "digest": self.hello.digest, "limbs": list(self.hello.limbs),
                          "singles": list(self.hello.singles), "fps": self.hello.fps,
                          "proto": f"{self.hello.major}.{self.hello.minor}"}
        return d


class _Stat:
    """Running count/mean/max (and the last second's worth for the live line)."""

    def __init__(self):
        self.n = 0
        self.total = 0.0
        self.max = 0.0
        self.recent: collections.deque[float] = collections.deque(maxlen=256)

    def add(self, v: float) -> None:
        self.n += 1
        self.total += v
        self.max = max(self.max, v)
        self.recent.append(v)

    @property
    def mean(self) -> float | None:
        return self.total / self.n if self.n else None

    def as_dict(self) -> dict:
        return {"n": self.n, "mean": round(self.mean, 1) if self.n else None, "max": round(self.max, 1)}


def _reason(text: str) -> str:
    t = text.lower()
    for key in ("crc", "hmac", "untagged", "major", "cobs", "truncated", "magic", "length"):
        if key in t:
            return key
    return "malformed"


# --- transports --------------------------------------------------------------------------------

def udp_socket(port: int, group: str | None = None, interface: str = "0.0.0.0", bind: str = "") -> socket.socket:
    """A bound UDP socket; with `group`, joined to that multicast group on `interface` (an IP)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        address = bind or (group if group else "")
        try:
            sock.bind((address, port))
        except OSError as e:  # "Address already in use" must say which
            raise OSError(e.errno, f"cannot listen on UDP port {port}{f' of {address}' if address else ''}: "
                                   f"{e.strerror or e}") from None
        if group:
            try:
                mreq = socket.inet_aton(group) + socket.inet_aton(interface)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            except OSError as e:
                raise OSError(e.errno, f"cannot join multicast group {group} on interface {interface}: "
                                       f"{e.strerror or e}") from None
    except BaseException:
        sock.close()
        raise
    return sock


def udp_messages(port: int | None = None, group: str | None = None, interface: str = "0.0.0.0",
                 receiver: Receiver | None = None, sock: socket.socket | None = None,
                 timeout_s: float | None = None) -> Iterator[Received]:
    """Decoded messages from a UDP port (or a socket you made); stops after `timeout_s` of silence."""
    rx = receiver or Receiver()
    s = sock or udp_socket(port, group, interface)
    s.settimeout(timeout_s)
    try:
        while True:
            try:
                data = s.recv(65535)
            except socket.timeout:
                return
            got = rx.feed(data)
            if got is not None:
                yield got
    finally:
        if sock is None:
            s.close()


def session_messages(paths: str | os.PathLike | Iterable[str | os.PathLike], receiver: Receiver | None = None
                     ) -> Iterator[Received]:
    """Decoded messages from session files (NDJSON, docs/protocol.md), a session's parts in order.

    A file whose last line has no newline was cut short by a crash or a power cut in the middle of
    a write: that line is skipped, with a warning that says so (`receiver.rejected["cut-short"]`).
    A bad line anywhere else is corruption, counted like a bad datagram and logged with its line
    number. Every line is stamped with its file's modification time as the receive time.
    """
    rx = receiver or Receiver()
    for path in [paths] if isinstance(paths, (str, os.PathLike)) else paths:
        path = Path(path)
        with open(path, "rb") as f:
            t_file_ns = os.fstat(f.fileno()).st_mtime_ns
            for number, line in enumerate(f, 1):
                if not line.endswith(b"\n"):
                    rx.rejected["cut-short"] += 1
                    log.warning("%s: the last line (%d, %d bytes) was cut short (the daemon stopped mid-write); "
                                "skipped", path, number, len(line))
                    break
                if not line.strip():
                    continue
                before = sum(rx.rejected.values())
                got = rx.feed(line, t_file_ns)
                if sum(rx.rejected.values()) > before:
                    log.warning("%s:%d: bad line skipped (%s)", path, number, line[:60])
                if got is not None:
                    yield got


def serial_messages(device: str, baud: int = 115200, receiver: Receiver | None = None,
                    timeout_s: float | None = None, reopen: bool = True) -> Iterator[Received]:
    """Decoded messages from a serial line (COBS frames); reopens a vanished port with back-off.

    A device that is not there at the first open, or that this user may not open, is a mistake to
    fix, not to wait for (FileNotFoundError / PermissionError); one that vanishes later (a USB
    adapter pulled) is waited for."""
    import serial  # only the serial path needs pyserial

    rx = receiver or Receiver()
    backoff = Backoff(0.1, 5.0)
    silent_since = time.monotonic()
    opened = False
    while True:
        try:
            if not opened:
                _check_device(device)
            port = serial.Serial(device, baud, timeout=0.05)
            opened = True
        except (serial.SerialException, OSError) as e:
            if not reopen or not opened and isinstance(e, (FileNotFoundError, PermissionError)) \
                    or timeout_s is not None and time.monotonic() - silent_since > timeout_s:
                raise
            delay = backoff.next()
            log.warning("%s: cannot open: %s; retrying in %.1f s", device, e, delay)
            time.sleep(delay)
            continue
        backoff.reset()
        deframer = Deframer()
        try:
            while True:
                data = port.read(4096)
                if not data:
                    if timeout_s is not None and time.monotonic() - silent_since > timeout_s:
                        return
                    continue
                silent_since = time.monotonic()
                for frame in deframer.feed(data):
                    try:
                        message = cobs_decode(frame)
                    except ProtocolError:
                        rx.rejected["cobs"] += 1
                        continue
                    got = rx.feed(message)
                    if got is not None:
                        yield got
        except (serial.SerialException, OSError) as e:
            if not reopen:
                raise
            log.warning("%s: lost: %s; reopening", device, e)
        finally:
            port.close()


def _check_device(device: str) -> None:
    """Raise FileNotFoundError / PermissionError, with what to do, for a device that cannot be opened as given."""
    import os
    if not os.path.exists(device):
        raise FileNotFoundError(2, f"{device}: no such device (is the adapter plugged in? "
                                   f"ls /dev/serial/by-id/ lists the serial devices there are)")
    if not os.access(device, os.R_OK):
        raise PermissionError(13, f"{device}: not readable by this user (add it to the dialout group, "
                                  f"or run as root)")
