"""The serial sink's counts, one a message: what it drops while its port is lost after the first open,
and what a new connection drops before its HELLO (which it asks the Streamer for, and stops asking
once one went)."""

from __future__ import annotations

import serial

from movitd.protocol import HELLO, serial_frame

from streaming_helpers import wait_for
from test_boundaries_serial import Line, m, sink_on


def not_hello(*payload: int) -> bytes:
    return b"\x01\x01\x01\x01" + bytes([HELLO + 1, *payload])


def lose_the_port(line: Line, sink, refuse: int) -> None:
    line.refuse = refuse
    line.fail.append(serial.SerialException("device reports readiness to read but returned no data"))
    sink.send(m(9))  # the port is lost on this write
    assert wait_for(lambda: sink.stats()["errors"] >= 1 and not sink.stats()["connected"])


def test_each_message_while_the_port_is_lost_is_dropped_and_counted_once():
    line = Line()
    sink = sink_on(line)
    try:
        lose_the_port(line, sink, 10**9)
        for k in range(3):
            sink.send(m(k))
        assert sink.stats()["dropped_disconnected"] == 3
    finally:
        sink.close()


def test_a_new_connection_drops_what_comes_before_its_hello_one_count_each_and_asks_for_one():
    line = Line()
    sink = sink_on(line)
    try:
        lose_the_port(line, sink, 0)  # reopened at once
        assert wait_for(lambda: sink.stats()["connected"] and len(line.opens) == 2)
        assert sink.wants_hello is True
        sink.send(not_hello(1))
        sink.send(not_hello(2))
        assert sink.stats()["dropped_no_hello"] == 2 and line.written == []
        sink.send(m(3))  # the HELLO
        assert sink.wants_hello is False
        sink.send(not_hello(4))
        assert wait_for(lambda: len(line.written) == 2)
        assert line.written == [b"\x00" + serial_frame(m(3)), serial_frame(not_hello(4))]
        assert sink.stats()["dropped_no_hello"] == 2
    finally:
        sink.close()


def test_a_write_timeout_and_a_lost_port_are_said_and_given_to_health_in_words(caplog):
    import logging

    line = Line()
    sink = sink_on(line)
    try:
        with caplog.at_level(logging.WARNING, logger="movitd.sinks.serial"):
            line.fail.append(serial.SerialTimeoutException("Write timeout"))
            sink.send(m(1))
            assert wait_for(lambda: sink.stats()["write_timeouts"] == 1)
            timeout_reason = sink.delivery.reason
            lose_the_port(line, sink, 0)
            assert wait_for(lambda: sink.stats()["connected"] and len(line.opens) == 2)
        said = [r.getMessage() for r in caplog.records]
        assert said[0].startswith("serial /dev/fake 115200 baud: write timed out (reader too slow or line stalled); ")
        assert timeout_reason == "write timed out: nobody reads the line, or it stalled"
        assert said[1] == ("serial /dev/fake 115200 baud: port lost: device reports readiness to read but returned "
                           "no data; reopening")
        assert sink.delivery.reason == "port lost: device reports readiness to read but returned no data"
    finally:
        sink.close()
