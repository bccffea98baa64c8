"""The live loop: frames flow camera -> tracker -> UDP; a failing camera is reopened, never fatal."""

import json
import socket
import threading
import time

import numpy as np

from movitd import config
from movitd.camera.base import CameraError, Frame
from movitd.capture import Capture, FrameQueue
from movitd.service import Service


def udp_receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    return sock


def receive_json(sock, until, deadline_s=20.0):
    """Decoded JSON datagrams until `until(messages)` or the deadline."""
    messages = []
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and not until(messages):
        try:
            data = sock.recv(65536)
        except socket.timeout:
            continue
        messages.extend(json.loads(line) for line in data.decode().splitlines() if line)
    return messages


def sheet_service(testdata, port, **camera):
    cal = testdata / "aruco-single" / "intrinsics.yml"
    video = testdata / "aruco-single" / "video.avi"
    text = (f"camera: {{backend: images, path: {video}, calibration: {cal}, mode: [640, 480], fps: 120,"
            f" exposure_us: 4000}}\n"
            "markers:\n  dictionary: DICT_ARUCO_ORIGINAL\n  reference: {id: 101, size_mm: 50}\n"
            "  bracelets:\n    arm: {ids: [601, 701, 801], diameter_mm: 60}\n"
            f"outputs:\n  - {{type: udp, host: 127.0.0.1, port: {port}, format: json}}\n"
            "status: {interval_s: 0.2}\n")
    return Service(config.parse(text, "sheet.yaml"))


def test_a_recorded_session_streams_every_frame_over_udp_and_ends(testdata):
    rx = udp_receiver()
    service = sheet_service(testdata, rx.getsockname()[1])
    done = threading.Thread(target=service.run)
    done.start()
    messages = receive_json(rx, lambda m: not done.is_alive())
    messages += receive_json(rx, lambda m: False, deadline_s=0.3)  # the last datagrams in flight
    done.join(10)
    assert not done.is_alive(), "the loop ends with the recording"
    frames = [m for m in messages if m["class"] == "FRAME"]
    assert any(m["class"] == "HELLO" for m in messages)
    # the queue drops the oldest frame rather than falling behind, so a few may be skipped
    assert len(frames) >= 100
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(seqs)
    assert all(set(f["limbs"]) == {"arm"} for f in frames)
    assert sum(f["reference"]["valid"] for f in frames) > 0.7 * len(frames)
    assert service.frames == len(frames)


class FlakyCamera:
    """A camera that dies after a few frames, as an unplugged ribbon cable would."""

    description = "flaky test camera"

    def __init__(self, fail_after: int):
        self.fail_after, self.opened, self.closed, self.n = fail_after, 0, 0, 0

    def open(self):
        self.opened += 1
        self.since_open = 0

    def read(self):
        time.sleep(0.005)
        self.since_open += 1
        if self.opened == 1 and self.since_open > self.fail_after:
            raise CameraError("frontend has timed out")
        self.n += 1
        # like every backend, it counts its frames from 0 at each open
        return Frame(np.zeros((4, 4), np.uint8), self.since_open - 1, time.monotonic_ns(), 4000, 2.0)

    def set_exposure(self, exposure_us, gain):
        pass

    def close(self):
        self.closed += 1


def test_a_camera_that_fails_is_closed_reported_and_reopened():
    states = []
    cam = FlakyCamera(fail_after=3)
    q = FrameQueue(depth=2)
    cap = Capture(cam, q, on_state=lambda s, d: states.append((s, d)), backoff_s=(0.05, 0.2))
    cap.start()
    got = []
    end = time.monotonic() + 5
    while time.monotonic() < end and len(got) < 10:
        f = q.get(0.1)
        if f is not None:
            got.append(f.seq)
    cap.stop()
    assert len(got) == 10
    assert cam.opened >= 2 and cam.closed >= 2
    assert ("failed", "frontend has timed out") in states
    assert [s for s, _ in states][:3] == ["streaming", "failed", "streaming"]
    assert cap.stats.failures == 1 and cap.stats.reopens >= 1


def test_the_queue_drops_the_oldest_frame_and_gives_its_buffer_back():
    released = []
    q = FrameQueue(depth=2)
    for i in range(5):
        q.put(Frame(None, i, 0, 0, 1.0, release=lambda i=i: released.append(i)))
    assert [q.get(0).seq, q.get(0).seq] == [3, 4]
    assert released == [0, 1, 2] and q.dropped == 3
    assert q.get(0.01) is None


def test_run_exits_2_with_the_config_mistake_in_the_log(tmp_path):
    import subprocess
    import sys
    bad = tmp_path / "movitd.yaml"
    bad.write_text("markers:\n  reference: {id: 0, size_mm: 60}\ncamera: {backend: picamra2}\n")
    p = subprocess.run([sys.executable, "-m", "movitd", "run", "--config", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "movitd.yaml:3: camera.backend: must be one of" in p.stderr and "did you mean 'picamera2'" in p.stderr


def test_the_pi_camera_that_stalls_or_vanishes_is_reopened_by_the_capture_thread(monkeypatch):
    from fakes import picamera2 as fake
    from movitd.camera.picam import PiCamera
    from movitd.config import CameraConfig

    world = fake.install(monkeypatch)
    cam = PiCamera(CameraConfig(backend="picamera2", timeout_s=0.05), 4780)
    states = []
    q = FrameQueue(depth=1)
    cap = Capture(cam, q, on_state=lambda s, d: states.append(s), backoff_s=(0.02, 0.1))
    cap.start()

    def frames(n):
        got = 0
        end = time.monotonic() + 5
        while got < n and time.monotonic() < end:
            f = q.get(0.05)
            if f is not None:
                f.release()
                got += 1
        return got

    assert frames(3) == 3
    world.fail_on_open = 2  # unplugged: the next two opens fail too
    world.stall = True  # "frontend has timed out"
    end = time.monotonic() + 5
    while cap.stats.failures < 2 and time.monotonic() < end:
        time.sleep(0.01)
    world.stall = False
    assert frames(3) == 3  # back without anyone restarting the process
    cap.stop()
    assert cap.stats.failures >= 3 and cap.stats.reopens >= 3
    assert states[:2] == ["streaming", "failed"] and "streaming" in states[2:]
    assert all(not c.is_open for c in world.instances)


def test_frame_numbers_go_on_across_a_reopen():
    cam = FlakyCamera(fail_after=3)
    q = FrameQueue(depth=10)
    cap = Capture(cam, q, backoff_s=(0.01, 0.05))
    cap.start()
    seqs = []
    end = time.monotonic() + 5
    while len(seqs) < 8 and time.monotonic() < end:
        f = q.get(0.1)
        if f is not None:
            seqs.append(f.seq)
    cap.stop()
    assert cam.opened >= 2
    assert seqs == sorted(set(seqs)), seqs  # no number twice in one session


def test_a_closing_camera_takes_back_no_frame_still_queued():
    released = []
    cam = FlakyCamera(fail_after=0)
    q = FrameQueue(depth=5)
    cap = Capture(cam, q, backoff_s=(5.0, 5.0))
    original_read = cam.read

    def read():
        f = original_read()
        f.release = lambda seq=f.seq: released.append(seq)
        return f

    cam.read = read
    cam.fail_after = 2
    cap.start()
    end = time.monotonic() + 3
    while cap.stats.failures == 0 and time.monotonic() < end:
        time.sleep(0.01)
    assert cap.stats.failures == 1
    assert q.get(0.01) is None  # the two frames read before the failure went back before close
    assert sorted(released) == [0, 1]
    cap.stop()


def statuses(messages):
    return [m["state"] for m in messages if m["class"] == "STATUS"]


def run_to_end(service, rx):
    done = threading.Thread(target=service.run)
    done.start()
    messages = receive_json(rx, lambda m: not done.is_alive())
    messages += receive_json(rx, lambda m: False, deadline_s=0.3)
    done.join(10)
    return messages


def test_status_says_tracking_when_the_limbs_are_seen(testdata):
    rx = udp_receiver()
    states = statuses(run_to_end(sheet_service(testdata, rx.getsockname()[1]), rx))
    assert states[0] == "tracking" and states[-2:] == ["source-ended", "stopped"]


def test_status_says_no_reference_when_frames_show_no_markers(tmp_path):
    import cv2
    for i in range(12):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), np.full((480, 640), 128, np.uint8))
    rx = udp_receiver()
    text = (f"camera: {{backend: images, path: {tmp_path}, mode: [640, 480], fps: 100, exposure_us: 4000}}\n"
            "markers:\n  reference: {id: 0, size_mm: 60}\n"
            f"outputs:\n  - {{type: udp, host: 127.0.0.1, port: {rx.getsockname()[1]}, format: json}}\n")
    messages = run_to_end(Service(config.parse(text)), rx)
    assert statuses(messages) == ["no-reference", "source-ended", "stopped"]


def test_frames_of_the_wrong_size_stop_the_service_once_with_the_fix(testdata, caplog):
    cal = testdata / "aruco-single" / "intrinsics.yml"
    video = testdata / "aruco-single" / "video.avi"
    text = (f"camera: {{backend: images, path: {video}, calibration: {cal}, mode: [1296, 972], fps: 200}}\n"
            "markers:\n  dictionary: DICT_ARUCO_ORIGINAL\n  reference: {id: 101, size_mm: 50}\n  bracelets: {}\n")
    service = Service(config.parse(text))
    assert service.run() == 2
    errors = [r for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1
    assert "delivers 640x480 frames but the calibration is for 1296x972: set camera.mode to [640, 480]" \
        in errors[0].getMessage()


def test_the_status_line_reports_the_last_interval(testdata, caplog):
    import logging
    caplog.set_level(logging.INFO, logger="movitd")
    rx = udp_receiver()
    service = sheet_service(testdata, rx.getsockname()[1])
    service.run()
    lines = [r.getMessage() for r in caplog.records if " fps, " in r.getMessage()]
    assert lines, "a status line every 0.2 s"
    assert all("reference" in line and "arm=" in line and "camera " in line for line in lines)


def test_sigterm_then_more_signals_stop_the_daemon_cleanly(tmp_path):
    # (Service.stop takes no lock: a handler interrupted by the next signal once deadlocked the
    # daemon on a lock it held; this run cannot force that timing, it pins the clean stop)
    import signal
    import subprocess
    import sys
    import cv2
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((480, 640), 100 + 50 * i, np.uint8))
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text(f"camera: {{backend: images, path: {tmp_path}, loop: true, mode: [640, 480], fps: 200}}\n"
                   "markers:\n  reference: {id: 0, size_mm: 60}\n")
    p = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", str(cfg)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 20
        line = ""
        while "camera open" not in line and time.monotonic() < end:
            line = p.stderr.readline()
        time.sleep(0.3)
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGTERM):  # systemd, then an impatient operator
            p.send_signal(sig)
        assert p.wait(timeout=10) == 0
    finally:
        p.kill()
        p.communicate()


class ShortRecording:
    """Three frames, then the end, delivered faster than anyone tracks them."""

    description = "three-frame recording"

    def open(self):
        self.n = 0

    def read(self):
        if self.n == 3:
            from movitd.camera.base import EndOfStream
            raise EndOfStream("end")
        self.n += 1
        return Frame(np.zeros((4, 4), np.uint8), self.n - 1, 0, 0, 1.0)

    def set_exposure(self, exposure_us, gain):
        pass

    def close(self):
        pass


def test_the_last_frame_of_a_recording_still_reaches_the_tracker():
    q = FrameQueue(depth=1)
    cap = Capture(ShortRecording(), q)
    cap.start()
    time.sleep(0.2)  # the tracker is busy while the recording ends
    last = q.get(1.0)
    cap.stop()
    assert last is not None and last.seq == 2
