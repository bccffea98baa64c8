"""Shared builders for the streaming tests: configs, frame records, a controllable clock."""

from __future__ import annotations

import socket
import threading
import time

from movitd import config
from movitd.records import NOT_SEEN, FrameRecord, ObjectState, ReferenceState

LIMBS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")


def make_config(outputs_yaml: str = "[]", key_file: str | None = None):
    auth = f"auth: {{key_file: {key_file}}}\n" if key_file else ""
    return config.parse(f"markers: {{reference: {{id: 0, size_mm: 40}}}}\noutputs: {outputs_yaml}\n{auth}")


def record(seq: int, t_ns: int = 1_000_000_000, tracked: bool = True, reference: bool | None = None) -> FrameRecord:
    """All four limbs tracked, or none; the reference follows `tracked` unless given."""
    ref = tracked if reference is None else reference
    limbs = {n: ObjectState(True, (10.0 * i + seq % 100, -20.5 + i, 300.25), (i + 1, i + 2), 0.5,
                            sigma_mm=1.5 + i, speed_mm_s=100.0 * i, too_fast=i == 3) if tracked else NOT_SEEN
             for i, n in enumerate(LIMBS)}
    return FrameRecord(seq=seq, t_capture_ns=t_ns, exposure_us=2000, gain=2.0,
                       reference=ReferenceState(ref, 0.3 if ref else None), limbs=limbs,
                       t_processed_ns=t_ns + 5_000_000)


class Recording:
    """A sink that keeps the exact bytes the Streamer handed to it; `on_send` runs inside each send."""

    description = "recording"

    def __init__(self, fmt: str = "binary", on_send=None):
        self.format = fmt
        self.messages: list[bytes] = []
        self.on_send = on_send

    def send(self, message: bytes) -> None:
        self.messages.append(message)
        if self.on_send is not None:
            self.on_send()

    def stats(self) -> dict:
        return {"sent": len(self.messages)}

    def close(self) -> None:
        pass


class FakeClock:
    """CLOCK_MONOTONIC stand-in the test advances by hand (HELLO and HEARTBEAT timing)."""

    def __init__(self, t_ns: int = 10_000_000_000):
        self.t = t_ns

    def __call__(self) -> int:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += int(seconds * 1e9)


class Seconds:
    """time.monotonic stand-in in seconds, moved by the test (`clock.t += RETRY_S`): a retry is due when
    the test says so, not after a sleep. `step`: each read is that much later than the one before (time
    passes), for a test that cannot know when the thread it races last reads the clock."""

    def __init__(self, t: float = 1000.0, step: float = 0.0):
        self.t, self.step = t, step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


def wait_for(predicate, timeout_s: float = 20.0) -> bool:
    """Until `predicate` holds; a loaded machine may be slow, never wrong, so the bound is generous."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def bound_udp(port: int = 0, timeout_s: float = 1.0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(timeout_s)
    return s


def drain(sock: socket.socket, timeout_s: float = 0.3) -> list[bytes]:
    """Every datagram waiting, until `timeout_s` of silence."""
    sock.settimeout(timeout_s)
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except socket.timeout:
            return out


class DatagramListener:
    """A socket read on a thread of its own until close(): each datagram goes to `receive()`.
    `skipped`: the errors a read shrugs off (its 0.1 s timeout at least)."""

    skipped: tuple[type[BaseException], ...] = (socket.timeout,)

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def receive(self) -> None:
        raise NotImplementedError

    def _run(self):
        while not self._stop.is_set():
            try:
                self.receive()
            except self.skipped:
                continue

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


def udp_on_loopback() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock
