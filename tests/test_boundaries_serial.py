"""The serial sink's promises at their edges, with a port that fails on cue: pyserial's own
exceptions (SerialTimeoutException, SerialException) raised where pyserial raises them.

(The real line, a socat pty pair, is tests/test_serial.py's; a write timeout cannot be made to
happen there on cue.)"""

from __future__ import annotations

import threading

import pytest
import serial

from movitd.config import SerialOutput
from movitd.protocol import HELLO, serial_frame
from movitd.sinks.serial import SerialSink

from streaming_helpers import wait_for


class Port:
    """pyserial's Serial as the sink uses it: write(data) -> bytes written, close()."""

    def __init__(self, line: "Line"):
        self.line = line

    def write(self, data: bytes) -> int:
        with self.line.lock:
            fail = self.line.fail.pop(0) if self.line.fail else None
        if fail is not None:
            raise fail
        self.line.written.append(bytes(data))
        return len(data)

    def close(self) -> None:
        self.line.closed += 1


class Line:
    """The factory the sink opens ports with; `fail` lists exceptions for the next writes."""

    def __init__(self):
        self.lock = threading.Lock()
        self.written: list[bytes] = []
        self.fail: list[Exception | None] = []
        self.opens: list[dict] = []
        self.closed = 0
        self.refuse = 0  # opens to refuse

    def __call__(self, port, baud, **kw):
        if self.refuse:
            self.refuse -= 1
            raise serial.SerialException(f"could not open port {port}")
        self.opens.append({"port": port, "baud": baud, **kw})
        return Port(self)


def m(*payload: int) -> bytes:
    """A message the sink takes at any moment: a HELLO's type byte (every connection starts with a
    HELLO, docs/protocol.md §5: anything else waits for one), no zero bytes, then `payload`."""
    return b"\x01\x01\x01\x01" + bytes([HELLO, *payload])


@pytest.fixture
def line():
    return Line()


def sink_on(line: Line, **cfg) -> SerialSink:
    sink = SerialSink(SerialOutput(type="serial", port="/dev/fake", **cfg), serial_factory=line)
    assert sink.wait_open(10)
    return sink


def test_the_first_frame_after_opening_starts_with_a_delimiter_and_the_next_do_not(line):
    sink = sink_on(line)
    try:
        sink.send(m(1, 2))
        sink.send(m(3))
        assert wait_for(lambda: len(line.written) == 2)
        assert line.written == [b"\x00" + serial_frame(m(1, 2)), serial_frame(m(3))]
    finally:
        sink.close()


def test_after_a_write_timeout_the_next_frame_starts_with_a_delimiter(line):
    """A write cut short leaves half a frame on the line: the delimiter ends it, so only it is lost."""
    sink = sink_on(line)
    try:
        sink.send(m(1))
        assert wait_for(lambda: len(line.written) == 1)
        line.fail.append(serial.SerialTimeoutException("Write timeout"))
        sink.send(m(2))  # times out
        assert wait_for(lambda: sink.stats()["write_timeouts"] == 1)
        sink.send(m(3))
        sink.send(m(4))
        assert wait_for(lambda: len(line.written) == 3)
        assert line.written[1:] == [b"\x00" + serial_frame(m(3)), serial_frame(m(4))]
        s = sink.stats()
        assert (s["sent"], s["write_timeouts"], s["errors"], s["reconnects"]) == (3, 1, 0, 0)
        assert s["bytes"] == sum(map(len, line.written)) and s["connected"]
    finally:
        sink.close()


def test_a_lost_port_is_reopened_counted_once_and_what_was_queued_before_is_dropped_not_sent_stale(line):
    sink = sink_on(line)
    try:
        assert line.opens[0]["write_timeout"] == sink.write_timeout_s and line.opens[0]["exclusive"]
        line.fail.append(serial.SerialException("device reports readiness to read but returned no data"))
        sink.send(m(1))  # the port is lost on this write
        assert wait_for(lambda: not sink.stats()["connected"] or len(line.opens) == 2)
        assert wait_for(lambda: len(line.opens) == 2 and sink.stats()["connected"])
        s = sink.stats()
        assert (s["errors"], s["reconnects"], s["sent"]) == (1, 1, 0)
        assert line.closed == 1
        sink.send(m(5))
        assert wait_for(lambda: len(line.written) == 1)
        assert line.written == [b"\x00" + serial_frame(m(5))]  # a fresh start on the new port
    finally:
        sink.close()


def test_what_a_session_sends_before_the_first_open_waits_for_it_and_that_open_after_a_failure_is_a_reconnect(line):
    # (a session's first messages, its HELLO first, wait for the port's first open: docs/protocol.md §5)
    line.refuse = 10**9
    sink = SerialSink(SerialOutput(type="serial", port="/dev/fake"), serial_factory=line)
    try:
        assert wait_for(lambda: sink.stats()["errors"] >= 1)
        sink.send(m(1))
        sink.send(m(2))
        assert sink.stats()["dropped_disconnected"] == 0 and not sink.stats()["connected"]
        line.refuse = 0
        assert sink.wait_open(10)
        assert sink.stats()["reconnects"] == 1
        assert wait_for(lambda: len(line.written) == 2)
        assert line.written == [b"\x00" + serial_frame(m(1)), serial_frame(m(2))]
    finally:
        sink.close()


def test_the_first_open_is_not_a_reconnect(line):
    sink = sink_on(line)
    try:
        assert sink.stats()["reconnects"] == 0 and sink.stats()["errors"] == 0
    finally:
        sink.close()


@pytest.mark.parametrize("queue, baud, seconds", [(8, 115200, 8 * 1000 / 115200), (1, 115200, 0.05),
                                                  (8, 9600, 8 * 1000 / 9600), (4, 80000, 0.05)])
def test_the_write_timeout_is_the_queue_at_the_baud_rate_and_at_least_50_ms(queue, baud, seconds):
    sink = SerialSink(SerialOutput(type="serial", port="/dev/fake", queue=queue, baud=baud), serial_factory=Line())
    try:
        assert sink.write_timeout_s == pytest.approx(seconds)
    finally:
        sink.close()
    sink = SerialSink(SerialOutput(type="serial", port="/dev/fake"), write_timeout_s=0.01, serial_factory=Line())
    try:
        assert sink.write_timeout_s == 0.01
    finally:
        sink.close()


def stall_first_write(monkeypatch, line: Line, queue: int, lose: bool = False):
    """A sink whose first write (of m(1), sent here) blocks until `gate` is set, then goes through or,
    with `lose`, loses the port; returns the sink and the gate once that write is stuck."""
    gate, stuck = threading.Event(), threading.Event()
    write = Port.write
    calls = []

    def stalled(self, data):
        calls.append(data)
        if len(calls) > 1:
            return write(self, data)
        stuck.set()
        gate.wait(10)
        if lose:
            raise serial.SerialException("device disconnected")
        return write(self, data)

    monkeypatch.setattr(Port, "write", stalled)
    sink = sink_on(line, queue=queue)
    sink.send(m(1))
    assert stuck.wait(10)
    return sink, gate


def test_a_full_queue_holds_its_length_and_drops_the_oldest(line, monkeypatch):
    sink, gate = stall_first_write(monkeypatch, line, queue=2)
    try:
        for i in range(2, 11):
            sink.send(m(i))
        assert sink.stats()["dropped_queue"] == 7
        assert sink.stats()["queued"] == 2  # one in the stalled write, two waiting, the rest dropped
        gate.set()
        assert wait_for(lambda: sink.stats()["queued"] == 0 and sink.stats()["sent"] == 3)
        assert [f.lstrip(b"\x00") for f in line.written[1:]] == [serial_frame(m(9)), serial_frame(m(10))]
        assert sink.stats()["dropped_queue"] == 7
    finally:
        gate.set()
        sink.close()


def test_a_port_that_cannot_be_opened_is_said_with_the_back_off(line, caplog):
    line.refuse = 10**9
    sink = SerialSink(SerialOutput(type="serial", port="/dev/fake"), serial_factory=line)
    try:
        assert wait_for(lambda: sink.stats()["errors"] >= 1)
    finally:
        sink.close()
    assert caplog.records[0].getMessage() == (
        "serial /dev/fake 115200 baud: cannot open: could not open port /dev/fake; retrying in 0.1 s "
        "(back-off up to 5 s), messages dropped meanwhile")


def test_after_a_reopen_what_waited_behind_the_lost_write_is_dropped_as_stale(line, monkeypatch):
    """The message in hand goes out on the new port; the ones queued behind it are seconds old by then."""
    sink, gate = stall_first_write(monkeypatch, line, queue=8, lose=True)
    try:
        sink.send(m(2))
        sink.send(m(3))
        gate.set()
        assert wait_for(lambda: len(line.opens) == 2 and sink.stats()["queued"] == 0 and sink.stats()["sent"] == 1)
        assert line.written == [b"\x00" + serial_frame(m(2))]
        assert sink.stats()["dropped_queue"] == 1 and sink.stats()["reconnects"] == 1
    finally:
        gate.set()
        sink.close()
