"""`movitd track`: a recording in, one NDJSON record per frame out, and a summary."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from movitd import config
from movitd.calibration import CameraCalibration
from movitd.camera.base import Frame
from movitd.pipeline import Tracker
from movitd.vision.geometry import marker_set

SHEET = """\
camera: {{calibration: {cal}}}
markers:
  dictionary: DICT_ARUCO_ORIGINAL
  reference: {{id: 101, size_mm: 50}}
  bracelets: {{}}
  singles:
    m601: {{id: 601, size_mm: 50}}
    m701: {{id: 701, size_mm: 50}}
"""


def run_track(*args):
    return subprocess.run([sys.executable, "-m", "movitd", "track", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


@pytest.fixture
def sheet(testdata, tmp_path):
    cfg = tmp_path / "sheet.yaml"
    cfg.write_text(SHEET.format(cal=testdata / "aruco-single" / "intrinsics.yml"))
    return cfg


def test_track_a_video_writes_one_record_per_frame_and_a_summary(testdata, sheet, tmp_path):
    out = tmp_path / "out.ndjson"
    p = run_track(testdata / "aruco-single" / "video.avi", "--config", sheet, "--output", out)
    assert p.returncode == 0, p.stderr
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(records) == 145
    assert [r["seq"] for r in records] == list(range(145))
    assert records[1]["t_capture_ns"] - records[0]["t_capture_ns"] == 25_000_000  # camera.fps 40
    for r in records:
        assert set(r["singles"]) == {"m601", "m701"}
        for s in r["singles"].values():
            assert ("pos_mm" in s) == s["valid"]
        assert "markers" not in r
    assert sum(r["singles"]["m701"]["valid"] for r in records) > 100
    assert "frames: 145" in p.stderr
    assert "m701: tracked" in p.stderr and "median reprojection error" in p.stderr and "ms/frame" in p.stderr


def test_reprocessing_a_recording_gives_identical_records(testdata, sheet, tmp_path):
    a, b = tmp_path / "a.ndjson", tmp_path / "b.ndjson"
    for out in (a, b):
        assert run_track(testdata / "aruco-single" / "video.avi", "--config", sheet, "--output", out).returncode == 0
    assert a.read_bytes() == b.read_bytes()


def test_track_an_image_folder_in_name_order_with_raw_markers(testdata, sheet, tmp_path):
    cap = cv2.VideoCapture(str(testdata / "aruco-single" / "video.avi"))
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(5):
        ok, img = cap.read()
        assert ok
        cv2.imwrite(str(frames / f"f{i:03d}.png"), img)
    cap.release()
    p = run_track(frames, "--config", sheet, "--markers")
    assert p.returncode == 0, p.stderr
    records = [json.loads(line) for line in p.stdout.splitlines()]
    assert len(records) == 5
    ids = {m["id"] for m in records[0]["markers"]}
    assert {101, 601, 701} <= ids
    m = records[0]["markers"][0]
    assert len(m["corners_px"]) == 4 and len(m["rvec"]) == 3 and m["tvec_mm"][2] > 100


def test_track_reports_a_config_mistake_and_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("markers:\n  reference: {id: 0, size_mm: -1}\n")
    p = run_track(tmp_path, "--config", bad)
    assert p.returncode == 2
    assert "bad.yaml:2: markers.reference.size_mm: must be > 0, got -1" in p.stderr


DEMO = config.parse("markers:\n  reference: {id: 0, size_mm: 60}\n")
CAL = CameraCalibration(np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]), np.zeros((1, 5)), (640, 480))


def paper_with_marker(marker_id: int) -> np.ndarray:
    """A white sheet with one 120 px DICT_4X4_50 marker on it."""
    img = np.full((480, 640), 230, np.uint8)
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), marker_id, 120)
    img[180:300, 260:380] = marker
    return img


def test_no_markers_in_view_means_every_limb_invalid_and_no_positions():
    tracker = Tracker(marker_set(DEMO.markers), "DICT_4X4_50", CAL)
    r = tracker.process(Frame(np.full((480, 640), 128, np.uint8), 0, 0, 4000, 2.0))
    assert not r.reference.valid
    assert set(r.limbs) == {"left_wrist", "right_wrist", "left_ankle", "right_ankle"}
    assert all(not o.valid and o.pos_mm is None for o in r.limbs.values())
    d = r.to_dict()
    assert all(v == {"valid": False} for v in d["limbs"].values())


def test_an_unconfigured_marker_id_is_ignored():
    tracker = Tracker(marker_set(DEMO.markers), "DICT_4X4_50", CAL)
    assert not tracker.process(Frame(paper_with_marker(42), 0, 0, 0, 1.0)).reference.valid
    r = tracker.process(Frame(paper_with_marker(0), 1, 0, 0, 1.0))
    assert r.reference.valid and r.reference.reproj_px < 0.5


def test_a_limb_seen_without_the_reference_is_not_valid():
    tracker = Tracker(marker_set(DEMO.markers), "DICT_4X4_50", CAL)
    r = tracker.process(Frame(paper_with_marker(3), 0, 0, 0, 1.0))  # a left-wrist face alone
    wrist = r.limbs["left_wrist"]
    assert not wrist.valid and wrist.pos_mm is None
    assert wrist.faces == (3,) and wrist.cam_pos_mm is not None


def test_track_an_empty_folder_says_so_without_a_traceback(sheet, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    p = run_track(empty, "--config", sheet)
    assert p.returncode == 1
    assert "empty: no images" in p.stderr and "Traceback" not in p.stderr


def test_track_names_its_calibration_and_leaves_unknown_exposure_out(tmp_path):
    """Without camera.exposure_us the recording's exposure and gain are unknown: no 0 and no 1.0 in the records."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    import cv2
    import numpy as np
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((480, 640), 100, np.uint8))
    repo = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    for extra, known in (("", False), ("camera: {exposure_us: 3000, gain: 4.0}\n", True)):
        cfg = tmp_path / "m.yaml"
        cfg.write_text(extra + "markers:\n  reference: {id: 0, size_mm: 60}\n")
        p = subprocess.run([sys.executable, "-m", "movitd", "track", str(frames), "--config", str(cfg)],
                           capture_output=True, text=True, env=env, timeout=60)
        assert p.returncode == 0, p.stderr
        records = [json.loads(line) for line in p.stdout.splitlines()]
        assert len(records) == 3
        assert "calibration: nominal OV5647 640x480" in p.stderr
        if known:
            assert all(r["exposure_us"] == 3000 and r["gain"] == 4.0 for r in records)
        else:
            assert all("exposure_us" not in r and "gain" not in r for r in records)
            assert "no camera.calibration in the config" in p.stderr
