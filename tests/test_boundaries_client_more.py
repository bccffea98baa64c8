"""The receiver's books at their edges: a number exactly `window` behind is not a late arrival, nothing
is late before anything was seen; the summary's state and sessions; a message rejected for no named
reason counts as malformed; a session file's cut-short last line counted; the UDP socket bound to its
multicast group, and a port in use named with the system's reason."""

from __future__ import annotations

import socket

import pytest

from movitd.client import WINDOW, Receiver, SeqTracker, session_messages, udp_socket
from movitd.protocol import Encoder, Heartbeat, Hello

from streaming_helpers import LIMBS


def test_nothing_is_within_the_window_before_anything_was_seen():
    s = SeqTracker(WINDOW)
    assert not s.within(0) and not s.within(5)


@pytest.mark.parametrize("behind, within", [(0, True), (WINDOW - 1, True), (WINDOW, False)])
def test_a_number_is_within_the_window_up_to_window_minus_one_behind(behind, within):
    s = SeqTracker(WINDOW)
    s.update(1000)
    assert s.within(1000 - behind) is within


def hello(seq: int, session: int) -> bytes:
    return Encoder(LIMBS).encode(Hello(seq, session, 1, "0" * 16, 40.0, "movitd", LIMBS, ()), "json")


def test_the_summary_says_the_state_and_the_sessions_announced():
    rx = Receiver()
    assert rx.summary()["state"] is None and rx.summary()["sessions"] == 0
    rx.feed(hello(0, 1))
    rx.feed(Encoder(LIMBS).encode(Heartbeat(1, 2, "tracking", 10), "json"))
    rx.feed(hello(2, 2))  # a restart: a new session
    summary = rx.summary()
    assert summary["sessions"] == 2 and summary["state"] == "tracking"


def test_a_message_refused_for_no_named_reason_counts_as_malformed():
    rx = Receiver()
    assert rx.feed(b'{"class": "FRAME", "v": 1}') is None
    assert rx.rejected == {"malformed": 1}


def test_a_session_files_cut_short_last_line_is_counted_and_said(tmp_path, caplog):
    path = tmp_path / "s.ndjson"
    path.write_bytes(hello(0, 1) + b'{"class": "HEARTB')
    rx = Receiver()
    assert len(list(session_messages(path, rx))) == 1
    assert rx.rejected == {"cut-short": 1}
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}: the last line (2, 17 bytes) was cut short (the daemon stopped mid-write); skipped"]


def test_a_socket_for_a_multicast_group_is_bound_to_the_group():
    try:
        sock = udp_socket(0, "239.255.29.29", "127.0.0.1")
    except OSError as e:
        pytest.skip(f"no multicast on loopback here: {e}")
    with sock:
        assert sock.getsockname()[0] == "239.255.29.29"


def test_a_udp_port_in_use_is_named_with_the_systems_reason():
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        with pytest.raises(OSError) as e:
            udp_socket(port, bind="127.0.0.1")
    finally:
        taken.close()
    assert e.value.strerror == f"cannot listen on UDP port {port} of 127.0.0.1: Address already in use"


def test_a_serial_device_that_is_missing_or_unreadable_is_named_with_the_fix(tmp_path, monkeypatch):
    import os

    from movitd.client import serial_messages

    missing = tmp_path / "ttyUSB9"
    with pytest.raises(FileNotFoundError) as e:
        next(serial_messages(str(missing)))
    assert e.value.strerror == (f"{missing}: no such device (is the adapter plugged in? "
                                "ls /dev/serial/by-id/ lists the serial devices there are)")
    there = tmp_path / "ttyUSB0"
    there.write_bytes(b"")
    monkeypatch.setattr(os, "access", lambda path, mode: False)  # (as root every file is readable)
    with pytest.raises(PermissionError) as e:
        next(serial_messages(str(there)))
    assert e.value.strerror == f"{there}: not readable by this user (add it to the dialout group, or run as root)"
