"""The receiver's books at their edges: the reorder window's last slot and the first beyond it,
the half-range of 32-bit msg_seq, a HELLO whose msg_seq was already seen, skipped camera frames."""

from __future__ import annotations

import pytest

from movitd.client import HALF, WINDOW, Receiver, SeqTracker
from movitd.protocol import Encoder, Heartbeat, Hello, Status

from streaming_helpers import LIMBS, record


def tracker_at(highest: int, window: int = WINDOW) -> SeqTracker:
    t = SeqTracker(window)
    for s in range(highest - window - 5, highest + 1):
        t.update(s & 0xFFFFFFFF)
    return t


def test_the_window_is_64_messages():
    assert WINDOW == 64 and SeqTracker().window == 64


def test_an_arrival_63_behind_is_late_and_64_behind_is_a_restart():
    t = SeqTracker()
    t.update(1000)
    assert t.update(1000 + 63 + 1) == "new" and t.lost == 63
    assert t.update(1001) == "late" and (t.lost, t.reordered) == (62, 1)  # 63 behind: the last slot
    t = SeqTracker()
    t.update(1000)
    t.update(1064)
    assert t.update(1000) == "restart" and t.restarts == 1  # 64 behind: the first beyond the window
    assert t.highest == 1000


def test_with_restarts_not_allowed_64_behind_is_a_replay_and_leaves_the_books():
    t = SeqTracker()
    t.update(1000)
    t.update(1064)
    books = (t.received, t.lost, t.reordered, t.duplicates, t.restarts, t.highest)
    assert t.update(1000, restart_allowed=False) == "replay"
    assert (t.received, t.lost, t.reordered, t.duplicates, t.restarts, t.highest) == books
    assert t.update(1001, restart_allowed=False) == "late"


def test_a_late_message_seen_twice_is_a_duplicate_the_second_time_even_in_the_last_slot():
    t = SeqTracker()
    t.update(0)
    t.update(64)  # 1..63 lost
    assert t.update(1) == "late"
    assert t.update(1) == "duplicate" and t.duplicates == 1 and t.reordered == 1 and t.lost == 62


def test_a_received_message_leaves_the_window_64_arrivals_later():
    t = SeqTracker()
    for s in range(0, 64):
        t.update(s)
    assert t.update(0) == "duplicate"  # 63 behind, received
    t.update(64)
    assert t.update(0) == "restart"  # now 64 behind: out of the window, whatever it was


def test_newer_means_ahead_by_less_than_half_the_32_bit_range():
    t = SeqTracker()
    assert t.is_newer(5)  # nothing seen yet
    t.update(10)
    assert not t.is_newer(10)
    assert t.is_newer(11)
    assert t.is_newer((10 + HALF - 1) & 0xFFFFFFFF)
    assert not t.is_newer((10 + HALF) & 0xFFFFFFFF)
    assert not t.is_newer(9)


def test_ahead_by_just_under_half_is_new_with_the_gap_lost_and_wraps():
    t = SeqTracker()
    t.update(2**32 - 1)
    assert t.update(0) == "new" and t.lost == 0
    assert t.update(3) == "new" and t.lost == 2


def test_loss_fraction_with_nothing_received_is_zero():
    assert SeqTracker().loss_fraction == 0.0


# --- the Receiver -------------------------------------------------------------------------------

def hello(session: int, msg_seq: int) -> Hello:
    return Hello(msg_seq, session, 0, "00112233aabbccdd", 40.0, "t", LIMBS, ())


def session_1_to_msg_seq_9() -> tuple[Encoder, Receiver]:
    """A receiver that heard session 1's HELLO (msg_seq 0) and its frames 1..9."""
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.hello_binary(hello(1, 0)))
    for i in range(1, 10):
        rx.feed(enc.frame_binary(record(i), i, 2_000_000_000))
    return enc, rx


def test_a_hello_of_a_new_session_with_an_equal_msg_seq_is_a_restart_and_is_delivered():
    """Not newer than what was seen: the daemon restarted, so the window starts over at it."""
    enc, rx = session_1_to_msg_seq_9()
    got = rx.feed(enc.hello_binary(hello(2, 9)))
    assert got is not None and got.session == 2 and not got.late
    assert rx.hello.session == 2 and rx.sessions == 2
    after = [rx.feed(enc.frame_binary(record(i), 9 + i, 2_000_000_000)) for i in (1, 2)]
    assert all(a is not None and a.session == 2 and not a.late for a in after)
    assert rx.seq.lost == 0 and rx.seq.duplicates == 0


def test_a_hello_of_the_same_session_with_an_equal_msg_seq_is_a_duplicate():
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.hello_binary(hello(1, 4)))
    assert rx.feed(enc.hello_binary(hello(1, 4))) is None
    assert rx.seq.duplicates == 1 and rx.sessions == 1


def test_camera_frames_the_daemon_skipped_are_counted_from_in_order_frames_only():
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.hello_binary(hello(1, 0)))
    for msg_seq, frame_seq in ((1, 100), (2, 101), (3, 102)):
        rx.feed(enc.frame_binary(record(frame_seq), msg_seq, 2_000_000_000))
    assert rx.frame_gaps == 0
    rx.feed(enc.frame_binary(record(105), 4, 2_000_000_000))  # 103, 104 skipped by the daemon, msg_seq in order
    assert rx.frame_gaps == 2
    rx.feed(enc.frame_binary(record(107), 6, 2_000_000_000))  # msg_seq 5 lost on the link: 106 no daemon skip
    assert rx.frame_gaps == 2
    late = rx.feed(enc.frame_binary(record(106), 5, 2_000_000_000))  # and late, it changes nothing
    assert late.late and rx.frame_gaps == 2
    rx.feed(enc.frame_binary(record(108), 7, 2_000_000_000))
    assert rx.frame_gaps == 2 and rx.frames == 7  # the late one is a frame received all the same
    assert rx.summary()["frames_skipped_by_daemon"] == 2


def test_a_late_heartbeat_or_status_does_not_overwrite_the_state():
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.heartbeat_binary(Heartbeat(1, 0, "tracking", 0)))
    rx.feed(enc.heartbeat_binary(Heartbeat(3, 0, "no-reference", 0)))
    assert rx.state == "no-reference"
    got = rx.feed(enc.heartbeat_binary(Heartbeat(2, 0, "tracking", 0)))
    assert got.late and rx.state == "no-reference"
    got = rx.feed(enc.status_binary(Status(0, 0, "starting", "late")))
    assert got.late and rx.state == "no-reference"
    rx.feed(enc.status_binary(Status(4, 0, "camera-lost", "cable")))
    assert rx.state == "camera-lost"


@pytest.mark.parametrize("tamper, reason", [
    (lambda m: m[:-1] + bytes([m[-1] ^ 1]), "crc"),
    (lambda m: b"XX" + m[2:], "magic"),
    (lambda m: m[:5], "truncated"),
    (lambda m: m + b"\x00", "length"),
])
def test_rejects_are_counted_by_reason(tamper, reason):
    rx = Receiver()
    msg = Encoder(LIMBS).heartbeat_binary(Heartbeat(1, 0, "tracking", 0))
    assert rx.feed(tamper(msg)) is None
    assert dict(rx.rejected) == {reason: 1}
    assert rx.summary()["rejected"] == {reason: 1} and rx.summary()["received"] == 0


def test_the_summary_reports_loss_in_percent_and_latency_statistics():
    enc = Encoder(LIMBS)
    rx = Receiver()
    for msg_seq in (0, 1, 2, 4):  # 3 lost: 1 of 5
        rx.feed(enc.frame_binary(record(msg_seq, t_ns=1_000_000_000), msg_seq, 1_000_000_000 + 1000 * (msg_seq + 1)))
    s = rx.summary()
    assert s["lost"] == 1 and s["loss_pct"] == 20.0 and s["received"] == 4 and s["frames"] == 4
    assert s["send_latency_us"] == {"n": 4, "mean": 2.8, "max": 5.0}  # (1 + 2 + 3 + 5) / 4 us


def test_every_message_received_in_order_is_a_duplicate_when_it_comes_again_within_the_window():
    t = SeqTracker()
    for s in range(100, 110):
        assert t.update(s) == "new"
    assert [t.update(s) for s in range(100, 110)] == ["duplicate"] * 10
    assert (t.duplicates, t.lost, t.reordered, t.received) == (10, 0, 0, 10)


def test_unknown_types_and_digest_changes_are_counted_one_each():
    enc = Encoder(LIMBS)
    rx = Receiver()
    unknown = enc._pack(9, 1, b"")  # a type this receiver does not know, valid CRC
    assert rx.feed(unknown) is None
    assert rx.feed(enc._pack(9, 2, b"")) is None
    assert rx.unknown == 2 and rx.summary()["unknown"] == 2
    for k, digest in enumerate(("00112233aabbccdd", "1111111111111111", "2222222222222222")):
        rx.feed(enc.hello_binary(Hello(3 + k, 7, 0, digest, 40.0, "t", LIMBS, ())))
    assert rx.digest_changes == 2 and rx.sessions == 1


def test_after_a_restart_a_message_numbered_below_its_hello_is_late_in_the_new_session():
    enc, rx = session_1_to_msg_seq_9()
    rx.feed(enc.hello_binary(hello(2, 5)))  # not newer than 9: a restart
    got = rx.feed(enc.frame_binary(record(3), 3, 2_000_000_000))
    assert got is not None and got.late and got.session == 2
    assert tuple(got.message.by_name()) == LIMBS


def test_the_summary_names_the_session_it_heard():
    rx = Receiver(same_clock=True)
    rx.feed(Encoder(LIMBS).hello_binary(Hello(0, 0xAB, 0, "00112233aabbccdd", 40.0, "movitd 9", LIMBS, ("s",))))
    assert rx.summary()["hello"] == {"session": "000000ab", "daemon": "movitd 9", "digest": "00112233aabbccdd",
                                     "limbs": list(LIMBS), "singles": ["s"], "fps": 40.0, "proto": "1.1"}
    assert rx.summary()["recv_latency_us"] == {"n": 0, "mean": None, "max": 0.0}
    assert "recv_latency_us" not in Receiver().summary()


def test_a_frame_that_is_no_cobs_is_counted_and_the_frame_after_it_still_read(tmp_path):
    """Over a real pty pair: each write is a broken frame and a good one, in one chunk."""
    import shutil
    import threading
    import time

    import serial

    from movitd.client import serial_messages
    from movitd.protocol import serial_frame

    if shutil.which("socat") is None:
        pytest.skip("socat not installed (apt install socat)")
    from test_serial import PtyPair

    pty = PtyPair(tmp_path).start()
    rx, got = Receiver(), []
    try:
        listener = threading.Thread(target=lambda: got.extend(
            serial_messages(pty.b, receiver=rx, timeout_s=1.0, reopen=False)), daemon=True)
        listener.start()
        port = serial.Serial(pty.a, 115200)
        deadline = time.monotonic() + 20
        k = 0
        while not got and time.monotonic() < deadline:  # the listener's open flushes what came before
            k += 1
            port.write(b"\x05ab\x00" + serial_frame(Encoder(LIMBS).heartbeat_binary(Heartbeat(k, 0, "tracking", 0))))
            time.sleep(0.02)
        port.close()
        listener.join(10)
    finally:
        pty.stop()
    assert got and all(isinstance(g.message, Heartbeat) for g in got)
    assert rx.rejected["cobs"] >= len(got)
