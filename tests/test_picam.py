"""PiCamera against a fake Picamera2 that copies picamera2 0.3.38's behaviour (tests/fakes/picamera2.py)."""

from __future__ import annotations

import gc
import os
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from fakes import picamera2 as fake
from movitd.camera.base import CameraError
from movitd.camera.modes import ModeError, select_mode
from movitd.camera.picam import LIMITED_RANGE, PiCamera
from movitd.capture import Capture, FrameQueue
from movitd.config import CameraConfig
from movitd.vision.appearance import Appearances

LINE_US = 23.216  # 1296x972 row time


@pytest.fixture
def world(monkeypatch):
    return fake.install(monkeypatch)


def camera(**kw) -> PiCamera:
    return PiCamera(CameraConfig(backend="picamera2", **kw), 4780)


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def started_picamera2(**config) -> fake.Picamera2:
    """The fake used directly, as an application would: 640x480 YUV420, 4 buffers, started."""
    picam2 = fake.Picamera2(0)
    picam2.configure(picam2.create_video_configuration(main={"size": (640, 480), "format": "YUV420"},
                                                       buffer_count=4, **config))
    picam2.start()
    return picam2


def stall(world, capture, error) -> None:
    """Pull the cable: frames already completed are still handed out, then `capture()` raises `error`."""
    world.stall = True
    with pytest.raises(error):
        for _ in range(10):
            capture().release()


def test_manual_exposure_is_in_the_configuration_before_start(world):
    cam = camera(fps=40.0, gain=3.0)
    cam.open()
    log = world.instances[0].log
    assert [call for call, _ in log] == ["configure", "start"]
    controls = log[0][1]["controls"]
    assert controls["AeEnable"] is False
    assert controls["ExposureTime"] == 4780 and isinstance(controls["ExposureTime"], int)  # µs
    assert controls["AnalogueGain"] == 3.0
    assert controls["FrameDurationLimits"] == (25000, 25000)  # µs, pinned to 40 fps
    assert log[1][1]["ExposureTime"] == 4780  # the sensor started with it: no auto-exposure frames
    config = log[0][1]
    assert config["main"]["format"] == "YUV420" and config["main"]["size"] == (1296, 972)
    assert config["sensor"]["output_size"] == (1296, 972)
    cam.close()


def test_y_is_full_range_not_the_video_default(world):
    cam = camera()
    cam.open()
    picam2 = world.instances[0]
    assert picam2.camera_configuration()["colour_space"] == fake.ColorSpace.Sycc()
    assert picam2.libcamera_config.at(0).color_space.range == fake.ColorSpace.Range.Full
    frame = cam.read()
    assert frame.image.max() == 255 and frame.image.min() == 0  # Rec709 would cap Y at 235, floor 16
    frame.release()
    cam.close()


def test_limited_range_kept_by_libcamera_is_noticed(world, caplog):
    world.isp_colour_space = fake.ColorSpace.Rec709()
    cam = camera()
    cam.open()
    assert cam.y_range == LIMITED_RANGE and "limited-range Y" in caplog.text
    frame = cam.read()
    assert frame.image.max() == 235 and frame.image.min() == 16
    frame.release()
    cam.close()


def test_grayscale_is_the_y_plane_viewed_in_the_request_buffer(world):
    world.tone = "linear"  # pixels the test can predict
    cam = camera()
    cam.open()
    frame = cam.read()
    picam2 = world.instances[0]
    stride = picam2.stream_configuration("main")["stride"]
    assert stride == 1344 != 1296  # padded rows: the case that breaks a naive reshape
    assert frame.image.shape == (972, 1296) and frame.image.dtype == np.uint8
    assert frame.image.strides == (stride, 1)
    request = picam2.held[0]
    mapping = np.frombuffer(picam2.allocator.mapped_buffers[request.request.buffers["main"]], np.uint8)
    assert np.shares_memory(frame.image, mapping)  # no copy, no conversion: the DMA buffer's own mapping
    del mapping
    k = int(frame.image[0, 0])  # the scene: (x + y + frame) % 256; padding bytes are 0xEE
    expected = (np.arange(1296)[None, :] + np.arange(972)[:, None] + k) % 256
    np.testing.assert_array_equal(frame.image, expected)
    frame.release()
    cam.close()


def test_frame_carries_what_the_sensor_applied_not_what_was_asked(world):
    cam = camera(gain=2.03)
    cam.open()
    frame = cam.read()
    applied_exposure = int(4780 / LINE_US) * LINE_US  # whole rows, rounded down
    assert frame.exposure_us == int(applied_exposure) != 4780
    assert frame.gain == 2.0  # 1/16 steps, rounded down
    assert frame.digital_gain == pytest.approx(4780 * 2.03 / (applied_exposure * 2.0))  # the ISP makes up the rest
    assert frame.digital_gain > 1.01
    # SensorTimestamp is the first row's end of exposure: back half an exposure, on half a readout.
    readout_ns = 972 * 1896 / 81_666_700 * 1e9
    sensor_ns = world.instances[0].held[0].get_metadata()["SensorTimestamp"]
    assert frame.t_capture_ns == pytest.approx(sensor_ns - frame.exposure_us * 500 + readout_ns / 2, abs=1000)
    frame.release()
    cam.close()


def sensor_frame(frame) -> int:
    """The fake's sensor frame number, from its gradient (x + y + k) % 256 at 1296x972 (linear tone)."""
    return int(frame.image[0, 0])


def test_a_sensor_frame_nobody_read_is_a_gap_in_seq(world):
    world.tone = "linear"
    world.error_frames = {30, 31}  # completed with an error status: picamera2 drops them unseen
    cam = camera()
    cam.open()
    picam2 = world.instances[0]
    seqs, truth = [], []
    for busy in (0, 0, 2, 0, 5, 0, 0, 0, 0, 0):
        if busy:
            picam2.wait_frames(busy)  # the tracker was busy: picamera2 keeps only the newest
        frame = cam.read()
        seqs.append(frame.seq)
        truth.append(sensor_frame(frame))
        frame.release()
    assert [t - truth[0] for t in truth] == seqs  # every frame not read is a gap, however it was lost
    assert len(set(np.diff(seqs))) > 1  # and there were gaps
    cam.close()


def test_request_is_held_until_the_frame_is_released(world):
    cam = camera(timeout_s=0.3)
    cam.open()
    picam2 = world.instances[0]
    frame = cam.read()
    assert len(picam2.held) == 1
    frame.release()
    frame.release()  # a second release is harmless
    assert picam2.held == []
    frames = [cam.read() for _ in range(4)]
    with pytest.raises(CameraError, match="no frame"):  # all four buffers held: the camera starves
        cam.read()
    for f in frames:
        f.release()
    cam.close()


def test_a_timed_out_capture_leaves_no_buffer_behind(world):
    cam = camera(timeout_s=0.3)
    cam.open()
    picam2 = world.instances[0]
    stall(world, cam.read, CameraError)
    world.stall = False
    for _ in range(10):  # going on without a reopen, as calibrate-exposure's loop or a retry would
        cam.read().release()
    assert picam2.held == []  # picamera2 left the timed-out job queued: it would have kept a frame
    cam.close()
    assert not picam2.is_open


def test_a_frame_without_its_metadata_is_given_back_not_held(world, monkeypatch):
    cam = camera()
    cam.open()
    picam2 = world.instances[0]
    full = fake.CompletedRequest.get_metadata
    monkeypatch.setattr(fake.CompletedRequest, "get_metadata",
                        lambda self: {k: v for k, v in full(self).items() if k != "SensorTimestamp"})
    with pytest.raises(CameraError, match="unreadable"):
        cam.read()
    assert picam2.held == []  # a buffer kept for a frame nobody got would starve the camera
    monkeypatch.setattr(fake.CompletedRequest, "get_metadata", full)
    cam.read().release()
    cam.close()


def test_close_after_a_stall_does_not_wait_behind_the_timed_out_capture(world):
    cam = camera(timeout_s=0.3)
    cam.open()
    stall(world, cam.read, CameraError)
    cam.close()  # the fake raises if stop() would wait forever for a frame
    assert not world.instances[0].is_open


def test_the_fake_keeps_a_timed_out_capture_queued_as_picamera2_does(world):
    """picamera2 0.3.38: the job outlives its wait, swallows the next frame, and stop() queues behind it."""
    world.forever_s = 0.3
    picam2 = started_picamera2()
    stall(world, lambda: picam2.capture_request(wait=0.05), TimeoutError)
    world.stall = False
    request = picam2.capture_request(wait=1)  # the stale job takes the first frame, we the second
    assert len(picam2.held) == 2
    request.release()
    assert len(picam2.held) == 1  # the stale job's frame: nobody will ever release it
    stall(world, lambda: picam2.capture_request(wait=0.05), TimeoutError)
    with pytest.raises(fake.WaitedForever, match="stop"):
        picam2.stop()  # waits for a frame that will not come: the real one blocks forever
    picam2.cancel_all_and_flush()
    picam2.stop()  # with the queue flushed it goes through
    picam2.close()


@pytest.mark.parametrize("fps,every", [(25.0, 1), (40.0, 2)])
def test_the_fake_delivers_controls_with_the_next_requeued_request(world, fps, every):
    """request.py: controls ride on the next re-queued request; ipa_base.cpp: the AGC runs every
    frame up to 30 fps, every other frame above; the OV5647 applies them 2 frames after they are written."""
    period = int(1e6 / fps)
    picam2 = started_picamera2(controls={"AnalogueGain": 2.0, "FrameDurationLimits": (period, period)})
    held = [picam2.capture_request(wait=1) for _ in range(3)]
    picam2.set_controls({"AnalogueGain": 4.0})
    picam2.wait_frames(10)  # held requests carry nothing back: however long we wait, nothing changes
    late = picam2.capture_request(wait=1)
    assert late.get_metadata()["AnalogueGain"] == 2.0 and picam2.control_log == []
    held[0].release()  # the controls ride on this one, queued behind the others
    gains = []
    for _ in range(12):
        r = picam2.capture_request(wait=1)
        gains.append(r.get_metadata()["AnalogueGain"])
        r.release()
    assert gains[0] == 2.0 and gains[-1] == 4.0
    (change,) = picam2.control_log
    assert change["controls"]["AnalogueGain"] == 4.0
    assert 0 <= change["pushed"] - change["dequeued"] < every  # the IPA only acts on a frame whose algorithms run
    assert change["applied"] - change["pushed"] == 1 + fake.CONTROL_DELAY
    for r in held[1:] + [late]:
        r.release()
    picam2.close()


def test_every_capture_waits_with_the_configured_timeout(world):
    cam = camera(timeout_s=0.5)
    cam.open()
    cam.read().release()
    assert 0.5 in world.timeouts and not any(w is None or w is True for w in world.timeouts)  # never forever
    cam.close()


def test_exposure_changes_reach_the_sensor_a_few_frames_later(world):
    cam = camera()
    cam.open()
    cam.read().release()
    cam.set_exposure(3000, 4.0)
    log = world.instances[0].log
    assert log[-1] == ("set_controls", {"AeEnable": False, "ExposureTime": 3000, "AnalogueGain": 4.0})
    gains = []
    for _ in range(14):
        frame = cam.read()
        gains.append(frame.gain)
        frame.release()
    assert gains[0] == 2.0  # not on the next frame: the controls ride on the next request given back
    assert gains[-1] == 4.0 and gains.index(4.0) >= 4
    cam.close()


def test_stall_raises_camera_error_and_reopen_works(world):
    cam = camera(timeout_s=0.3)
    cam.release_wait_s = 0.0
    cam.open()
    held = cam.read()  # the service may still hold a frame when the camera dies
    stall(world, cam.read, CameraError)
    cam.set_exposure(3500, 2.5)
    cam.close()
    first = world.instances[0]
    assert not first.is_open and first.held == []  # the held frame went back before close
    held.release()  # the service's late release is a no-op
    world.stall = False
    cam.open()  # would fail with "busy" if the first Picamera2 had not been closed
    second = world.instances[1]
    assert second.log[0][1]["controls"]["ExposureTime"] == 3500  # the exposure survives a reopen
    frame = cam.read()
    assert frame.seq == 0
    frame.release()
    cam.close()
    cam.close()


def test_a_late_release_after_a_reopen_leaves_the_new_sessions_frame_alone(world):
    cam = camera()
    cam.release_wait_s = 0.0
    cam.open()
    old = cam.read()
    cam.close()  # takes old's buffer back: the tracker was too slow
    cam.open()
    new = cam.read()
    assert new.seq == old.seq == 0  # the same number in both sessions
    second = world.instances[1]
    old.release()  # the tracker finishes with the stale frame now
    assert len(second.held) == 1  # the new frame is still ours
    new.release()
    assert second.held == []  # and its buffer went back when its own release came
    cam.close()


def test_open_failure_is_a_camera_error(world):
    world.fail_on_open = 1  # busy: another program holds the camera
    cam = camera()
    with pytest.raises(CameraError, match="cannot open Pi camera"):
        cam.open()
    cam.open()
    cam.close()


def test_missing_camera_is_a_camera_error_and_nothing_is_constructed(world):
    world.cameras = 0
    with pytest.raises(CameraError, match="rpicam-hello --list-cameras"):
        camera().open()
    assert world.info_calls == 1 and world.constructed == 0


@pytest.mark.parametrize("fault", ["absent", "busy"])
def test_failed_opens_leak_no_file_descriptor(world, fault):
    cam = camera()
    gc.collect()
    before = open_fds()
    for _ in range(200):  # 10 s back-off: about half an hour of retries
        if fault == "absent":
            world.cameras = 0
        else:
            world.fail_on_open = 1
        with pytest.raises(CameraError):
            cam.open()
    gc.collect()
    assert open_fds() == before


def test_read_before_open_is_a_camera_error(world):
    with pytest.raises(CameraError, match="not open"):
        camera().read()


def test_missing_picamera2_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "picamera2", None)
    with pytest.raises(CameraError, match="--system-site-packages"):
        camera().open()


def test_picamera2_built_for_another_numpy_names_the_mismatch_and_the_fix(monkeypatch, tmp_path):
    fake.install_numpy_mismatch(monkeypatch, tmp_path)
    with pytest.raises(CameraError) as e:
        camera().open()
    msg = str(e.value)
    assert np.__version__ in msg and "numpy.dtype size changed" in msg
    assert "pip install 'numpy<2'" in msg and "hw/README.md" in msg


def test_the_capture_thread_gets_every_buffer_back(world):
    """The real capture thread over the fake: frames flow, drops release, nothing leaks at stop."""
    cam = camera(timeout_s=0.5)
    q = FrameQueue(depth=2)
    cap = Capture(cam, q, backoff_s=(0.01, 0.05))
    cap.start()
    got, end = [], time.monotonic() + 10
    while len(got) < 30 and time.monotonic() < end:
        frame = q.get(0.1)
        if frame is not None:
            got.append(frame.seq)
            frame.release()
    cap.stop()
    assert len(got) == 30 and got == sorted(set(got))
    assert world.instances[0].held == [] and not world.instances[0].is_open


@pytest.mark.parametrize("size,fps", [((640, 480), 58.9), ((1296, 972), 43.2), ((1920, 1080), 30.6), ((2592, 1944), 15.6)])
def test_each_mode_runs_up_to_its_frame_rate(size, fps):
    assert select_mode(size, fps).size == size


def test_too_fast_for_the_mode_is_refused_with_the_alternatives(world):
    with pytest.raises(ModeError) as e:
        camera(mode=(1920, 1080), fps=40.0)
    msg = str(e.value)
    assert "1920x1080 at up to 30.6 fps" in msg
    assert "640x480 <= 58.9 fps" in msg and "1296x972 <= 43.2 fps" in msg and "2592x1944 <= 15.6 fps" in msg
    assert world.instances == []  # refused before touching the camera


def test_unknown_size_is_refused_with_the_alternatives():
    with pytest.raises(ModeError, match=r"no such mode.*1296x972 <= 43.2 fps"):
        camera(mode=(1280, 720))


def test_close_waits_for_the_frame_the_tracker_is_still_reading(world, caplog):
    cam = camera()
    cam.release_wait_s = 10.0  # returns as soon as the frame is back; generous for a loaded machine
    cam.open()
    frame = cam.read()
    done = []

    def tracker():
        time.sleep(0.1)  # still detecting markers in the view when the camera fails
        done.append(len(world.instances[0].held))  # its buffer must still be ours
        frame.release()

    t = threading.Thread(target=tracker)
    t.start()
    cam.close()
    t.join()
    assert done == [1]
    assert "still held" not in caplog.text
    assert world.instances[0].held == []


def small_face_scene(size=(1296, 972)):
    """A textured floor with one 4x4 ArUco face 18 px across: remembered undecimated (d = 1)."""
    w, h = size
    rng = np.random.default_rng(5)
    scene = cv2.GaussianBlur(rng.integers(40, 200, (h, w), dtype=np.uint8), (0, 0), 3)
    face = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 7, 18)
    x, y = w // 2, h // 2
    scene[y - 3:y + 21, x - 3:x + 21] = 230
    scene[y:y + 18, x:x + 18] = face
    return scene, np.array([[x, y], [x + 18, y], [x + 18, y + 18], [x, y + 18]], np.float64) - 0.5


def test_a_face_remembered_from_a_frame_keeps_its_look_after_the_frame_is_released(world):
    """The appearance template must not be a view of the camera buffer, which the ISP refills."""
    world.scene, corners = small_face_scene()
    cam = camera()
    cam.open()
    appearances = Appearances(cells=6)
    frame = cam.read()
    appearances.remember(frame.image, 1, [(7, corners)])
    frame.release()  # the buffer goes back to the ISP (the fake scribbles 0xEE over it at once)
    for _ in range(3):
        later = cam.read()  # the same scene: the face has not moved
        moved = appearances.moved(later.image, 1, 7, corners)
        later.release()
        assert moved is not None and np.abs(moved - corners).max() == 0
    cam.close()


def test_a_released_frame_no_longer_holds_the_camera_buffer(world):
    gc.collect()
    before = fake.open_mappings()
    cam = camera()
    cam.open()
    frame = cam.read()
    frame.release()
    assert frame.image is None  # a Frame left in a loop's local can no longer pin (or read) the buffer
    cam.close()
    gc.collect()
    assert fake.open_mappings() == before


def test_a_hundred_reopens_leave_no_buffer_mapped_and_no_fd_open(world):
    """Every close gives the DMA buffers back whole: no view of one outlives its release."""
    world.scene, corners = small_face_scene((640, 480))
    cam = camera(mode=(640, 480), fps=30.0)
    appearances = Appearances(cells=6)  # the tracker's: it lives across camera reopens
    gc.collect()
    fds, mapped = open_fds(), fake.open_mappings()
    counts = []
    for i in range(100):
        cam.open()
        frame = cam.read()  # as the capture thread and the tracking loop do, `frame` outlives the close
        appearances.remember(frame.image, i, [(7, corners)])
        frame.release()
        cam.close()
        world.instances.clear()  # the test keeps no Picamera2 alive itself
        if i % 10 == 9:
            gc.collect()
            counts.append((open_fds() - fds, fake.open_mappings() - mapped))
    assert counts == [(0, 0)] * 10  # open fds and mapped buffers flat
    assert getattr(world, "del_errors", []) == []


def test_an_init_that_fails_after_acquiring_the_camera_leaks_no_fd(world):
    """picamera2: close() raises KeyError in _cm.cleanup before it closes the notify pipe."""
    cam = camera()
    gc.collect()
    before = open_fds()
    for _ in range(50):
        world.fail_after_acquire = 1
        with pytest.raises(CameraError, match="cannot open Pi camera"):
            cam.open()
    gc.collect()
    assert open_fds() == before
    cam.open()  # and the camera was given back: the next open acquires it
    cam.close()


def test_no_raw_stream_is_allocated(world):
    cam = camera()
    cam.open()
    picam2 = world.instances[0]
    assert picam2.camera_configuration()["raw"] is None  # picamera2's default raw={} costs 4 buffers of CMA
    assert list(picam2.allocator.frame_buffers) == ["main"]
    assert picam2.camera_configuration()["sensor"]["output_size"] == (1296, 972)  # the mode is still chosen
    cam.close()


def test_the_numpy_fix_keeps_the_opencv_pin(monkeypatch, tmp_path):
    """The advice must not pull OpenCV 4.11, which pyproject's [pi] extra excludes."""
    import tomllib
    from pathlib import Path
    extras = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    pin = next(r for r in extras["pi"] if r.startswith("opencv-python-headless"))
    fake.install_numpy_mismatch(monkeypatch, tmp_path)
    with pytest.raises(CameraError) as e:
        camera().open()
    assert f"'{pin}'" in str(e.value) and "'numpy<2'" in str(e.value)


def patch_on_floor(floor: int, size=(640, 480)) -> tuple[np.ndarray, np.ndarray]:
    """A dark grey square (a black square's print, 30 of 255) on a plain floor."""
    w, h = size
    scene = np.full((h, w), floor, np.uint8)
    scene[h // 2 - 20:h // 2 + 20, w // 2 - 20:w // 2 + 20] = 30
    return scene, scene == 30


def test_adaptive_contrast_is_tuned_off_so_a_level_does_not_depend_on_the_rest_of_the_view(world):
    """ov5647.json enables rpi.contrast's histogram stretch; movitd's tuning turns it off."""
    levels = []
    for floor in (20, 240):  # the same square on a dark, then a bright floor
        world.scene, patch = patch_on_floor(floor)
        cam = camera(mode=(640, 480), fps=30.0)
        cam.open()
        picam2 = world.instances[-1]
        assert fake.Picamera2.find_tuning_algo(picam2.tuning, "rpi.contrast")["ce_enable"] == 0
        frame = cam.read()
        levels.append(float(frame.image[patch].mean()))
        frame.release()
        cam.close()
    assert levels[0] == levels[1]


def test_the_fake_stretches_the_tone_curve_by_the_histogram_with_the_stock_tuning(world):
    """contrast.cpp: with ce_enable 1 the same square comes out at another level on another floor."""
    levels = []
    for floor in (20, 240):
        world.scene, patch = patch_on_floor(floor)
        picam2 = started_picamera2()  # no tuning: the stock ov5647.json
        request = picam2.capture_request(wait=1)
        levels.append(float(request.make_array("main")[:480, :640][patch].mean()))
        request.release()
        picam2.close()
    assert levels[0] - levels[1] >= 3  # the dark floor's stretch lifts it


def test_after_a_frontend_timeout_frames_come_back_only_through_a_reopen(world):
    """pipeline_base.cpp cameraTimeout: the queued requests are cancelled; the capture thread reopens."""
    world.frontend_timeout_s = 0.2
    cam = camera(timeout_s=0.3)
    q = FrameQueue(depth=2)
    cap = Capture(cam, q, backoff_s=(0.01, 0.05))
    cap.start()
    assert q.get(2.0) is not None
    world.stall = True
    end = time.monotonic() + 5
    while cap.stats.failures < 1 and time.monotonic() < end:
        frame = q.get(0.05)
        if frame is not None:
            frame.release()
    first = world.instances[0]
    world.stall = False
    got = 0
    end = time.monotonic() + 5
    while got < 5 and time.monotonic() < end:
        frame = q.get(0.1)
        if frame is not None:
            got += 1
            frame.release()
    cap.stop()
    assert got == 5 and cap.stats.reopens >= 1
    assert first.camera is None and first.held == []  # the dead session was closed, its buffers back


def test_the_fake_cancels_the_queue_on_a_frontend_timeout_and_drops_startup_frames(world):
    world.frontend_timeout_s = 0.1
    picam2 = started_picamera2()
    picam2.capture_request(wait=1).release()
    assert picam2.camera.completed - picam2.frames >= world.startup_frames  # completed, never seen
    stall(world, lambda: picam2.capture_request(wait=0.05), TimeoutError)
    time.sleep(0.3)
    world.stall = False
    with pytest.raises(TimeoutError):
        picam2.capture_request(wait=0.2)  # no request left queued: nothing comes until stop and start
    picam2.cancel_all_and_flush()
    picam2.stop()
    picam2.start()
    picam2.capture_request(wait=1).release()
    picam2.close()


@pytest.mark.parametrize("size,shortest_us", [((1296, 972), 92), ((2592, 1944), 130)])
def test_the_fake_reports_the_configured_modes_shortest_exposure(world, size, shortest_us):
    """4 rows of the mode: 4 x 23.2 us at 1296x972, 4 x 32.5 us at full resolution."""
    picam2 = fake.Picamera2(0)
    picam2.configure(picam2.create_video_configuration(main={"size": size, "format": "YUV420"}, buffer_count=2,
                                                       sensor={"output_size": size}))
    assert picam2.camera_controls["ExposureTime"][0] == shortest_us
    picam2.close()


def test_timeouts_racing_the_frames_leave_no_buffer_behind(world):
    """A capture given up just as its frame lands (on picamera2's own thread) is given back, never kept."""
    world.frame_wall_s = 0.01
    cam = camera(mode=(640, 480), fps=30.0, timeout_s=0.006)
    cam.open()
    picam2 = world.instances[0]
    outcomes = []
    for _ in range(80):
        try:
            cam.read().release()
            outcomes.append("frame")
        except CameraError:
            outcomes.append("timeout")
    assert {"frame", "timeout"} <= set(outcomes)  # both happened: the race was run
    time.sleep(0.05)
    assert picam2.held == [] and picam2._job_list == []
    cam.read().release()  # and the camera still delivers
    cam.close()
