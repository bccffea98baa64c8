"""The UDP sink's counters and its retry, each failure kind by its errno, on a clock the test sets."""

from __future__ import annotations

import errno
import logging
import socket

import pytest

from movitd.config import UdpOutput
from movitd.sinks.udp import RETRY_S, UdpSink

from streaming_helpers import Seconds



def test_a_failed_open_is_retried_retry_s_after_the_failure_not_before():
    clock = Seconds(1000.0)
    # inet_aton refuses the interface: the open fails on this machine every time, at once
    sink = UdpSink(UdpOutput(type="udp", host="239.255.0.1", port=5005, interface="not-an-ip"), clock=clock)
    assert sink.stats()["errors"] == 1
    clock.t = 1000.0 + RETRY_S - 0.01
    sink.send(b"x")
    assert (sink.stats()["errors"], sink.stats()["not_ready"]) == (1, 1)  # no attempt yet
    clock.t = 1000.0 + RETRY_S
    sink.send(b"x")
    assert (sink.stats()["errors"], sink.stats()["not_ready"]) == (2, 2)  # tried again, failed again
    clock.t += RETRY_S - 0.01
    sink.send(b"x")
    assert sink.stats()["errors"] == 2  # the next deadline counts from the new failure
    sink.close()


class Scripted(socket.socket):
    """A real UDP socket whose sends fail as told (errno by errno), then go through."""

    script: list[OSError] = []

    def send(self, data, *flags):
        if Scripted.script:
            raise Scripted.script.pop(0)
        return super().send(data, *flags)


@pytest.fixture
def scripted(monkeypatch):
    Scripted.script = []
    monkeypatch.setattr(socket, "socket", Scripted)
    rx = socket.socket.__mro__[1](socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    yield rx
    rx.close()


@pytest.mark.parametrize("err, counter", [
    (errno.EHOSTUNREACH, "unreachable"), (errno.ENETUNREACH, "unreachable"), (errno.ENETDOWN, "unreachable"),
    (errno.ECONNREFUSED, "refused"), (errno.EAGAIN, "would_block"), (errno.EPERM, "errors"), (errno.EMSGSIZE, "errors"),
])
def test_each_send_failure_is_counted_under_its_own_kind_alone(scripted, err, counter):
    clock = Seconds()
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=scripted.getsockname()[1]), clock=clock)
    Scripted.script = [OSError(err, "scripted") if err not in (errno.ECONNREFUSED, errno.EAGAIN)
                       else (ConnectionRefusedError if err == errno.ECONNREFUSED else BlockingIOError)(err, "scripted")]
    Scripted.script = Scripted.script * 2
    sink.send(b"abc")
    sink.send(b"xyz")
    sink.send(b"defg")
    sink.send(b"hi")
    expected = {"sent": 2, "bytes": 6, "errors": 0, "refused": 0, "unreachable": 0, "would_block": 0, "not_ready": 0}
    expected[counter] += 2
    assert sink.stats() == expected
    assert (scripted.recv(100), scripted.recv(100)) == (b"defg", b"hi")
    sink.close()


def test_sends_that_alternate_with_refusals_are_no_recovery(scripted, caplog):
    """UDP to a closed port: every other send is refused. "receiver back" waits for RETRY_S
    (on the log's own monotonic clock) without a refusal, so it is not said between them."""
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=scripted.getsockname()[1]))
    caplog.set_level(logging.INFO, logger="movitd.sinks.udp")
    for _ in range(5):
        Scripted.script = [ConnectionRefusedError(errno.ECONNREFUSED, "refused")]
        sink.send(b"a")
        sink.send(b"b")
    assert (sink.stats()["refused"], sink.stats()["sent"]) == (5, 5)
    assert "receiver back" not in caplog.text
    assert sum("refused" in r.getMessage() for r in caplog.records) == 1  # the first, then rate-limited
    sink.close()


def test_kinds_of_destination_are_named_in_the_description():
    assert UdpSink(UdpOutput(type="udp", host="239.1.2.3")).description.endswith("(multicast)")
    assert UdpSink(UdpOutput(type="udp", host="127.255.255.255", broadcast=True)).description.endswith("(broadcast)")
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=5006, format="binary"))
    assert sink.description == "udp 127.0.0.1:5006 binary (unicast)" and sink.format == "binary"
    sink.close()
    sink.close()  # twice is fine


def test_what_a_failed_open_and_a_failed_send_say(scripted, caplog):
    UdpSink(UdpOutput(type="udp", host="239.255.0.1", port=5005, interface="not-an-ip"), clock=Seconds())
    assert caplog.records[-1].getMessage() == ("udp 239.255.0.1:5005 json (multicast): cannot open: illegal IP address "
                                               "string passed to inet_aton; retrying every 2 s")
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=scripted.getsockname()[1]), clock=Seconds())
    Scripted.script = [OSError(errno.EHOSTUNREACH, "No route to host")]
    sink.send(b"x")
    assert caplog.records[-1].getMessage() == \
        f"udp 127.0.0.1:{scripted.getsockname()[1]} json (unicast): send failed: [Errno 113] No route to host"
    sink.close()


def test_an_open_that_fails_then_succeeds_is_said_once_each(monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="movitd.sinks.udp")
    real = socket.getaddrinfo
    failures = [socket.gaierror(-3, "Temporary failure in name resolution")]

    def flaky(*args, **kw):
        if failures:
            raise failures.pop()
        return real(*args, **kw)

    monkeypatch.setattr(socket, "getaddrinfo", flaky)
    clock = Seconds()
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=5009), clock=clock)
    clock.t += RETRY_S
    sink.send(b"x")
    said = [r.getMessage() for r in caplog.records]
    assert said == ["udp 127.0.0.1:5009 json (unicast): cannot open: [Errno -3] Temporary failure in name resolution; "
                    "retrying every 2 s", "udp 127.0.0.1:5009 json (unicast): open"]
    assert sink.stats()["errors"] == 1 and sink.stats()["not_ready"] == 0
    sink.close()
