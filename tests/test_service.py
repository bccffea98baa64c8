"""The live loop: frames flow camera -> tracker -> UDP; a failing camera is reopened, never fatal."""

import logging
import json
import socket
import threading
import time

import numpy as np

from movitd import config
from movitd.camera.base import CameraError, Frame
from movitd.capture import Capture, FrameQueue
from movitd.service import Service
from service_helpers import Recording, wait_for


def udp_receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # room for a whole recording's datagrams: a receiver starved of CPU must not lose any
    try:
        sock.setsockopt(socket.SOL_SOCKET, getattr(socket, "SO_RCVBUFFORCE", 33), 8 << 20)  # Linux: 33
    except PermissionError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    return sock


def _decode(data):
    return [json.loads(line) for line in data.decode().splitlines() if line]


def receive_json(sock, until, deadline_s=20.0):
    """Decoded JSON datagrams until `until(messages)` or the deadline."""
    messages = []
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and not until(messages):
        try:
            data = sock.recv(65536)
        except socket.timeout:
            continue
        messages.extend(_decode(data))
    return messages


def drain_json(sock):
    """Everything already queued on the socket: a loopback sendto has delivered before it returns,
    so once the sender has finished nothing is in flight and no waiting is needed."""
    messages = []
    sock.setblocking(False)
    try:
        while True:
            messages.extend(_decode(sock.recv(65536)))
    except BlockingIOError:
        return messages
    finally:
        sock.settimeout(0.2)


def run_to_end(service, rx):
    """Run `service` in a thread until its source ends; every message it sent."""
    done = threading.Thread(target=service.run)
    done.start()
    # the deadline only guards against a hang: under load the run may take long, and that is fine
    messages = receive_json(rx, lambda m: not done.is_alive(), deadline_s=300)
    done.join(10)
    assert not done.is_alive(), "the loop ends with the recording"
    return messages + drain_json(rx)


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
    # It once asserted ">= 100 of 145 frames" and waited 0.3 s for "datagrams in flight": a loaded
    # machine tracked fewer (the live queue drops the oldest frame when tracking falls behind) or
    # woke late. Now the loop is given a queue that holds the whole recording, so it gets every
    # frame however slow it is, and what is already on the socket is read without waiting.
    import cv2
    n = int(cv2.VideoCapture(str(testdata / "aruco-single" / "video.avi")).get(cv2.CAP_PROP_FRAME_COUNT))
    rx = udp_receiver()
    service = sheet_service(testdata, rx.getsockname()[1])
    service.queue = service.capture.queue = FrameQueue(depth=n + 1)
    service.capture.drain_timeout_s = 300.0
    messages = run_to_end(service, rx)
    frames = [m for m in messages if m["class"] == "FRAME"]
    assert any(m["class"] == "HELLO" for m in messages)
    assert messages[-1]["class"] == "STATUS" and messages[-1]["state"] == "stopped"
    assert [f["seq"] for f in frames] == list(range(n)) and service.dropped == 0
    assert all(set(f["limbs"]) == {"arm"} for f in frames)
    assert service.frames == len(frames)
    # and it is what `movitd track` makes of the same recording, frame by frame
    from movitd.offline import track
    offline = list(track(service.cfg, testdata / "aruco-single" / "video.avi"))
    assert [f["reference"]["valid"] for f in frames] == [r.reference.valid for r in offline]
    assert any(f["reference"]["valid"] for f in frames)
    for f, r in zip(frames, offline):
        assert f["limbs"]["arm"]["valid"] == r.limbs["arm"].valid
        if r.limbs["arm"].valid:
            assert np.allclose(f["limbs"]["arm"]["pos_mm"], r.limbs["arm"].pos_mm, atol=0.051)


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
    cam = PiCamera(CameraConfig(backend="picamera2", timeout_s=0.5), 4780)  # start-up frames take ~0.1 s on a Pi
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


def test_status_says_tracking_when_the_limbs_are_seen(testdata):
    rx = udp_receiver()
    states = statuses(run_to_end(sheet_service(testdata, rx.getsockname()[1]), rx))
    assert states[:2] == ["starting", "tracking"] and states[-2:] == ["source-ended", "stopped"]


def test_status_says_no_reference_when_frames_show_no_markers(tmp_path):
    import cv2
    for i in range(12):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), np.full((480, 640), 128, np.uint8))
    rx = udp_receiver()
    text = (f"camera: {{backend: images, path: {tmp_path}, mode: [640, 480], fps: 100, exposure_us: 4000}}\n"
            "markers:\n  reference: {id: 0, size_mm: 60}\n"
            f"outputs:\n  - {{type: udp, host: 127.0.0.1, port: {rx.getsockname()[1]}, format: json}}\n")
    messages = run_to_end(Service(config.parse(text)), rx)
    assert statuses(messages) == ["starting", "no-reference", "source-ended", "stopped"]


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


def test_frames_of_another_aspect_ratio_are_not_told_to_set_a_mode_that_cannot_work(tmp_path, caplog):
    """800x450 against the OV5647's 4:3: no camera.mode scales a calibration to it (calibration.scaled refuses)."""
    import cv2
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), np.full((450, 800), 128, np.uint8))
    text = (f"camera: {{backend: images, path: {tmp_path}, fps: 100, exposure_us: 4000}}\n"
            "markers:\n  reference: {id: 0, size_mm: 60}\n")
    assert Service(config.parse(text)).run() == 2
    message = next(r.getMessage() for r in caplog.records if r.levelname == "ERROR")
    assert "delivers 800x450 frames but the calibration is for 1296x972" in message
    assert "another aspect ratio" in message and "calibrate this camera at 800x450" in message
    assert "set camera.mode to" not in message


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
                   "markers:\n  reference: {id: 0, size_mm: 60}\nstatus: {interval_s: 0.1}\n")
    p = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", str(cfg)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 20
        line = ""
        while "camera open" not in line and time.monotonic() < end:
            line = p.stderr.readline()
        while ", camera " not in line and time.monotonic() < end:  # a status line: the loop is tracking
            line = p.stderr.readline()
        assert ", camera " in line, "no status line from the tracking loop"
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGTERM):  # systemd, then an impatient operator
            p.send_signal(sig)
        assert p.wait(timeout=10) == 0
    finally:
        p.kill()
        p.communicate()


class ShortRecording:
    """Three frames, then the end, delivered faster than anyone tracks them."""

    description = "three-frame recording"

    ended = False  # the end was read

    def open(self):
        self.n = 0

    def read(self):
        if self.n == 3:
            from movitd.camera.base import EndOfStream
            self.ended = True
            raise EndOfStream("end")
        self.n += 1
        return Frame(np.zeros((4, 4), np.uint8), self.n - 1, 0, 0, 1.0)

    def set_exposure(self, exposure_us, gain):
        pass

    def close(self):
        pass


def test_the_last_frame_of_a_recording_still_reaches_the_tracker():
    q = FrameQueue(depth=1)
    recording = ShortRecording()
    cap = Capture(recording, q)
    cap.start()
    assert wait_for(lambda: recording.ended, 10)  # the tracker is busy while the recording ends
    last = q.get(1.0)
    cap.stop()
    assert last is not None and last.seq == 2


# --- issue 12: what a receiver sees of skipped frames and of the state announcements ---

class GreyCamera:
    """Plain grey frames (no marker: "no-reference"), `seq` as given, after a slow open."""

    description = "grey test camera"

    def __init__(self, seqs, open_s=0.0):
        self.seqs, self.open_s = list(seqs), open_s

    def open(self):
        time.sleep(self.open_s)  # the loop is already waiting for frames, as with a real camera
        self.left = list(self.seqs)

    def read(self):
        from movitd.camera.base import EndOfStream
        if not self.left:
            raise EndOfStream("end")
        if len(self.left) < len(self.seqs):
            time.sleep(0.01)  # the first frame comes at once after the open, as a sensor's does
        return Frame(np.full((480, 640), 128, np.uint8), self.left.pop(0), time.monotonic_ns(), 4000, 2.0)

    def set_exposure(self, exposure_us, gain):
        pass

    def close(self):
        pass


def grey_service(camera, *sinks, **camera_keys):
    from movitd.stream import Streamer
    keys = "".join(f", {k}: {v}" for k, v in camera_keys.items())
    cfg = config.parse("camera: {backend: synthetic, mode: [640, 480], fps: 100%s}\n"
                       "markers:\n  reference: {id: 0, size_mm: 60}\nstatus: {interval_s: 0.05}\n" % keys)
    service = Service(cfg, streamer=Streamer(cfg, sinks=list(sinks) or [Recording()]))
    service.capture.camera = camera
    return service


def test_frames_the_sensor_made_but_nobody_tracked_are_seq_gaps_and_counted_dropped(caplog):
    import logging
    caplog.set_level(logging.INFO, logger="movitd")
    sink = Recording()
    service = grey_service(GreyCamera([0, 1, 2, 5, 6, 7, 9]), sink)
    service.run()
    assert [m["seq"] for m in sink.messages if m["class"] == "FRAME"] == [0, 1, 2, 5, 6, 7, 9]
    assert "(3 dropped)" in caplog.records[-1].getMessage()
    lines = [r.getMessage() for r in caplog.records if " fps, " in r.getMessage()]
    assert sum(int(line.split("dropped ")[1].split(",")[0]) for line in lines) == 3, lines


def test_dropped_frames_are_in_systemds_status_line():
    from movitd.service import LoopStats
    stats = LoopStats()
    assert stats.summary("tracking", 1.0) == "tracking 0.0 fps, 0/0 limbs, ref lost"
    stats.dropped = 4
    assert stats.summary("no-reference", 1.0).endswith(", 4 dropped")


def test_a_state_is_announced_on_exactly_its_fifth_frame():
    sink = Recording()
    grey_service(GreyCamera(range(12), open_s=0.3), sink).run()
    kinds = [m["class"] if m["class"] != "STATUS" else m["state"] for m in sink.messages]
    assert kinds[kinds.index("FRAME"):kinds.index("no-reference")] == ["FRAME"] * 5


def test_starting_is_announced_before_the_first_frame():
    sink = Recording()
    grey_service(GreyCamera(range(3)), sink).run()
    assert [m["class"] for m in sink.messages][:2] == ["HELLO", "STATUS"]
    assert sink.messages[1]["state"] == "starting"


class NoCamera:
    """A camera that cannot be opened at all (not connected)."""

    description = "absent camera"

    def open(self):
        raise CameraError("no cameras available")

    def read(self):
        raise AssertionError("never opened")

    def set_exposure(self, exposure_us, gain):
        pass

    def close(self):
        pass


def test_camera_lost_comes_after_camera_timeout_s_for_a_camera_that_cannot_open():
    sink = Recording()
    service = grey_service(NoCamera(), sink, timeout_s=0.6)
    service.capture._backoff.delay_s = 0.05
    runner = threading.Thread(target=service.run)
    runner.start()
    end = time.monotonic() + 30
    while time.monotonic() < end and not any(m.get("state") == "camera-lost" for m in sink.messages):
        time.sleep(0.02)
    service.stop()
    runner.join(10)
    status = {m["state"]: m for m in sink.messages if m["class"] == "STATUS"}
    assert status["camera-lost"]["detail"] == "no cameras available"
    hello = next(m for m in sink.messages if m["class"] == "HELLO")
    waited_s = (status["camera-lost"]["t_sent_ns"] - hello["t_sent_ns"]) / 1e9
    assert waited_s >= 0.6, waited_s


def test_a_camera_slow_to_open_the_first_time_is_starting_not_lost():
    sink = Recording()
    grey_service(GreyCamera(range(8), open_s=1.0), sink, timeout_s=0.3).run()
    assert statuses(sink.messages) == ["starting", "no-reference", "source-ended", "stopped"]


def test_a_source_that_ends_says_source_ended_then_stopped_as_its_last_message():
    sink = Recording()
    grey_service(GreyCamera(range(8)), sink).run()
    last = [(m["class"], m.get("state")) for m in sink.messages][-2:]
    assert last == [("STATUS", "source-ended"), ("STATUS", "stopped")]


def test_a_sink_that_raises_is_counted_and_the_loop_goes_on():
    class Broken(Recording):
        description = "broken"

        def send(self, message):
            raise RuntimeError("bug in a sink")

    good = Recording()
    service = grey_service(GreyCamera(range(20)), Broken(), good)
    assert service.run() == 0
    assert service.frames == 20 and sum(m["class"] == "FRAME" for m in good.messages) == 20
    assert service.streamer.stats()["errors"] == len(good.messages)


def test_the_live_view_gets_the_markers_and_the_reference_pose_the_tracker_found(testdata):
    """The set-up page draws outlines and axes from what the loop hands the board, not from guesses."""
    import cv2
    n = int(cv2.VideoCapture(str(testdata / "aruco-single" / "video.avi")).get(cv2.CAP_PROP_FRAME_COUNT))
    rx = udp_receiver()
    service = sheet_service(testdata, rx.getsockname()[1])
    service.queue = service.capture.queue = FrameQueue(depth=n + 1)  # every frame, however slow the machine
    service.capture.drain_timeout_s = 300.0
    handed = []
    on_frame = service.board.on_frame

    def spy(frame, record, ms, detections=None, reference_pose=None):
        measured = record.reference.valid and not record.reference.held
        handed.append((measured, {d.id for d in detections or ()}, reference_pose))
        on_frame(frame, record, ms, detections, reference_pose)

    service.board.on_frame = spy
    run_to_end(service, rx)
    assert len(handed) == n
    # every frame whose reference was measured carries its pose and the markers it was found with
    with_ref = [(ids, pose) for measured, ids, pose in handed if measured]
    assert len(with_ref) > n // 3  # the reference sheet's marker 101 is in about half the video
    bad = [(ids, pose is not None) for ids, pose in with_ref if pose is None or 101 not in ids]
    assert not bad, bad[:5]
    view = service.board.live_view()
    assert view is not None and all(d.image.shape == (4, 2) for d in view.detections)


def test_a_tracker_failing_on_every_frame_logs_once_and_starves_the_watchdog(caplog):
    """40 identical tracebacks a second would drown the journal, and a loop that tracks nothing must
    not tell systemd it is healthy: the first error is logged, then counted; no READY, no WATCHDOG."""
    service = grey_service(GreyCamera(range(30)), Recording())
    told = []

    class Spy:
        is_ready = False

        def ready(self, detail):
            told.append("READY")

        def watchdog(self):
            told.append("WATCHDOG")

        def __getattr__(self, name):
            return lambda *a, **k: None

    service.notifier = Spy()

    def broken(frame):
        raise RuntimeError("tracker broke")

    service.tracker.process = broken
    with caplog.at_level(logging.WARNING):
        assert service.run() == 0  # the recording ends; the loop never died
    logged = [r for r in caplog.records if "could not be processed" in r.getMessage()]
    assert len(logged) == 1 and logged[0].exc_info is not None
    assert told == []


def test_the_tracker_is_told_the_cameras_rolling_shutter():
    # every face's corners are corrected for the camera's rolling shutter (vision/shutter.py): none
    # for the simulated camera, which renders a global shutter
    base = "markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}, bracelets: {}}\n"
    service = Service(config.parse(base + "camera: {backend: synthetic}\n"))
    assert service.tracker.shutter.row_time_s == 0.0


def test_what_start_up_made_is_left_out_of_the_collectors_scans_while_tracking():
    # a full collection over start-up's ~34k objects took ~10 ms on x86, a few frames' stall on a Pi 3
    import gc
    frozen = []
    service = grey_service(GreyCamera(range(5)), Recording())
    process = service.tracker.process
    service.tracker.process = lambda frame: frozen.append(gc.get_freeze_count()) or process(frame)
    assert service.run() == 0
    assert len(frozen) == 5 and min(frozen) > 1000
    assert gc.get_freeze_count() == 0  # the session is over: its objects may be collected again
