"""The Streamer over real UDP sockets on loopback: unicast, multicast, late and absent receivers, loss."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from movitd import config
from movitd.client import Receiver, udp_socket
from movitd.protocol import Frame, Heartbeat, Hello, Status, decode
from movitd.records import NOT_SEEN, FrameRecord, ObjectState, ReferenceState
from movitd.stream import Streamer

from streaming_helpers import LIMBS, FakeClock, Recording, bound_udp, drain, free_udp_port, make_config, record


def udp_outputs(port: int, fmt: str, host: str = "127.0.0.1", **extra) -> str:
    more = "".join(f", {k}: {v}" for k, v in extra.items())
    return f"[{{type: udp, host: {host}, port: {port}, format: {fmt}{more}}}]"


@pytest.mark.parametrize("fmt", ["binary", "json"])
def test_unicast_receiver_gets_hello_then_every_frame_in_order(fmt):
    rx_sock = bound_udp()
    port = rx_sock.getsockname()[1]
    streamer = Streamer(make_config(udp_outputs(port, fmt)))
    streamer.start()
    for i in range(50):
        streamer.frame(record(i, t_ns=2_000_000_000 + i * 25_000_000))
    streamer.close()
    rx = Receiver()
    got = [rx.feed(d) for d in drain(rx_sock)]
    rx_sock.close()
    assert isinstance(got[0].message, Hello) and got[0].message.limbs == LIMBS
    frames = [g.message for g in got if isinstance(g.message, Frame)]
    assert [f.seq for f in frames] == list(range(50))
    assert frames[3].names == LIMBS
    assert frames[3].by_name()["right_wrist"].pos_mm == pytest.approx((13.0, -19.5, 300.2), abs=0.051)
    assert frames[3].t_capture_ns == 2_075_000_000
    assert isinstance(got[-1].message, Status) and got[-1].message.state == "stopped"
    assert rx.seq.lost == 0 and rx.seq.reordered == 0
    s = streamer.stats()["sinks"]
    assert list(s.values())[0]["sent"] == 53  # HELLO, STATUS starting, 50 FRAMEs, STATUS stopped


def test_json_datagrams_are_one_newline_terminated_object_each():
    rx_sock = bound_udp()
    streamer = Streamer(make_config(udp_outputs(rx_sock.getsockname()[1], "json")))
    streamer.start()
    streamer.frame(record(1))
    datagrams = drain(rx_sock)
    rx_sock.close()
    streamer.close()
    assert all(d.endswith(b"\n") and d.count(b"\n") == 1 and d.startswith(b"{") for d in datagrams)


def multicast_probe(group: str, port: int) -> str | None:
    """Why multicast on loopback cannot work here, or None if a probe datagram gets through."""
    try:
        rx = udp_socket(port, group=group, interface="127.0.0.1")
    except OSError as e:
        return f"joining {group} on 127.0.0.1 failed: {e}"
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        tx.sendto(b"probe", (group, port))
        rx.settimeout(1.0)
        return None if rx.recv(100) == b"probe" else "probe datagram corrupted"
    except OSError as e:
        return f"multicast probe to {group} via 127.0.0.1 failed: {e}"
    finally:
        tx.close()
        rx.close()


def test_multicast_group_on_the_loopback_interface_reaches_two_receivers():
    group, port = "239.255.42.99", free_udp_port()
    reason = multicast_probe(group, port)
    if reason:
        pytest.skip(f"multicast unavailable in this environment: {reason}")
    receivers = [udp_socket(port, group=group, interface="127.0.0.1") for _ in range(2)]
    streamer = Streamer(make_config(udp_outputs(port, "binary", host=group, ttl=1, interface="127.0.0.1")))
    assert "multicast" in streamer.sinks[0].description
    streamer.start()
    for i in range(20):
        streamer.frame(record(i))
    streamer.close()
    for sock in receivers:
        rx = Receiver()
        got = [rx.feed(d) for d in drain(sock)]
        sock.close()
        assert [g.message.seq for g in got if isinstance(g.message, Frame)] == list(range(20))
        assert rx.hello is not None and rx.seq.lost == 0


def test_absent_receiver_is_counted_and_the_sender_keeps_going():
    port = free_udp_port()  # nobody listens: loopback answers with ICMP port unreachable
    streamer = Streamer(make_config(udp_outputs(port, "binary")))
    streamer.start()
    calls = []
    for i in range(300):
        t0 = time.perf_counter()
        streamer.frame(record(i))
        calls.append(time.perf_counter() - t0)
    stats = streamer.stats()["sinks"][streamer.sinks[0].description]
    streamer.close()
    assert stats["refused"] > 0  # the kernel told us, we counted it
    assert stats["sent"] + stats["refused"] == 302  # HELLO, STATUS starting, 300 FRAMEs
    # no retries, no blocking: the typical call is tens of µs (the median shrugs off a preempted call)
    assert sorted(calls)[150] < 0.01


def test_receiver_starting_late_learns_the_limb_names_from_the_periodic_hello():
    port = free_udp_port()
    clock = FakeClock()
    streamer = Streamer(make_config(udp_outputs(port, "binary")), clock=clock)
    streamer.start()  # HELLO goes nowhere
    for i in range(5):
        streamer.frame(record(i))
    rx_sock = bound_udp(port)  # the gesture computer boots
    rx = Receiver()
    # two frames: an ICMP "port unreachable" pending from before may cost the first one
    streamer.frame(record(5))
    streamer.frame(record(6))
    early = [rx.feed(d) for d in drain(rx_sock, 0.2)]
    assert early and all(isinstance(g.message, Frame) and g.message.names is None for g in early)
    clock.advance(5.0)
    streamer.tick()  # periodic HELLO
    streamer.frame(record(6))
    later = [rx.feed(d) for d in drain(rx_sock, 0.2)]
    rx_sock.close()
    streamer.close()
    assert isinstance(later[0].message, Hello)
    assert later[-1].message.names == LIMBS and later[-1].message.seq == 6


def test_heartbeat_at_one_hertz_only_while_nothing_is_tracked():
    rx_sock = bound_udp()
    clock = FakeClock()
    streamer = Streamer(make_config(udp_outputs(rx_sock.getsockname()[1], "binary")), clock=clock)
    streamer.start()
    for _ in range(40):  # 2 s of tracked frames at 20 Hz: no heartbeat
        clock.advance(0.05)
        streamer.frame(record(1, clock.t))
        streamer.tick()
    streamer.status("nothing-tracked", "no bracelet in view")
    for _ in range(40):  # 2 s with nothing tracked
        clock.advance(0.05)
        streamer.frame(record(2, clock.t, tracked=False))
        streamer.tick()
    for _ in range(30):  # 3 s with no frames at all (camera lost)
        clock.advance(0.1)
        streamer.tick()
    msgs = [decode(d) for d in drain(rx_sock)]
    rx_sock.close()
    streamer.close()
    beats = [m for m in msgs if isinstance(m, Heartbeat)]
    assert len(beats) == 5  # 1, 2, ... 5 s after the last tracked frame
    assert all(b.state == "nothing-tracked" for b in beats)
    assert [b.t_sent_ns - beats[0].t_sent_ns for b in beats] == [i * 1_000_000_000 for i in range(5)]
    assert beats[0].frames == 60 and beats[-1].frames == 80  # counts FRAMEs sent, tracked or not


def test_heartbeat_flows_while_the_reference_is_seen_but_no_limb_is():
    # issue 12.1: 15 s of nothing-tracked (reference seen, no limb) brought no HEARTBEAT
    rx_sock = bound_udp()
    clock = FakeClock()
    streamer = Streamer(make_config(udp_outputs(rx_sock.getsockname()[1], "binary")), clock=clock)
    streamer.start()
    for i in range(20):  # 1 s tracked
        clock.advance(0.05)
        streamer.frame(record(i, clock.t))
        streamer.tick()
    streamer.status("nothing-tracked", "no bracelet in view")
    for i in range(50):  # 2.5 s: the reference in every frame, no limb
        clock.advance(0.05)
        streamer.frame(record(20 + i, clock.t, tracked=False, reference=True))
        streamer.tick()
    msgs = [decode(d) for d in drain(rx_sock)]
    rx_sock.close()
    streamer.close()
    beats = [m for m in msgs if isinstance(m, Heartbeat)]
    assert [(b.state, b.frames) for b in beats] == [("nothing-tracked", 40), ("nothing-tracked", 60)]


def test_a_single_marker_alone_counts_as_tracked_for_the_heartbeat():
    clock = FakeClock()
    cfg = config.parse("markers: {reference: {id: 0, size_mm: 40}, bracelets: {left_wrist: {ids: [1, 2, 3], diameter_mm: 32}},"
                       " singles: {crib: {id: 30, size_mm: 40}}}\n")
    sink = Recording()
    streamer = Streamer(cfg, sinks=[sink], clock=clock)
    streamer.start()
    single = FrameRecord(0, 0, 2000, 2.0, ReferenceState(True, 0.3), {"left_wrist": NOT_SEEN},
                         {"crib": ObjectState(True, (1.0, 2.0, 3.0), (30,), 0.2)})
    for _ in range(40):
        clock.advance(0.05)
        streamer.frame(single)
        streamer.tick()
    streamer.close()
    assert not any(isinstance(decode(m), Heartbeat) for m in sink.messages)


def test_every_message_carries_the_time_it_was_encoded_not_the_time_its_batch_began():
    # issue 12.4: a HELLO and a HEARTBEAT of the same tick had identical t_sent_ns
    clock = FakeClock()
    sink = Recording(on_send=lambda: clock.advance(0.002))  # each send takes 2 ms of the sender's clock
    streamer = Streamer(make_config(), sinks=[sink], clock=clock)
    streamer.start()
    clock.advance(5.0)  # no frames: HELLO due and HEARTBEAT due in the same tick
    streamer.tick()
    streamer.status("camera-lost", "no frame for 2.0 s")
    streamer.frame(record(1, t_ns=clock.t - 30_000_000))
    msgs = [decode(m) for m in sink.messages]
    hello, beat, status, frame = msgs[-4:]
    assert isinstance(hello, Hello) and isinstance(beat, Heartbeat) and isinstance(status, Status)
    assert beat.t_sent_ns - hello.t_sent_ns == 2_000_000
    assert status.t_sent_ns - beat.t_sent_ns == 2_000_000
    assert frame.send_latency_us == 30_000  # capture -> the moment this FRAME was encoded, before its sends


def test_the_first_hello_and_the_starting_status_each_read_the_clock():
    # issue 12 (review): HELLO and STATUS starting carried the same t_sent_ns
    clock = FakeClock()
    sink = Recording(on_send=lambda: clock.advance(0.001))
    Streamer(make_config(), sinks=[sink], clock=clock).start()
    hello, starting = (decode(m) for m in sink.messages)
    assert isinstance(hello, Hello) and isinstance(starting, Status) and starting.state == "starting"
    assert starting.t_sent_ns - hello.t_sent_ns == 1_000_000


def test_send_times_never_decrease_in_msg_seq_order_on_the_real_clock():
    """What protocol.md §1.1 lets a receiver rely on: equal times are allowed, earlier ones are not."""
    sink = Recording()
    streamer = Streamer(make_config(), sinks=[sink])
    streamer.start()
    for i in range(200):
        streamer.frame(record(i, t_ns=time.monotonic_ns() - 20_000_000))
        streamer.status("tracking" if i % 2 else "no-reference")
    streamer.close()
    msgs = [decode(m) for m in sink.messages]
    assert [m.msg_seq for m in msgs] == list(range(len(msgs)))
    sent_us = [(m.t_capture_ns // 1000 + m.send_latency_us) if isinstance(m, Frame) else m.t_sent_ns // 1000
               for m in msgs]
    assert all(b >= a - 1 for a, b in zip(sent_us, sent_us[1:]))  # FRAMEs round latency to the µs


def test_status_is_sent_on_state_changes_only():
    rx_sock = bound_udp()
    streamer = Streamer(make_config(udp_outputs(rx_sock.getsockname()[1], "json")))
    streamer.start()
    for state in ("starting", "tracking", "tracking", "no-reference", "no-reference", "camera-lost", "tracking"):
        streamer.status(state, f"now {state}")
    streamer.close()
    msgs = [decode(d) for d in drain(rx_sock)]
    rx_sock.close()
    assert [(m.state, m.detail) for m in msgs if isinstance(m, Status)] == [
        ("starting", ""), ("tracking", "now tracking"), ("no-reference", "now no-reference"), ("camera-lost", "now camera-lost"),
        ("tracking", "now tracking"), ("stopped", "")]


class Relay:
    """A loopback hop that drops and reorders datagrams on purpose, like a lossy Wi-Fi link."""

    def __init__(self, to_port: int):
        self.inbound = bound_udp()
        self.port = self.inbound.getsockname()[1]
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to = ("127.0.0.1", to_port)

    def forward(self, drop: set[int], swap: set[int]) -> None:
        """Datagram i is dropped if i in drop; i and i+1 are exchanged if i in swap."""
        datagrams = drain(self.inbound)
        i = 0
        while i < len(datagrams):
            if i in swap and i + 1 < len(datagrams):
                order = [i + 1, i]
                i += 2
            else:
                order = [i]
                i += 1
            for j in order:
                if j not in drop:
                    self.out.sendto(datagrams[j], self.to)
        self.inbound.close()
        self.out.close()


def test_client_counts_loss_and_reordering_induced_by_a_relay():
    rx_sock = bound_udp()
    relay = Relay(rx_sock.getsockname()[1])
    streamer = Streamer(make_config(udp_outputs(relay.port, "binary")))
    streamer.start()
    for i in range(100):  # datagrams 0 and 1 are the HELLO and STATUS starting, datagram k is frame k-2
        streamer.frame(record(i))
    relay.forward(drop={10, 11, 12, 50, 99}, swap={20, 30, 70})
    rx = Receiver()
    got = [g for g in (rx.feed(d) for d in drain(rx_sock)) if g is not None]
    rx_sock.close()
    streamer.close()
    assert rx.seq.lost == 5
    assert rx.seq.reordered == 3
    assert rx.seq.received == 97
    assert rx.seq.loss_fraction == pytest.approx(5 / 102)
    late = [g.message.seq for g in got if g.late]
    assert late == [18, 28, 68]  # the frame that arrived after its successor is flagged stale


def test_socket_errors_other_than_refused_are_counted_not_raised():
    # 192.0.2.1 (TEST-NET-1): no route from a loopback-only sandbox, or a route that goes nowhere
    streamer = Streamer(make_config("[{type: udp, host: 192.0.2.1, port: 9, format: binary}]"))
    streamer.start()
    for i in range(10):
        streamer.frame(record(i))
    s = streamer.stats()["sinks"][streamer.sinks[0].description]
    streamer.close()
    assert s["sent"] + s["unreachable"] + s["errors"] + s["not_ready"] + s["refused"] == 12


def test_broadcast_to_the_loopback_broadcast_address():
    rx_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx_sock.bind(("0.0.0.0", 0))
    port = rx_sock.getsockname()[1]
    streamer = Streamer(make_config(udp_outputs(port, "json", host="127.255.255.255", broadcast="true")))
    assert "broadcast" in streamer.sinks[0].description
    streamer.start()
    streamer.frame(record(3))
    streamer.close()
    msgs = [decode(d) for d in drain(rx_sock)]
    rx_sock.close()
    assert [m.seq for m in msgs if isinstance(m, Frame)] == [3]


def test_send_failures_are_rate_limited_in_the_log(caplog):
    streamer = Streamer(make_config(udp_outputs(free_udp_port(), "binary")))
    streamer.start()
    for i in range(300):
        streamer.frame(record(i))
    streamer.close()
    refused = [r for r in caplog.records if "refused" in r.getMessage()]
    assert 1 <= len(refused) <= 2  # not 150 lines of the same complaint


class BrokenSink:
    description = "broken"
    format = "binary"

    def send(self, message: bytes) -> None:
        raise RuntimeError("a bug in a sink")

    def stats(self) -> dict:
        return {}

    def close(self) -> None:
        pass


def test_frame_never_raises_on_a_bad_record_or_a_broken_sink():
    rx_sock = bound_udp()
    cfg = make_config(udp_outputs(rx_sock.getsockname()[1], "binary"))
    from movitd.sinks import make_sinks
    streamer = Streamer(cfg, sinks=[BrokenSink(), *make_sinks(cfg.outputs)])
    streamer.start()
    bad = record(1)
    bad.limbs["left_wrist"] = type(bad.limbs["left_wrist"])(True, (float("nan"), 0.0, 0.0), (1,))
    streamer.frame(bad)  # cannot be encoded: counted, not raised
    streamer.frame(record(2))  # the broken sink does not starve the UDP one
    errors = streamer.stats()["errors"]
    streamer.close()
    frames = [m for m in map(decode, drain(rx_sock)) if isinstance(m, Frame)]
    rx_sock.close()
    assert [f.seq for f in frames] == [2]
    assert errors == 4  # the NaN record, and the broken sink raising on the HELLO, STATUS starting and frame 2


# --- one window for two outputs across a SIGHUP reload (issue 12, reviewer's finding 1) -----------

def _capture_a_reload(tmp_path, key_file=None):
    """A real Daemon (movitd/service.py) streaming binary over UDP, reloaded as SIGHUP does after
    20 FRAMEs and stopped 20 FRAMEs into the new session: every datagram, in the order sent."""
    from movitd.notify import Notifier
    from movitd.service import Daemon, Setup

    rx = bound_udp()
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    auth = f"auth: {{key_file: {key_file}}}\n" if key_file else ""
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text("camera: {backend: synthetic, mode: [640, 480], fps: 30, synthetic: {seed: 2, background: clean}}\n"
                   "markers: {reference: {id: 0, size_mm: 60}}\n"
                   f"outputs: [{{type: udp, host: 127.0.0.1, port: {rx.getsockname()[1]}, format: binary}}]\n"
                   "status: {interval_s: 5}\n" + auth)
    daemon = Daemon(Setup.load(cfg), Notifier(None, None))
    runner = threading.Thread(target=daemon.run, daemon=True)
    got: list[bytes] = []
    rx.settimeout(30)
    runner.start()
    try:
        sessions: list[int] = []
        frames_since_hello, reloaded = 0, False
        while True:
            data = rx.recv(65535)
            got.append(data)
            m = decode(data)
            hellos = len(sessions)
            if isinstance(m, Hello) and m.session not in sessions:
                sessions.append(m.session)
                hellos, frames_since_hello = hellos + 1, 0
            elif isinstance(m, Frame):
                frames_since_hello += 1
            if frames_since_hello == 20 and hellos == 1 and not reloaded:
                daemon.reload()
                reloaded = True
            if frames_since_hello == 20 and hellos == 2:
                daemon.stop()
            if isinstance(m, Status) and m.state == "stopped" and hellos == 2:
                return got
    finally:
        daemon.stop()
        runner.join(30)
        rx.close()


def _two_outputs(messages: list[bytes], lag: int) -> list[bytes]:
    """What a receiver fed by UDP and serial gets: every message twice, the second copy `lag`
    messages behind the first (the serial line drains slower than loopback UDP)."""
    merged = []
    for i in range(len(messages) + lag):
        if i < len(messages):
            merged.append(messages[i])
        if i >= lag:
            merged.append(messages[i - lag])
    return merged


@pytest.mark.parametrize("keyed", [False, True], ids=["unkeyed", "hmac"])
def test_one_window_for_two_outputs_survives_a_reload(tmp_path, keyed):
    """The slower output's copies of the old session's last messages arrive after the new
    session's HELLO. msg_seq runs on across the reload, so they are duplicates of what the faster
    output delivered: every FRAME of both sessions arrives once, none late, none taken as a replay."""
    key_file = None
    if keyed:
        key_file = tmp_path / "movitd.key"
        key_file.write_text("movitd-test-key-0123456789abcdef\n")
        key_file.chmod(0o600)
    sent = _capture_a_reload(tmp_path, key_file)
    decoded = [decode(m) for m in sent]
    sessions = [m.session for m in decoded if isinstance(m, Hello)]
    assert len(set(sessions)) == 2
    old, new = sessions[0], sessions[-1]
    seqs = [m.msg_seq for m in decoded]
    assert seqs == list(range(len(sent))), "msg_seq counts the process's messages, across the reload"
    expected = {(s, m.seq) for s, m in _frames_by_session(decoded)}

    for lag in (1, 5, 30):
        rx = Receiver(key=key_file.read_bytes().strip() if keyed else None)
        delivered = []
        for data in _two_outputs(sent, lag):
            got = rx.feed(data)
            if got is not None:
                delivered.append(got)
        frames = [(g.session, g.message.seq) for g in delivered if isinstance(g.message, Frame)]
        assert sorted(frames) == sorted(expected), f"lag {lag}: every FRAME once, in its own session"
        assert not any(g.late for g in delivered), f"lag {lag}"
        assert rx.seq.lost == 0 and rx.seq.duplicates == len(sent) and rx.seq.restarts == 0
        assert dict(rx.rejected) == {} and rx.sessions == 2 and rx.hello.session == new
        assert {g.session for g in delivered} == {old, new}


def _frames_by_session(decoded):
    session = None
    for m in decoded:
        if isinstance(m, Hello):
            session = m.session
        elif isinstance(m, Frame):
            yield session, m


def test_a_json_udp_output_whose_frames_exceed_one_datagram_is_told_at_start(caplog):
    import logging

    from movitd import config
    from movitd.stream import Streamer
    singles = "".join(f"    single_{i}: {{id: {30 + i}, size_mm: 30}}\n" for i in range(12))
    cfg = config.parse("markers:\n  reference: {id: 0, size_mm: 60}\n  singles:\n" + singles +
                       "outputs:\n  - {type: udp, host: 127.0.0.1, port: 9, format: json}\n"
                       "  - {type: udp, host: 127.0.0.1, port: 9, format: binary}\n")
    with caplog.at_level(logging.WARNING, logger="movitd.stream"):
        Streamer(cfg).close()
    warned = [r.getMessage() for r in caplog.records if "IP fragments" in r.getMessage()]
    assert len(warned) == 1 and "2626 bytes" in warned[0] and "binary sends 258 bytes" in warned[0]
