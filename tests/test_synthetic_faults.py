"""The simulated camera's fault hook: a faults file written from outside stalls it or makes it vanish."""

import time

import pytest

from movitd import config
from movitd.calibration import nominal_ov5647
from movitd.camera import CameraError
from movitd.camera.synthetic import SyntheticCamera


def camera(tmp_path):
    cfg = config.parse("camera: {backend: synthetic, mode: [320, 240], fps: 30, "
                       f"synthetic: {{background: clean, cache_mb: 0, faults_file: {tmp_path / 'faults'}}}}}\n"
                       "markers:\n  reference: {id: 0, size_mm: 60}\n")
    cam = SyntheticCamera(cfg, nominal_ov5647(cfg.camera.mode), 4000)
    return cam, tmp_path / "faults"


def test_no_faults_file_is_no_fault(tmp_path):
    cam, _ = camera(tmp_path)
    cam.open()
    assert cam.read().seq == 0
    cam.close()


def test_a_stall_holds_the_read_until_its_deadline_and_the_sensor_runs_on(tmp_path):
    cam, faults = camera(tmp_path)
    cam.open()
    first = cam.read().seq
    faults.write_text(f"stall_until {time.monotonic() + 0.5}\n")
    t0 = time.monotonic()
    frame = cam.read()
    assert time.monotonic() - t0 >= 0.5
    assert frame.seq - first >= 14, "the frames of the stall never came: a gap in seq, as on the sensor"
    cam.close()


def test_a_vanished_camera_fails_reads_and_opens_until_its_deadline(tmp_path):
    cam, faults = camera(tmp_path)
    cam.open()
    cam.read()
    faults.write_text(f"gone_until {time.monotonic() + 1.0}\n")
    with pytest.raises(CameraError, match="gone"):
        cam.read()
    cam.close()
    with pytest.raises(CameraError, match="gone"):
        cam.open()
    time.sleep(1.0)
    cam.open()
    assert cam.read() is not None
    cam.close()
