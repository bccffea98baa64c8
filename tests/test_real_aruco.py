"""Real webcam images (ArUco's own test data): six 50 mm DICT_ARUCO_ORIGINAL markers on one sheet.

expected.yml holds what the ArUco library computed. Its corners come from thresholded contours,
which sit about half a pixel inside the true edge; our edge-fitted corners sit that much further
out, so the poses agree to about a percent of the distance, and ArUco's contour refinement run
through our pipeline reproduces its corners exactly.
"""

import math

import cv2
import numpy as np
import pytest
import yaml

from movitd import calibration, config
from movitd.camera.base import Frame
from movitd.pipeline import Tracker, TrackerOptions
from movitd.vision.detect import DetectorOptions, MarkerDetector
from movitd.vision.geometry import marker_set

IDS = [101, 601, 701, 801, 901, 1001]
SIDE_MM = 50.0
ARUCO_FRAME = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def load_expected(folder):
    text = (folder / "expected.yml").read_text().split("\n", 1)[1]  # drop OpenCV's %YAML:1.0
    return {m["id"]: m for m in yaml.safe_load(text)["Markers"]}


def sheet_config(reference_id=101):
    singles = "".join(f"    m{i}: {{id: {i}, size_mm: {SIDE_MM}}}\n" for i in IDS if i != reference_id)
    return config.parse(f"markers:\n  dictionary: DICT_ARUCO_ORIGINAL\n"
                        f"  reference: {{id: {reference_id}, size_mm: {SIDE_MM}}}\n"
                        f"  bracelets: {{}}\n  singles:\n{singles}")


@pytest.fixture
def aruco(testdata):
    folder = testdata / "aruco-single"
    return folder, calibration.load(folder / "intrinsics.yml"), load_expected(folder)


def test_all_six_markers_found_near_arucos_corners(aruco):
    folder, cal, expected = aruco
    image = cv2.imread(str(folder / "image-test.png"), cv2.IMREAD_GRAYSCALE)
    found = MarkerDetector("DICT_ARUCO_ORIGINAL", set(IDS), cal).detect(image)
    assert sorted(d.id for d in found) == IDS
    for d in found:
        ref = np.array(expected[d.id]["corners"])
        assert np.abs(d.image - ref).max() < 1.6, d.id
        # ours are larger by the half-pixel contour inset, never smaller
        grow = np.linalg.norm(d.image - d.image.mean(0), axis=1) - np.linalg.norm(ref - ref.mean(0), axis=1)
        assert 0.1 < grow.mean() < 1.2, (d.id, grow)


def test_contour_refinement_reproduces_arucos_corners(aruco):
    folder, cal, expected = aruco
    image = cv2.imread(str(folder / "image-test.png"), cv2.IMREAD_GRAYSCALE)
    det = MarkerDetector("DICT_ARUCO_ORIGINAL", set(IDS), cal, DetectorOptions(refine="contour"))
    for d in det.detect(image):
        assert np.abs(d.image - np.array(expected[d.id]["corners"])).max() < 0.5, d.id


def test_poses_agree_with_arucos_reference_values(aruco):
    folder, cal, expected = aruco
    image = cv2.imread(str(folder / "image-test.png"), cv2.IMREAD_GRAYSCALE)
    # a webcam's recording: its rolling shutter's readout is not known (camera.row_time_s None)
    tracker = Tracker(marker_set(sheet_config().markers), "DICT_ARUCO_ORIGINAL", cal,
                      TrackerOptions(with_markers=True, row_time_s=None))
    record = tracker.process(Frame(image, 0, 0, 0, 1.0))
    assert sorted(m.id for m in record.markers) == IDS
    for m in record.markers:
        t_ref = np.array(expected[m.id]["Tvec"]) * SIDE_MM  # expected.yml is in marker-side units
        assert np.linalg.norm(np.array(m.tvec_mm) - t_ref) < 0.025 * np.linalg.norm(t_ref), m.id
        r_ours = cv2.Rodrigues(np.array(m.rvec))[0]
        # the ArUco library's marker frame is ours turned -90° about z (its x is our -y)
        r_ref = cv2.Rodrigues(np.array(expected[m.id]["Rvec"]))[0] @ ARUCO_FRAME.T
        angle = math.degrees(math.acos(np.clip((np.trace(r_ours.T @ r_ref) - 1) / 2, -1, 1)))
        assert angle < 2.0, (m.id, angle)  # measured 0.2-0.6°


def video_records(folder, cal):
    # a webcam's recording: its rolling shutter's readout is not known (camera.row_time_s None)
    tracker = Tracker(marker_set(sheet_config().markers), "DICT_ARUCO_ORIGINAL", cal,
                      TrackerOptions(with_markers=True, row_time_s=None))
    cap = cv2.VideoCapture(str(folder / "video.avi"))
    seq = 0
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
            yield tracker.process(Frame(gray, seq, seq * 33_333_333, 0, 1.0))
            seq += 1
    finally:
        cap.release()


def test_markers_on_one_sheet_keep_their_distances_through_the_video(aruco):
    folder, cal, _ = aruco
    dist: dict[tuple[int, int], list[float]] = {}
    frames = 0
    for record in video_records(folder, cal):
        frames += 1
        t = {m.id: np.array(m.tvec_mm) for m in record.markers}
        for a in t:
            for b in t:
                if a < b:
                    dist.setdefault((a, b), []).append(float(np.linalg.norm(t[a] - t[b])))
    assert frames == 145
    assert len(dist) == 15
    for pair, d in dist.items():
        assert len(d) > 60, pair
        assert np.std(d) < 5.0, (pair, np.std(d))  # the bar
    # regression guards: today 2.03 mm median and 3.31 mm worst (2026-12-24), with 25 % margin
    stds = [float(np.std(d)) for d in dist.values()]
    assert np.median(stds) <= 2.6, sorted(stds)
    assert max(stds) <= 4.2, sorted(stds)


def test_positions_in_the_reference_frame_stay_constant_through_the_video(aruco):
    folder, cal, _ = aruco
    pos: dict[str, list] = {}
    with_reference = 0
    for record in video_records(folder, cal):
        with_reference += record.reference.valid
        for name, s in record.singles.items():
            if s.valid:
                pos.setdefault(name, []).append(s.pos_mm)
            else:
                assert s.pos_mm is None  # never zeros
    assert with_reference > 110
    for name, p in pos.items():
        p = np.array(p)
        assert len(p) > 80, name
        # in-plane scatter comes from the 50 mm reference's own orientation noise at 100-190 mm
        assert np.all(p.std(axis=0)[:2] < 6.0), (name, p.std(axis=0))
        assert p.std(axis=0)[2] < 11.0, (name, p.std(axis=0))
        # regression guards: today's worst 3.16 mm in-plane and 6.88 mm in z (2026-12-24), with 25 % margin
        assert np.all(p.std(axis=0)[:2] <= 4.0), (name, p.std(axis=0))
        assert p.std(axis=0)[2] <= 8.6, (name, p.std(axis=0))
        assert abs(np.median(p[:, 2])) < 10.0  # the sheet is flat: z ≈ 0 in the reference frame


def sheet_positions(folder, cal, reference_id, method):
    """Every single's position in the reference frame, per frame (NaN when not reported)."""
    tracker = Tracker(marker_set(sheet_config(reference_id).markers), "DICT_ARUCO_ORIGINAL", cal,
                      TrackerOptions(method=method, row_time_s=None))
    cap = cv2.VideoCapture(str(folder / "video.avi"))
    rows, sigmas, seq = [], [], 0
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            r = tracker.process(Frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), seq, seq * 33_333_333, 0, 1.0))
            rows.append([s.pos_mm if s.valid else (math.nan,) * 3 for s in r.singles.values()])
            sigmas.append([s.sigma_mm if s.valid else math.nan for s in r.singles.values()])
            seq += 1
    finally:
        cap.release()
    return np.array(rows, dtype=float), np.array(sigmas, dtype=float)


@pytest.mark.parametrize("reference_id", [101, 701, 901])
def test_no_frame_moves_every_position_at_once_and_p95_beats_the_prototype(aruco, reference_id):
    """The sheet is rigid: a wrong or stale reference pose shows as every single moving together
    (901: the camera's jerk at frames 27-28 skewed the reference ~50 px a frame through the rolling
    shutter, and moved every single 20-50 mm, until the skew was taken out, vision/shutter.py)."""
    folder, cal, _ = aruco
    ours, sigma = sheet_positions(folder, cal, reference_id, "movit")
    proto, _ = sheet_positions(folder, cal, reference_id, "prototype")
    dev = {name: np.linalg.norm(p - np.nanmedian(p, axis=0), axis=2) for name, p in (("ours", ours), ("proto", proto))}
    seen = ~np.isnan(dev["ours"])
    together = (seen.sum(axis=1) >= 2) & np.all(np.where(seen, dev["ours"] > 20.0, True), axis=1)
    assert not np.any(together), np.flatnonzero(together)
    both = seen & ~np.isnan(dev["proto"])
    # measured p95 11.7 vs 37.0 mm (reference 101), 7.9 vs 13.0 mm (701), 7.8 vs 13.4 (901)
    assert np.percentile(dev["ours"][both], 95) <= np.percentile(dev["proto"][both], 95)
    # every valid single carries a sigma_mm
    assert np.all(np.isfinite(sigma[seen])) and np.all(sigma[seen] > 0)
