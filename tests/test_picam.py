"""PiCamera against a fake Picamera2 that copies picamera2 0.3.38's API (tests/fakes/picamera2.py)."""

from __future__ import annotations

import numpy as np
import pytest

from fakes import picamera2 as fake
from movitd.camera.base import CameraError
from movitd.camera.modes import ModeError, select_mode
from movitd.camera.picam import PiCamera
from movitd.config import CameraConfig


@pytest.fixture
def world(monkeypatch):
    return fake.install(monkeypatch)


def camera(**kw) -> PiCamera:
    return PiCamera(CameraConfig(backend="picamera2", **kw), 4780)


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


def test_grayscale_is_the_y_plane_viewed_through_the_stride(world):
    cam = camera()
    cam.open()
    frame = cam.read()
    stride = world.instances[0].stream_configuration("main")["stride"]
    assert stride == 1344 != 1296  # padded rows: the case that breaks a naive reshape
    assert frame.image.shape == (972, 1296) and frame.image.dtype == np.uint8
    assert frame.image.strides == (stride, 1)  # a view into the buffer, not a copy
    assert not (frame.image == 0xEE).any()  # no padding bytes leaked into the picture
    expected = (np.arange(1296)[None, :] + np.arange(972)[:, None]) % 200
    np.testing.assert_array_equal(frame.image, expected)
    frame.release()
    cam.close()


def test_frame_carries_what_the_sensor_applied_not_what_was_asked(world):
    cam = camera(gain=2.03)
    cam.open()
    frame = cam.read()
    line_us = 23.216
    assert frame.exposure_us == int(round(4780 / line_us) * line_us) != 4780
    assert frame.gain == 2.0  # quantised to 1/16
    # SensorTimestamp is the first row's end of exposure: back half an exposure, on half a readout.
    readout_ns = 972 * 1896 / 81_666_700 * 1e9
    assert frame.t_capture_ns == pytest.approx(10_000_000_000 - frame.exposure_us * 500 + readout_ns / 2, abs=1000)
    frame.release()
    cam.close()


def test_request_is_held_until_the_frame_is_released(world):
    cam = camera()
    cam.open()
    picam2 = world.instances[0]
    frame = cam.read()
    assert len(picam2.held) == 1 and picam2.held[0].mapped == 1
    frame.release()
    frame.release()  # a second release is harmless
    assert picam2.held == []
    frames = [cam.read() for _ in range(3)]
    with pytest.raises(CameraError, match="no frame"):  # all buffers held: the camera starves
        cam.read()
    for f in frames:
        f.release()
    cam.read().release()
    cam.close()


def test_every_capture_waits_with_the_configured_timeout(world):
    cam = camera(timeout_s=0.5)
    cam.open()
    cam.read().release()
    assert world.timeouts == [0.5]
    cam.close()


def test_set_exposure_sends_controls_while_running(world):
    cam = camera()
    cam.open()
    cam.set_exposure(3000, 4.0)
    log = world.instances[0].log
    assert log[-1] == ("set_controls", {"AeEnable": False, "ExposureTime": 3000, "AnalogueGain": 4.0})
    frame = cam.read()
    assert frame.gain == 4.0
    frame.release()
    cam.close()


def test_stall_raises_camera_error_and_reopen_works(world):
    cam = camera()
    cam.open()
    held = cam.read()  # the service may still hold a frame when the camera dies
    world.stall = True
    with pytest.raises(CameraError, match="no frame from the Pi camera"):
        cam.read()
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


def test_open_failure_is_a_camera_error(world):
    world.fail_on_open = 1
    cam = camera()
    with pytest.raises(CameraError, match="cannot open Pi camera"):
        cam.open()
    cam.open()
    cam.close()


def test_missing_camera_is_a_camera_error(world):
    world.cameras = 0
    with pytest.raises(CameraError, match="rpicam-hello --list-cameras"):
        camera().open()


def test_read_before_open_is_a_camera_error(world):
    with pytest.raises(CameraError, match="not open"):
        camera().read()


def test_missing_picamera2_says_how_to_install_it(monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "picamera2", None)
    with pytest.raises(CameraError, match="--system-site-packages"):
        camera().open()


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
    import threading
    import time

    cam = camera()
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
