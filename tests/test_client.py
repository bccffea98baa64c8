"""The receiving side: sequence bookkeeping, sessions, authentication, and `movitd listen`."""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys
import time

import pytest

from movitd.client import Receiver, SeqTracker, udp_messages
from movitd.protocol import Encoder, Frame, Hello
from movitd.records import ReferenceState
from movitd.stream import Streamer

from streaming_helpers import LIMBS, bound_udp, drain, make_config, record

KEY = b"0123456789abcdef0123456789abcdef"


# --- sequence numbers ---------------------------------------------------------------------------

def feed(tracker: SeqTracker, seqs) -> list[str]:
    return [tracker.update(s) for s in seqs]


def test_gaps_count_as_lost_and_late_arrivals_turn_lost_into_reordered():
    t = SeqTracker()
    assert feed(t, [0, 1, 2, 5, 3, 6, 6, 3]) == ["new", "new", "new", "new", "late", "new", "duplicate", "duplicate"]
    assert (t.received, t.lost, t.reordered, t.duplicates) == (6, 1, 1, 2)  # 4 never came


def test_sequence_numbers_wrap_at_two_to_the_32():
    t = SeqTracker()
    assert feed(t, [2**32 - 2, 2**32 - 1, 0, 2, 1]) == ["new", "new", "new", "new", "late"]
    assert t.lost == 0 and t.reordered == 1


def test_a_number_far_behind_means_the_sender_restarted():
    t = SeqTracker(window=64)
    feed(t, range(1000, 1100))
    assert t.update(3) == "restart" and t.restarts == 1 and t.lost == 0
    assert t.update(4) == "new"


def test_loss_fraction_is_lost_over_expected():
    t = SeqTracker()
    feed(t, [0, 1, 2, 3, 8, 9])  # 4..7 lost
    assert t.loss_fraction == pytest.approx(4 / 10)


# --- the Receiver -------------------------------------------------------------------------------

def hello(session: int, digest: str = "00112233aabbccdd", msg_seq: int = 0) -> Hello:
    return Hello(msg_seq, session, 0, digest, 40.0, "movitd test", LIMBS, ())


def test_a_new_session_in_hello_restarts_the_books_without_counting_loss():
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.hello_binary(hello(1)))
    for i in range(1, 50):
        rx.feed(enc.frame_binary(record(i), i, 2_000_000_000))
    rx.feed(enc.hello_binary(hello(2)))  # daemon restarted: msg_seq starts over
    got = rx.feed(enc.frame_binary(record(0), 1, 2_000_000_000))
    assert got is not None and not got.late
    assert rx.seq.lost == 0 and rx.seq.restarts == 0 and rx.hello.session == 2


def test_a_reload_continues_msg_seq_and_the_old_sessions_late_messages_keep_their_own_names():
    """A reload's HELLO is newer than the old session's messages: the window goes on, and a
    message of the old session that the faster output lost arrives late, named by its own HELLO."""
    renamed = ("a", "b", "c", "d")
    rx = Receiver()
    rx.feed(Encoder(LIMBS).hello_binary(hello(1)))
    for i in range(1, 10):
        if i != 8:  # msg 8 is lost on the faster output
            rx.feed(Encoder(LIMBS).frame_binary(record(i), i, 2_000_000_000))
    rx.feed(Encoder(renamed).hello_binary(Hello(10, 2, 0, "ffffffffffffffff", 40.0, "t", renamed, ())))
    rx.feed(Encoder(renamed).frame_binary(record(0), 11, 2_000_000_000))
    late = rx.feed(Encoder(LIMBS).frame_binary(record(8), 8, 2_000_000_000))  # from the slower output
    assert late is not None and late.late and late.session == 1
    assert tuple(late.message.by_name()) == LIMBS
    assert rx.feed(Encoder(LIMBS).frame_binary(record(9), 9, 2_000_000_000)) is None  # a duplicate
    assert rx.seq.lost == 0 and rx.seq.reordered == 1 and rx.sessions == 2 and rx.hello.session == 2
    assert rx.state is None or rx.state != "stopped"


def test_an_old_sessions_hello_arriving_late_does_not_switch_the_session_back():
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.hello_binary(hello(1, msg_seq=0)))
    for i in range(1, 5):
        rx.feed(enc.frame_binary(record(i), i, 2_000_000_000))  # the periodic HELLO, 5, is lost
    rx.feed(enc.hello_binary(hello(2, msg_seq=6)))
    rx.feed(Encoder(LIMBS).frame_binary(record(0), 7, 2_000_000_000))
    got = rx.feed(enc.hello_binary(hello(1, msg_seq=5)))  # the slower output's copy
    assert got is not None and got.late and got.session == 1
    assert rx.hello.session == 2 and rx.sessions == 2
    got = rx.feed(enc.frame_binary(record(1), 8, 2_000_000_000))
    assert got is not None and got.session == 2 and not got.late


def test_a_restart_after_a_short_run_resets_the_window_even_within_64_messages():
    """The process restarted: its HELLO is msg_seq 0 again, behind the old run's few messages."""
    enc = Encoder(LIMBS)
    rx = Receiver(key=None)
    rx.feed(enc.hello_binary(hello(1)))
    for i in range(1, 10):
        rx.feed(enc.frame_binary(record(i), i, 2_000_000_000))
    rx.feed(enc.hello_binary(hello(2, msg_seq=0)))
    got = [rx.feed(enc.frame_binary(record(i), i, 2_000_000_000)) for i in range(1, 5)]
    assert all(g is not None and not g.late and g.session == 2 for g in got)
    assert rx.seq.lost == 0 and rx.seq.duplicates == 0 and rx.sessions == 2


def test_a_changed_configuration_digest_within_a_session_is_noticed():
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.hello_binary(hello(1, "00112233aabbccdd", 0)))
    rx.feed(enc.hello_binary(hello(1, "ffffffffffffffff", 1)))
    assert rx.digest_changes == 1 and rx.hello.digest == "ffffffffffffffff"


def test_capture_to_receive_latency_only_when_the_clocks_are_the_same():
    enc = Encoder(LIMBS)
    msg = enc.frame_binary(record(1, t_ns=5_000_000_000), 0, 5_010_000_000)
    same = Receiver(same_clock=True)
    same.feed(msg, t_recv_ns=5_012_000_000)
    assert same.recv_latency_us.mean == pytest.approx(12_000) and same.send_latency_us.mean == 10_000
    other = Receiver()
    other.feed(msg, t_recv_ns=5_012_000_000)
    assert "recv_latency_us" not in other.summary() and other.summary()["send_latency_us"]["mean"] == 10_000


def test_with_a_key_forged_untagged_and_replayed_datagrams_are_dropped(tmp_path):
    rx_sock = bound_udp()
    port = rx_sock.getsockname()[1]
    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    streamer = Streamer(make_config(f"[{{type: udp, host: 127.0.0.1, port: {port}, format: binary}}]",
                                    key_file=str(key_file)))
    streamer.start()
    for i in range(5):
        streamer.frame(record(i))
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.sendto(Encoder(LIMBS).frame_binary(record(666), 100, 0), ("127.0.0.1", port))  # untagged
    attacker.sendto(Encoder(LIMBS, key=b"a guessed key, not the real one").frame_binary(record(667), 101, 0),
                    ("127.0.0.1", port))  # forged
    datagrams = drain(rx_sock, 0.3)
    attacker.sendto(datagrams[2], ("127.0.0.1", port))  # a recorded genuine frame, replayed
    streamer.close()
    datagrams += drain(rx_sock, 0.3)
    attacker.close()
    rx_sock.close()
    rx = Receiver(key=KEY)
    got = [g for g in (rx.feed(d) for d in datagrams) if g is not None]
    frames = [g.message for g in got if isinstance(g.message, Frame)]
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4] and all(f.authenticated for f in frames)
    assert rx.rejected["untagged"] == 1 and rx.rejected["hmac"] == 1
    assert rx.seq.duplicates == 1  # the replay inside the window is dropped as a duplicate


def test_with_a_key_an_old_message_outside_the_window_is_a_replay_not_a_restart():
    enc = Encoder(LIMBS, key=KEY)
    rx = Receiver(key=KEY)
    old = enc.frame_binary(record(1), 1, 0)
    rx.feed(enc.hello_binary(hello(9)))
    for i in range(1, 200):
        rx.feed(enc.frame_binary(record(i), i, 0))
    assert rx.feed(old) is None and rx.rejected["replay"] == 1 and rx.seq.restarts == 0


def test_with_a_key_a_replayed_old_message_leaves_the_loss_count_alone():
    enc = Encoder(LIMBS, key=KEY)
    rx = Receiver(key=KEY)
    rx.feed(enc.hello_binary(hello(9)))
    old = enc.frame_binary(record(1), 1, 0)
    for i in range(1, 200):
        rx.feed(enc.frame_binary(record(i), i, 0))
    assert rx.feed(old) is None
    for i in range(200, 210):  # the genuine stream goes on
        assert rx.feed(enc.frame_binary(record(i), i, 0)) is not None
    assert rx.seq.lost == 0 and rx.seq.received == 210 and rx.rejected["replay"] == 1


def test_without_a_key_a_message_far_behind_resets_the_window_and_is_delivered():
    rx = Receiver()
    enc = Encoder(LIMBS)
    for i in range(100, 200):
        rx.feed(enc.frame_binary(record(i), i, 0))
    got = rx.feed(enc.frame_binary(record(0), 0, 0))  # the daemon restarted; its HELLO was lost
    assert got is not None and not got.late and rx.seq.restarts == 1 and rx.seq.highest == 0
    assert rx.feed(enc.frame_binary(record(1), 1, 0)) is not None and rx.seq.lost == 0


def test_the_streamer_refuses_a_key_file_others_can_read(tmp_path):
    key = tmp_path / "key"
    key.write_bytes(KEY)
    key.chmod(0o644)
    with pytest.raises(ValueError, match="chmod 600"):
        Streamer(make_config("[]", key_file=str(key)))
    with pytest.raises(ValueError, match="missing"):
        Streamer(make_config("[]", key_file=str(tmp_path / "absent")))


def test_client_imports_without_opencv_or_numpy():
    code = ("import sys; sys.modules['cv2'] = None; sys.modules['numpy'] = None; sys.modules['yaml'] = None\n"
            "import movitd.client, movitd.protocol\nprint('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert out.stdout.strip() == "ok", out.stderr


def test_udp_messages_iterates_until_silence():
    rx_sock = bound_udp()
    streamer = Streamer(make_config(f"[{{type: udp, host: 127.0.0.1, port: {rx_sock.getsockname()[1]}, "
                                    "format: json}]"))
    streamer.start()
    for i in range(10):
        streamer.frame(record(i))
    streamer.close()
    rx = Receiver()
    got = list(udp_messages(sock=rx_sock, receiver=rx, timeout_s=0.3))
    rx_sock.close()
    assert [g.message.seq for g in got if isinstance(g.message, Frame)] == list(range(10))


# --- movitd listen ------------------------------------------------------------------------------

def udp_port_bound(port: int) -> bool:
    """Whether some socket on this machine is bound to UDP `port` (Linux /proc/net/udp)."""
    with open("/proc/net/udp") as f:
        return any(int(line.split()[1].rsplit(":", 1)[1], 16) == port for line in list(f)[1:])


def run_listen(args: list[str], send, port: int, timeout_s: float = 60):
    proc = subprocess.Popen([sys.executable, "-m", "movitd", "listen", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout_s  # a loaded machine may take seconds to start python
        while not udp_port_bound(port):
            assert proc.poll() is None and time.monotonic() < deadline, "movitd listen did not bind its port"
            time.sleep(0.02)
        send()
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, err


def test_listen_prints_frames_as_json_and_a_summary(tmp_path):
    from streaming_helpers import free_udp_port
    port = free_udp_port()

    def send():
        streamer = Streamer(make_config(f"[{{type: udp, host: 127.0.0.1, port: {port}, format: binary}}]"))
        streamer.start()
        for i in range(40):
            streamer.frame(record(i, t_ns=time.monotonic_ns()))
            time.sleep(0.03)  # 33 Hz for 1.2 s: the live line appears once
        streamer.close()

    code, out, err = run_listen(["--udp", str(port), "--json", "--count", "40", "--same-clock"], send, port)
    assert code == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    frames = [d for d in lines if d["class"] == "FRAME"]
    assert lines[0]["class"] == "HELLO" and len(frames) == 40
    assert isinstance(lines[0]["session"], int) and lines[0]["limbs"] == list(LIMBS)  # as the wire's HELLO
    assert frames[0]["rx_session"] == f"{lines[0]['session']:08x}"
    assert frames[0]["limbs"]["left_wrist"]["valid"] is True and "singles" not in frames[0]
    assert set(frames[0]) >= {"msg_seq", "seq", "t_capture_ns", "exposure_us", "gain", "reference", "limbs",
                              "latency_us"}  # the wire's JSON FRAME keys (docs/protocol.md §3)
    assert frames[0]["limbs"]["left_wrist"]["n_faces"] == 2 and "pos_mm" in frames[0]["limbs"]["left_wrist"]
    assert "frames/s" in err and "loss 0.00%" in err and "dropped by the daemon 0" in err
    summary = json.loads(err.split("summary ", 1)[1])
    assert summary["frames"] == 40 and summary["lost"] == 0 and summary["hello"]["limbs"] == list(LIMBS)
    assert summary["recv_latency_us"]["n"] == 40


def test_listen_with_a_key_drops_untagged_frames(tmp_path):
    from streaming_helpers import free_udp_port
    port = free_udp_port()
    key = tmp_path / "key"
    key.write_bytes(KEY)
    key.chmod(0o600)

    def send():
        plain = Streamer(make_config(f"[{{type: udp, host: 127.0.0.1, port: {port}, format: json}}]"))
        plain.start()
        for i in range(5):
            plain.frame(record(i))
        plain.close()

    # listen ends after 5 s of silence: ample for this process to send once the port is bound
    code, out, err = run_listen(["--udp", str(port), "--key-file", str(key), "--timeout", "5"], send, port)
    assert code == 0, err
    assert "FRAME" not in out
    summary = json.loads(err.split("summary ", 1)[1])
    assert summary["frames"] == 0 and summary["rejected"]["untagged"] == 8  # HELLO, 2 STATUS, 5 FRAMEs


def test_listen_shows_uncertainty_speed_blur_and_a_held_reference():
    from streaming_helpers import free_udp_port
    port = free_udp_port()

    def send():
        streamer = Streamer(make_config(f"[{{type: udp, host: 127.0.0.1, port: {port}, format: binary}}]"))
        streamer.start()
        held = record(1)
        held = dataclasses.replace(held, reference=ReferenceState(True, 0.4, held=True, age_ms=75.0))
        streamer.frame(held)
        streamer.frame(record(4))  # sensor frames 2 and 3 were never tracked
        streamer.close()

    code, out, err = run_listen(["--udp", str(port), "--count", "2"], send, port)
    assert code == 0, err
    assert json.loads(err.split("summary ", 1)[1])["frames_skipped_by_daemon"] == 2
    frame = next(line for line in out.splitlines() if line.startswith("FRAME"))
    parts = frame.split(" | ")
    assert parts[0].endswith("ref held 75 ms")
    assert parts[1] == "left_wrist 1.0 -20.5 300.2 ±1.5 0 mm/s"
    assert parts[4] == "right_ankle 31.0 -17.5 300.2 ±4.5 300 mm/s FAST"


def test_an_ended_sessions_hello_numbered_ahead_never_moves_the_window_even_with_a_key():
    """A restart, then a replayed HELLO of the run before it (numbered far above the new run's):
    it must not drag the window ahead and make the genuine messages look like replays."""
    enc = Encoder(LIMBS, key=KEY)
    rx = Receiver(key=KEY)
    rx.feed(enc.hello_binary(hello(1, msg_seq=0)))
    for i in range(1, 4000):
        rx.feed(enc.frame_binary(record(i), i, 2_000_000_000))
    rx.feed(enc.hello_binary(hello(2, msg_seq=0)))  # the process restarted: 0 again
    for i in range(1, 10):
        assert rx.feed(enc.frame_binary(record(i), i, 2_000_000_000)) is not None
    assert rx.feed(enc.hello_binary(hello(1, msg_seq=3999))) is None  # replayed
    assert rx.stale_hellos == 1 and rx.hello.session == 2
    for i in range(10, 20):
        assert rx.feed(enc.frame_binary(record(i), i, 2_000_000_000)) is not None
    assert rx.seq.lost == 0 and rx.rejected["replay"] == 0


def test_frame_seq_gaps_count_as_daemon_drops_only_where_no_message_was_lost_between():
    enc = Encoder(LIMBS)
    rx = Receiver()
    rx.feed(enc.hello_binary(hello(1)))
    rx.feed(enc.frame_binary(record(10), 1, 2_000_000_000))
    rx.feed(enc.frame_binary(record(12), 2, 2_000_000_000))  # msg_seq consecutive: frame 11 was dropped by the daemon
    assert rx.frame_gaps == 1
    rx.feed(enc.frame_binary(record(15), 4, 2_000_000_000))  # msg 3 lost on the link: frames 13-14 unknown
    assert rx.frame_gaps == 1 and rx.seq.lost == 1
