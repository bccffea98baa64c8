"""`movitd listen` on a serial line whose adapter is pulled and plugged back (a socat pty pair stopped
and started again at the same paths): the listener says so, retries from 0.1 s up, and reads again
once the device is back, without a restart."""

from __future__ import annotations

import logging
import shutil
import threading
import time

import pytest

from movitd.client import Receiver, serial_messages
from movitd.protocol import Encoder, Heartbeat, serial_frame

from streaming_helpers import LIMBS, wait_for

pytestmark = pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed (apt install socat)")


def test_a_pulled_adapter_is_waited_for_and_read_again_when_back(tmp_path, caplog):
    import serial

    from test_serial import PtyPair

    pty = PtyPair(tmp_path).start()
    rx, got = Receiver(), []
    stop = threading.Event()

    def listen():
        for message in serial_messages(pty.b, receiver=rx, timeout_s=20.0):
            got.append(message)
            if stop.is_set():
                return

    def write_until(n: int) -> None:
        port = serial.Serial(pty.a, 115200)
        k = 0
        try:
            while len(got) < n:
                k += 1
                port.write(serial_frame(Encoder(LIMBS).heartbeat_binary(Heartbeat(len(got), 0, "tracking", 0))))
                assert k < 2000, "the listener reads nothing"
                time.sleep(0.01)  # a heartbeat every 10 ms, as a daemon would send them
        finally:
            port.close()

    caplog.set_level(logging.WARNING, logger="movitd.client")
    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    try:
        write_until(1)
        pty.stop()  # pulled
        assert wait_for(lambda: any("retrying in 0.1 s" in r.getMessage() for r in caplog.records), 10)
        pty.start()  # plugged back, at the same paths
        stop.set()
        write_until(len(got) + 1)
        listener.join(10)
        assert not listener.is_alive()
    finally:
        stop.set()
        pty.stop()
    said = [r.getMessage() for r in caplog.records]
    assert any(m.startswith(f"{pty.b}: lost: ") and m.endswith("; reopening") for m in said)
    assert any(m.startswith(f"{pty.b}: cannot open: ") and m.endswith("retrying in 0.1 s") for m in said)
