"""What the UDP sink says and what health is told, per failure, word for word: the log line and the
delivery's reason (the /status document's `outputs.*.reason`); a socket not open yet keeps the open's
reason; a broadcast socket may broadcast; the first send of a fresh sink is not held back."""

from __future__ import annotations

import errno
import logging
import socket

import pytest

from movitd.config import UdpOutput
from movitd.sinks.udp import UdpSink

from streaming_helpers import Seconds
from test_boundaries_udp import Scripted, scripted  # noqa: F401  (the fixture)


@pytest.mark.parametrize("failure, said, reason", [
    (BlockingIOError(errno.EAGAIN, "x"), "socket buffer full, message dropped",
     "socket buffer full (the network cannot take the rate)"),
    (ConnectionRefusedError(errno.ECONNREFUSED, "x"), "receiver refused (nobody listening?)",
     "refused: nobody listens on 127.0.0.1 port {port} (ICMP port unreachable)"),
    (OSError(errno.EPERM, "Operation not permitted"), "send failed: [Errno 1] Operation not permitted",
     "send failed: Operation not permitted"),
])
def test_each_send_failure_is_said_and_given_to_health_in_words(scripted, caplog, failure, said, reason):  # noqa: F811
    port = scripted.getsockname()[1]
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=port), clock=Seconds())
    Scripted.script = [failure]
    with caplog.at_level(logging.WARNING, logger="movitd.sinks.udp"):
        sink.send(b"x")
    assert [r.getMessage() for r in caplog.records] == [f"udp 127.0.0.1:{port} json (unicast): {said}"]
    assert sink.delivery.reason == reason.format(port=port)
    sink.close()


def test_each_failure_kind_is_rate_limited_on_its_own(scripted, caplog):  # noqa: F811
    port = scripted.getsockname()[1]
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=port), clock=Seconds())
    Scripted.script = [BlockingIOError(errno.EAGAIN, "x"), ConnectionRefusedError(errno.ECONNREFUSED, "x")] * 2
    with caplog.at_level(logging.WARNING, logger="movitd.sinks.udp"):
        for _ in range(4):
            sink.send(b"x")
    assert [r.getMessage().split(": ", 1)[1] for r in caplog.records] == [
        "socket buffer full, message dropped", "receiver refused (nobody listening?)"]
    sink.close()


def test_a_socket_not_open_yet_keeps_the_opens_reason_for_health():
    clock = Seconds(1000.0)
    sink = UdpSink(UdpOutput(type="udp", host="239.255.0.1", port=5005, interface="not-an-ip"), clock=clock)
    opened = sink.delivery.reason
    assert opened == "cannot open: illegal IP address string passed to inet_aton"
    sink.send(b"x")  # before the retry: not ready
    assert sink.delivery.reason == opened and sink.stats()["not_ready"] == 1


def test_a_socket_not_open_without_a_reason_says_so():
    clock = Seconds(1000.0)
    sink = UdpSink(UdpOutput(type="udp", host="239.255.0.1", port=5005, interface="not-an-ip"), clock=clock)
    sink.delivery.reason = ""
    sink.send(b"x")
    assert sink.delivery.reason == "socket not open"


def test_the_first_send_of_a_fresh_sink_goes_out(scripted):  # noqa: F811
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=scripted.getsockname()[1]), clock=Seconds(0.5))
    sink.send(b"first")
    assert scripted.recv(100) == b"first" and sink.stats()["sent"] == 1
    sink.close()


def test_a_broadcast_sink_may_broadcast():
    sink = UdpSink(UdpOutput(type="udp", host="127.255.255.255", port=5005, broadcast=True))
    assert sink._sock.getsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST) == 1
    sink.close()


def test_a_receiver_that_takes_messages_again_for_retry_s_is_said_to_be_back_once(scripted, caplog):  # noqa: F811
    from movitd.sinks.udp import RETRY_S

    port = scripted.getsockname()[1]
    clock = Seconds(100.0)
    sink = UdpSink(UdpOutput(type="udp", host="127.0.0.1", port=port), clock=clock)
    sink._log.clock = clock  # the log's own clock, moved with the sink's
    Scripted.script = [ConnectionRefusedError(errno.ECONNREFUSED, "x")]
    with caplog.at_level(logging.INFO, logger="movitd.sinks.udp"):
        sink.send(b"a")  # refused
        clock.t += RETRY_S - 0.01
        sink.send(b"b")
        assert "receiver back" not in caplog.text
        clock.t += 0.01
        sink.send(b"c")
        sink.send(b"d")
    assert [r.getMessage() for r in caplog.records][1:] == [f"udp 127.0.0.1:{port} json (unicast): receiver back"]
    sink.close()


def test_a_host_name_is_unicast():
    sink = UdpSink(UdpOutput(type="udp", host="localhost", port=5005))
    assert sink.description == "udp localhost:5005 json (unicast)" and not sink.multicast
    sink.close()
