"""A receiver on the serial line alone sees each session's HELLO before its first FRAME, across reloads and restarts.

The real daemon (`python -m movitd run`) writes to one end of a socat pty pair; the test reads the other
end from before the first start to after the last stop, as the gesture computer would."""

import shutil
import signal
import threading
import time

import pytest
import serial

from service_helpers import DaemonProcess, wait_for
from test_serial import PtyPair

from movitd.protocol import Deframer, Frame, Hello, ProtocolError, Status, cobs_decode, decode

pytestmark = pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed (apt install socat)")

RELOADS, RESTARTS = 20, 5


class LineReader:
    """Every message off the robot's end of the line, decoded, in order."""

    def __init__(self, device):
        self.port = serial.Serial(device, 115200, timeout=0.05)
        self.messages = []
        self.bad = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        deframer = Deframer()
        while not self._stop.is_set():
            for frame in deframer.feed(self.port.read(4096)):
                try:
                    self.messages.append(decode(cobs_decode(frame)))
                except ProtocolError:
                    self.bad += 1

    def sessions(self):
        return [m.session for m in self.messages if isinstance(m, Hello)]

    def frames_of_last_session(self):
        n = 0
        for m in reversed(self.messages):
            if isinstance(m, Hello):
                break
            n += isinstance(m, Frame)
        return n

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.port.close()


def test_every_session_starts_with_its_hello_on_the_serial_line(tmp_path):
    pty = PtyPair(tmp_path).start()
    line = LineReader(pty.b)
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text("camera: {backend: synthetic, mode: [640, 480], fps: 30, synthetic: {seed: 3, background: clean}}\n"
                   "markers:\n  reference: {id: 0, size_mm: 60}\n"
                   f"outputs:\n  - {{type: serial, port: {pty.a}, baud: 115200}}\n"
                   "health: {enabled: false}\n")
    started = {}

    def new_session_with_frames(before):
        return lambda: len(set(line.sessions())) > before and line.frames_of_last_session() >= 3

    d = None
    try:
        for restart in range(RESTARTS):
            d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
            assert wait_for(new_session_with_frames(len(set(line.sessions()))), 60), d.stderr()
            for _ in range(RELOADS // RESTARTS):
                n = len(set(line.sessions()))
                d.p.send_signal(signal.SIGHUP)
                assert wait_for(new_session_with_frames(n), 60), d.stderr()
            assert d.stop(signal.SIGTERM) == 0, d.stderr()
            started[restart] = d.p.pid
    finally:
        if d is not None:
            d.stop()
        time.sleep(0.3)
        line.close()
        pty.stop()

    assert line.bad == 0
    sessions = line.sessions()
    assert len(set(sessions)) == RESTARTS * (1 + RELOADS // RESTARTS)
    current = None  # the session the line last introduced, None between a "stopped" and the next HELLO
    frames = {}
    for m in line.messages:
        if isinstance(m, Hello):
            current = m.session
        elif isinstance(m, Status) and m.state == "stopped":
            current = None
        elif isinstance(m, Frame):
            assert current is not None, "a FRAME before its session's HELLO"
            frames[current] = frames.get(current, 0) + 1
    assert len(frames) == len(set(sessions)) and min(frames.values()) >= 3
