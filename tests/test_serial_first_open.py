"""A session's HELLO waits for the serial port's first open however long the session took to start.

At a reload the new session's sink is made with the session, and the HELLO goes out only once the
camera, the tracker and a full collection of the old session's garbage are done: on a loaded Pi
that can take longer than the sink's first-open grace. The grace runs from the session's first
message, so a port that opens just after it still starts with that HELLO (msg_seq of the session's
first message), with nothing dropped."""

import shutil
import time

import pytest
import serial

from movitd.protocol import Frame, Hello, decode
from movitd.sinks.serial import FIRST_OPEN_S, SerialSink
from movitd.stream import Streamer

from streaming_helpers import LIMBS, make_config, record, wait_for
from test_serial import PtyPair, Reader, split

pytestmark = pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed (apt install socat)")


def test_a_session_that_starts_late_still_begins_the_line_with_its_first_hello(tmp_path):
    pair = PtyPair(tmp_path).start()
    try:
        reader = Reader(pair.b)
        opens = []

        def slow_open(*args, **kwargs):  # the port opens a moment after the session's first message
            if not opens:
                time.sleep(FIRST_OPEN_S + 0.6)
            opens.append(time.monotonic())
            return serial.Serial(*args, **kwargs)

        cfg = make_config(f"[{{type: serial, port: {pair.a}, baud: 115200}}]")
        sink = SerialSink(cfg.outputs[0], serial_factory=slow_open)
        streamer = Streamer(cfg, sinks=[sink], first_msg_seq=500)
        time.sleep(FIRST_OPEN_S + 0.2)  # the session is still being built
        streamer.start()  # HELLO, STATUS starting
        streamer.frame(record(0))
        assert sink.wait_open(10), sink.stats()
        for k in range(1, 4):
            streamer.tick()
            streamer.frame(record(k))
        reader.wait_messages(4)
        stats = sink.stats()
        streamer.close()
        got = [decode(m, names=LIMBS) for m in split(reader.stop()) if m is not None]
    finally:
        pair.stop()
    assert isinstance(got[0], Hello) and got[0].msg_seq == 500, got[:3]
    assert [m.seq for m in got if isinstance(m, Frame)] == [0, 1, 2, 3]
    assert stats["dropped_disconnected"] == 0 and stats["dropped_no_hello"] == 0, stats
