"""systemd's notify protocol, through the real systemd-python, to a real NOTIFY_SOCKET datagram socket."""

import os
import threading
import time

import numpy as np
import pytest

from movitd import config
from movitd.camera.base import CameraError
from movitd.notify import Notifier
from movitd.service import Service
from notify_helpers import NotifySocket
from service_helpers import Recording, wait_for

pytest.importorskip("systemd.daemon", reason="systemd-python is not installed (.ci/run builds it)")


@pytest.fixture
def notify_socket(tmp_path, monkeypatch):
    listener = NotifySocket(tmp_path / "notify")
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")  # pings every 1 s
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    yield listener
    listener.close()


SIM = ("camera: {backend: synthetic, mode: [640, 480], fps: 30, timeout_s: 1.0, synthetic: {seed: 1, background: clean, cache_mb: 0}}\n"
       "markers:\n  reference: {id: 0, size_mm: 60}\n"
       "status: {interval_s: 0.5}\n")


def run_in_thread(service):
    t = threading.Thread(target=service.run)
    t.start()
    return t


def test_ready_status_watchdog_and_stopping_reach_the_notify_socket(notify_socket):
    notifier = Notifier.from_environment()
    assert notifier.enabled and notifier.watchdog_s == 2.0
    service = Service(config.parse(SIM), notifier=notifier)
    runner = run_in_thread(service)
    try:
        assert wait_for(lambda: len(notify_socket.times("WATCHDOG")) >= 4), notify_socket.messages
    finally:
        service.stop()
        runner.join(10)
    assert wait_for(lambda: notify_socket.times("STOPPING"))
    msgs = [m for _, m in notify_socket.messages]
    ready = [i for i, m in enumerate(msgs) if m.get("READY") == "1"]
    assert len(ready) == 1, "READY=1 once"
    assert service.frames > 0
    # READY comes with the first tracked frame: nothing before it but the "starting" STATUS
    assert all(set(m) == {"STATUS"} and m["STATUS"].startswith("starting") for m in msgs[:ready[0]]), msgs[:ready[0]]
    # a person reads STATUS=: "tracking 28.1 fps, 4/4 limbs, ref ok" (the interval's numbers)
    lines = [v for v in notify_socket.values("STATUS") if " fps, " in v]
    states = ("starting", "tracking", "no-reference", "nothing-tracked")  # starting: before 5 frames agree
    assert lines and all(v.split()[0] in states for v in lines), [v for v in lines if v.split()[0] not in states]
    assert any(v.endswith(("ref ok", "dropped")) and "/4 limbs" in v for v in lines), [v for v in lines if v.split()[0] not in ("tracking", "no-reference", "nothing-tracked")]
    # WATCHDOG=1 at half of WATCHDOG_USEC, never as far apart as the watchdog itself
    pings = notify_socket.times("WATCHDOG")
    gaps = np.diff(pings)
    assert (gaps > 0.9).all() and (gaps < 2.0).all(), gaps
    stopping = [i for i, m in enumerate(msgs) if m.get("STOPPING") == "1"]
    assert len(stopping) == 1 and not any("WATCHDOG" in m or "READY" in m for m in msgs[stopping[0]:])


def test_without_notify_socket_the_daemon_says_once_that_notify_is_off(monkeypatch, caplog):
    import logging
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    caplog.set_level(logging.INFO, logger="movitd")
    notifier = Notifier.from_environment()
    assert not notifier.enabled
    notifier.ready("x")
    notifier.watchdog()
    notifier.stopping()
    said = [r.getMessage() for r in caplog.records if "notify off" in r.getMessage()]
    assert said == ["systemd notify off: not started by systemd (no NOTIFY_SOCKET)"]


def test_without_systemd_python_notify_writes_to_the_socket_itself_and_says_so(monkeypatch, caplog):
    import logging
    import movitd.notify as notify
    monkeypatch.setattr(notify, "_systemd_notify", lambda: None)
    caplog.set_level(logging.INFO, logger="movitd")
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": "/run/systemd/notify"})
    assert notifier.enabled
    assert any("systemd-python is not installed; writing to /run/systemd/notify directly" in r.getMessage()
               for r in caplog.records)


def test_a_notify_socket_it_cannot_write_without_systemd_python_is_an_error_not_silence(monkeypatch, caplog):
    import logging
    import movitd.notify as notify
    monkeypatch.setattr(notify, "_systemd_notify", lambda: None)
    caplog.set_level(logging.INFO, logger="movitd")
    notifier = Notifier.from_environment({"NOTIFY_SOCKET": "vsock:2:1234"})
    assert not notifier.enabled
    assert [r.levelname for r in caplog.records if "will time out waiting for READY=1" in r.getMessage()] == ["ERROR"]


def test_watchdog_pings_at_half_the_interval_whatever_the_frame_rate():
    sent, now = [], [0]
    notifier = Notifier(lambda m: sent.append((now[0], m)), watchdog_s=1.0, clock=lambda: now[0] / 100)
    for now[0] in range(400):  # 4 s of frames at 100 fps
        notifier.watchdog()
    assert sent == [(50 * i, "WATCHDOG=1") for i in range(8)]
    sent.clear()
    for now[0] in range(400, 700, 30):  # 3 fps: every frame that comes after half the interval pings
        notifier.watchdog()
    assert [t for t, _ in sent] == [400, 460, 520, 580, 640]


def test_a_watchdog_meant_for_another_process_is_not_fed():
    n = Notifier.from_environment({"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "1000000",
                                   "WATCHDOG_PID": str(os.getpid() + 1)})
    assert n.watchdog_s is None


class Unplugged:
    """Wraps the simulated camera: after `after` frames the cable is out for `outage_s` seconds.

    While out, reads fail the way libcamera's do ("frontend has timed out") and opens fail too."""

    def __init__(self, camera, after, outage_s):
        self.camera, self.after, self.outage_s = camera, after, outage_s
        self.description = camera.description
        self.delivered = 0
        self.out_until = None

    def _out(self):
        if self.out_until is None and self.delivered >= self.after:
            self.out_until = time.monotonic() + self.outage_s
        return self.out_until is not None and time.monotonic() < self.out_until

    def open(self):
        if self._out():
            raise CameraError("no camera found (cable out)")
        self.camera.open()

    def read(self):
        if self._out():
            time.sleep(0.2)
            raise CameraError("frontend has timed out")
        self.delivered += 1
        return self.camera.read()

    def set_exposure(self, exposure_us, gain):
        self.camera.set_exposure(exposure_us, gain)

    def close(self):
        self.camera.close()


def test_a_camera_out_for_3_s_is_reported_reopened_and_tracking_resumes_without_a_second_ready(notify_socket):
    from movitd.stream import Streamer

    import dataclasses
    import urllib.error
    import urllib.request

    cfg = config.parse(SIM)
    cfg = dataclasses.replace(cfg, health=dataclasses.replace(cfg.health, port=0))  # any free port
    sink = Recording()
    service = Service(cfg, streamer=Streamer(cfg, sinks=[sink]), notifier=Notifier.from_environment())
    camera = Unplugged(service.camera, after=20, outage_s=3.0)
    service.capture.camera = camera

    def healthz():
        try:
            return urllib.request.urlopen(f"{service.health.url}/healthz", timeout=10).status
        except urllib.error.HTTPError as e:
            return e.code

    runner = run_in_thread(service)
    try:
        assert wait_for(lambda: service.frames > 0 and healthz() == 200)
        assert wait_for(lambda: camera.out_until is not None)
        assert wait_for(lambda: healthz() == 503), "the endpoint says so while the camera is out"
        assert wait_for(lambda: time.monotonic() > camera.out_until and service.capture.stats.reopens >= 1)
        frames_after = service.frames
        assert wait_for(lambda: service.frames >= frames_after + 20), "tracking resumes"
        assert wait_for(lambda: healthz() == 200)
    finally:
        service.stop()
        runner.join(10)
    states = [m["state"] for m in sink.messages if m["class"] == "STATUS"]
    lost = states.index("camera-lost")
    assert "starting" == states[0] and lost > 0
    assert states[lost + 1] in ("tracking", "no-reference", "nothing-tracked"), states  # back
    assert [m for m in sink.messages if m["class"] == "STATUS"][lost]["detail"] == "frontend has timed out"
    seqs = [m["seq"] for m in sink.messages if m["class"] == "FRAME"]
    assert seqs == sorted(set(seqs)), "one sequence across the reopen"
    assert notify_socket.values("READY") == ["1"], "READY is not sent again after a reopen"
    status = notify_socket.values("STATUS")
    assert any(v.startswith("camera-lost: frontend has timed out") for v in status)
    back = next(i for i, v in enumerate(status) if v.startswith("camera-lost"))
    assert any(" fps, " in v for v in status[back + 1:]), "STATUS says tracking again"


def test_sighup_reload_says_reloading_then_ready_again_and_a_failing_one_says_nothing(notify_socket, tmp_path):
    from movitd.service import Daemon, Setup
    path = tmp_path / "movitd.yaml"
    path.write_text(SIM)
    daemon = Daemon(Setup.load(path), Notifier.from_environment())
    runner = threading.Thread(target=daemon.run)
    runner.start()
    try:
        assert wait_for(lambda: notify_socket.values("READY") == ["1"])
        path.write_text(SIM.replace("fps: 30", "fps: -30"))  # fails its check
        first = daemon.service
        daemon.reload()
        assert wait_for(lambda: first._reload_requested is False)
        path.write_text(SIM.replace("fps: 30", "fps: 25"))
        daemon.reload()
        assert wait_for(lambda: len(notify_socket.values("READY")) == 2)
    finally:
        daemon.stop()
        runner.join(10)
    msgs = [m for _, m in notify_socket.messages]
    reloading = [i for i, m in enumerate(msgs) if "RELOADING" in m]
    ready = [i for i, m in enumerate(msgs) if "READY" in m]
    assert len(reloading) == 1 and ready[0] < reloading[0] < ready[1]
    assert "MONOTONIC_USEC" in msgs[reloading[0]]
    assert daemon.service is not first and daemon.service.cfg.camera.fps == 25
