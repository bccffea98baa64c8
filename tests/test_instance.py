"""One daemon per robot: a second `movitd run` on the same config or link exits 2 at once, naming the first."""

import time

import pytest

from service_helpers import DaemonProcess, UdpCollector, wait_for

from movitd.instance import InstanceLock, InstanceLocked, LockKey, runtime_dir


def udp_config(path, port):
    path.write_text("camera: {backend: synthetic, mode: [640, 480], fps: 30, synthetic: {seed: 2, background: clean}}\n"
                    "markers:\n  reference: {id: 0, size_mm: 60}\n"
                    f"outputs:\n  - {{type: udp, host: 127.0.0.1, port: {port}, format: json}}\n"
                    "health: {enabled: false}\n")
    return path


@pytest.fixture
def receiver():
    rx = UdpCollector()
    yield rx
    rx.close()


def assert_one_stream(messages):
    """What the robot must see: one session, every msg_seq once and in order, frame numbers rising."""
    sessions = {m["session"] for m in messages if m["class"] == "HELLO"}
    assert len(sessions) == 1, sessions
    seqs = [m["msg_seq"] for m in messages]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "msg_seq interleaved or lost"
    frames = [m["seq"] for m in messages if m["class"] == "FRAME"]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)


def test_a_second_daemon_on_the_same_config_exits_2_within_2_s_naming_the_first(tmp_path, receiver):
    cfg = udp_config(tmp_path / "movitd.yaml", receiver.port)
    first = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
    try:
        assert wait_for(lambda: len(receiver.frames()) >= 20), first.stderr()
        t0 = time.monotonic()
        second = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
        code = second.p.wait(10)
        took = time.monotonic() - t0
        assert code == 2, second.stderr()
        assert took < 2.0, f"{took:.2f} s"
        assert f"pid {first.p.pid}" in second.stderr() and "already runs config" in second.stderr()
        assert "Traceback" not in second.stderr()
        n = len(receiver.frames())
        assert wait_for(lambda: len(receiver.frames()) >= n + 20), first.stderr()
        assert first.p.poll() is None
    finally:
        first.stop()
    assert_one_stream(receiver.messages)


def test_another_config_aimed_at_the_same_receiver_is_refused_too(tmp_path, receiver):
    first = DaemonProcess("run", "--config", udp_config(tmp_path / "a.yaml", receiver.port), "--lock-dir", tmp_path)
    try:
        assert wait_for(lambda: len(receiver.frames()) >= 5), first.stderr()
        (tmp_path / "b").mkdir()
        second = DaemonProcess("run", "--config", udp_config(tmp_path / "b" / "b.yaml", receiver.port),
                               "--lock-dir", tmp_path)
        assert second.p.wait(10) == 2
        assert f"pid {first.p.pid}" in second.stderr() and f"udp 127.0.0.1:{receiver.port}" in second.stderr()
    finally:
        first.stop()
    assert_one_stream(receiver.messages)


def test_the_lock_is_free_again_once_its_holder_is_gone(tmp_path):
    key = [LockKey("x.lock", "config x")]
    held = InstanceLock(tmp_path, key).acquire()
    with pytest.raises(InstanceLocked, match=r"pid \d+"):
        InstanceLock(tmp_path, key).acquire()
    held.release()
    InstanceLock(tmp_path, key).acquire().release()


def test_systemd_runtime_directory_is_where_the_locks_go():
    assert str(runtime_dir({"RUNTIME_DIRECTORY": "/run/movitd"})) == "/run/movitd"


def test_a_daemon_locking_elsewhere_still_finds_the_services_locks(tmp_path):
    """A user without write access to /run/movitd locks in its own runtime dir, but probes the service's."""
    key = [LockKey("config-x.lock", "config x")]
    service = InstanceLock(tmp_path / "run-movitd", key).acquire()
    with pytest.raises(InstanceLocked, match=r"pid \d+"):
        InstanceLock(tmp_path / "xdg", key, probe=(tmp_path / "run-movitd",)).acquire()
    service.release()
    InstanceLock(tmp_path / "xdg", key, probe=(tmp_path / "run-movitd",)).acquire().release()


def test_a_reload_onto_another_daemons_receiver_is_refused_and_a_dropped_output_is_let_go(tmp_path):
    import signal
    rx1, rx2, rx3 = UdpCollector(), UdpCollector(), UdpCollector()
    run = tmp_path / "run"
    a_cfg, b_cfg = tmp_path / "a.yaml", tmp_path / "b" / "b.yaml"
    b_cfg.parent.mkdir()
    a = DaemonProcess("run", "--config", udp_config(a_cfg, rx1.port), "--lock-dir", run)
    b = DaemonProcess("run", "--config", udp_config(b_cfg, rx2.port), "--lock-dir", run)
    try:
        assert wait_for(lambda: len(rx1.frames()) >= 5 and len(rx2.frames()) >= 5), a.stderr() + b.stderr()
        udp_config(b_cfg, rx1.port)  # B's config now aims at A's receiver
        mark = len(b.lines)
        b.p.send_signal(signal.SIGHUP)
        assert b.wait_for("keeping the running config", after=mark), b.stderr()
        assert f"pid {a.p.pid}" in "\n".join(b.lines[mark:]) and f"udp 127.0.0.1:{rx1.port}" in b.stderr()
        n2 = len(rx2.frames())
        assert wait_for(lambda: len(rx2.frames()) >= n2 + 10), "B goes on feeding its own receiver"

        udp_config(a_cfg, rx3.port)  # A moves to a third receiver: its lock on the first is let go
        mark_a = len(a.lines)
        a.p.send_signal(signal.SIGHUP)
        assert a.wait_for("restarting the session with it", after=mark_a), a.stderr()
        assert wait_for(lambda: len(rx3.frames()) >= 5), a.stderr()
        mark = len(b.lines)
        b.p.send_signal(signal.SIGHUP)
        assert b.wait_for("restarting the session with it", after=mark), b.stderr()
        n1 = len(rx1.frames())
        assert wait_for(lambda: len(rx1.frames()) >= n1 + 5), b.stderr()
    finally:
        a.stop()
        b.stop()
        for rx in (rx1, rx2, rx3):
            rx.close()
    assert_one_stream(rx2.messages)


def test_under_systemd_the_lock_is_in_its_runtime_directory_where_a_daemon_by_hand_finds_it(tmp_path, receiver):
    """systemd's RuntimeDirectory=movitd gives the service RUNTIME_DIRECTORY=/run/movitd; root by hand
    locks in /run/movitd too (here both are a temporary folder)."""
    run = tmp_path / "run-movitd"
    cfg = udp_config(tmp_path / "movitd.yaml", receiver.port)
    service = DaemonProcess("run", "--config", cfg, env={"RUNTIME_DIRECTORY": str(run)})
    try:
        assert wait_for(lambda: len(receiver.frames()) >= 5), service.stderr()
        assert (run / next(p.name for p in run.iterdir() if p.name.startswith("config-"))).read_text().strip() \
            == str(service.p.pid)
        by_hand = DaemonProcess("run", "--config", cfg, "--lock-dir", run)
        assert by_hand.p.wait(10) == 2 and f"pid {service.p.pid}" in by_hand.stderr()
    finally:
        service.stop()
