"""Tracking by prediction: the windows hold the markers, and lost markers are found again quickly."""

import numpy as np
import pytest

from movitd import config
from movitd.calibration import nominal_ov5647
from movitd.camera.base import Frame
from movitd.pipeline import Tracker, TrackerOptions
from movitd.sim.render import Renderer
from movitd.vision.geometry import marker_set
from movitd.vision.search import Outline, Window, merge_windows, object_window

CAL = nominal_ov5647((1296, 972))
FRAME_NS = 25_000_000
SCENE = """\
camera: {{backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 4000,
         synthetic: {{seed: {seed}, speed_mm_s: 304, background: {background}}}}}
markers:
  reference: {{id: 0, size_mm: 60}}
"""


def scene(seed=0, background="clean"):
    cfg = config.parse(SCENE.format(seed=seed, background=background))
    return Renderer(cfg, CAL), marker_set(cfg.markers)


def bench_scene():
    """bench/bench_speed.py's scene, seed 0: the camera close enough that the wrists swing out of view."""
    cfg = config.parse("""\
camera: {backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 2500, gain: 6,
         synthetic: {seed: 0, distance_mm: 375, speed_mm_s: 304}}
markers:
  reference: {id: 0, size_mm: 60}
""")
    return Renderer(cfg, CAL), marker_set(cfg.markers)


def inside(w: Window, corners: np.ndarray) -> bool:
    return bool(np.all(corners[:, 0] >= w.x0) and np.all(corners[:, 0] < w.x1)
                and np.all(corners[:, 1] >= w.y0) and np.all(corners[:, 1] < w.y1))


def test_predicted_windows_hold_every_face_in_the_next_frame():
    renderer, markers = scene(seed=1)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    outlines = {m.name: Outline.of(m) for m in markers.objects}
    checked = missed = 0
    for i in range(40):
        t_ns = i * FRAME_NS
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=t_ns)
        corners = renderer.true_corners(truth)
        if i >= 3:  # the windows the tracker would search, from what it knew before this frame
            for m in markers.objects:
                predicted = tracker._tracks[m.name].prediction(t_ns)
                if predicted is None:
                    continue
                w = object_window(outlines[m.name], *predicted[:2], CAL.camera_matrix, CAL.dist_coeffs,
                                  predicted[2], CAL.size)
                for f in m.faces:
                    c = corners[f.id]
                    if truth.face_view_deg[m.name][f.id] < 70 and np.all(c >= 0) and np.all(c < CAL.size):
                        checked += 1
                        missed += w is None or not inside(w, c)
        tracker.process(Frame(image, i, t_ns, 4000, 2.0))
    assert checked > 200
    assert missed == 0


def test_an_object_predicted_out_of_the_frame_gets_no_window():
    """A wrist that left the frame: no face can be found there, however wide its motion pad."""
    _, markers = scene()
    outline = Outline.of(markers.reference)
    k = CAL.camera_matrix
    z = 400.0
    x_edge = (0 - k[0, 2]) * z / k[0, 0]  # the frame's left edge at that depth, mm
    face = markers.reference.faces[0].size
    facing_camera = np.diag([1.0, -1.0, -1.0])  # the marker's z axis toward the camera
    window = lambda x, pad: object_window(outline, facing_camera, np.array([x, 0.0, z]), k, CAL.dist_coeffs, pad,
                                          CAL.size)
    assert window(x_edge - 2 * face, 200.0) is None  # wholly outside, a pad of 200 mm notwithstanding
    assert window(x_edge + face, 5.0) is not None  # inside, near the edge
    # a tenth of it out: ArUco cannot find it there (it needs all of a face), the acquisition takes over
    assert window(x_edge + 0.4 * face, 5.0) is None

def test_windows_are_a_fraction_of_the_frame():
    renderer, markers = scene(seed=1)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    areas = []
    calls = []
    find = tracker.planner.search.find

    def spy(gray, windows, acquire, whole=False, **kw):
        areas.append((frame, sum(w.area for w in merge_windows(windows))))
        calls.append((acquire, whole))
        return find(gray, windows, acquire, whole, **kw)

    find_faces = tracker.planner.search.find_faces

    def spy_faces(gray, windows, **kw):
        areas.append((frame, sum(w.area for w in merge_windows(windows))))
        return find_faces(gray, windows, **kw)

    tracker.planner.search.find, tracker.planner.search.find_faces = spy, spy_faces
    for frame in range(20):
        image, _ = renderer.render(frame / 40, 4000, 2.0, t_ns=frame * FRAME_NS)
        tracker.process(Frame(image, frame, frame * FRAME_NS, 4000, 2.0))
    assert calls[0] == (True, True)  # nothing tracked yet: the whole (decimated) frame
    # once tracked, faces are re-found from their predicted corners: the windows that still run are
    # mostly single faces' the re-find did not confirm (turned far), each a few percent of the frame
    later = [area for frame, area in areas if frame >= 5]
    assert np.median(later) < 0.03 * CAL.size[0] * CAL.size[1]
    assert all(area < 0.35 * CAL.size[0] * CAL.size[1] for area in later)


def test_a_limb_its_window_did_not_find_is_left_to_the_acquisition_until_seen_again():
    # a wrist leaving the frame, or turned away: one window, not one a frame (and growing) while its track coasts
    renderer, markers = scene(seed=1)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    windows = {}
    find = tracker.planner.search.find

    def spy(gray, ws, acquire, whole=False, **kw):
        windows.setdefault(frame, len(ws))  # the windows' search (a whole frame's may follow: all vanished at once)
        return find(gray, ws, acquire, whole, **kw)

    tracker.planner.search.find = spy
    for frame in range(20):
        hidden = 10 <= frame < 14  # every marker gone for four frames (100 ms: the tracks still coast)
        image, _ = renderer.render(frame / 40, 4000, 2.0, t_ns=frame * FRAME_NS, draw_markers=not hidden)
        record = tracker.process(Frame(image, frame, frame * FRAME_NS, 4000, 2.0))
    assert windows[10] == 5  # the reference and the four bracelets, where they should be
    assert all(windows.get(f, 0) <= 1 for f in (11, 12, 13))  # the reference's alone: it keeps its window
    assert all(s.valid for s in record.limbs.values())  # and once back, they are found again


def test_without_re_finding_windows_are_a_fraction_of_the_frame():
    renderer, markers = scene(seed=1)
    tracker = Tracker(markers, "DICT_4X4_50", CAL, TrackerOptions(refind=False))
    areas = []
    find = tracker.planner.search.find

    def spy(gray, windows, acquire, whole=False, **kw):
        areas.append(sum(w.area for w in merge_windows(windows)))
        return find(gray, windows, acquire, whole, **kw)

    tracker.planner.search.find = spy
    for i in range(20):
        image, _ = renderer.render(i / 40, 4000, 2.0, t_ns=i * FRAME_NS)
        tracker.process(Frame(image, i, i * FRAME_NS, 4000, 2.0))
    assert len(areas) == 20
    assert np.median(areas[5:]) < 0.35 * CAL.size[0] * CAL.size[1]


def test_windows_find_what_the_full_search_finds_as_accurately():
    renderer, markers = scene(seed=0, background="cluttered")
    trackers = {s: Tracker(markers, "DICT_4X4_50", CAL, TrackerOptions(search=s)) for s in ("predict", "full")}
    err = {s: [] for s in trackers}
    valid = {s: 0 for s in trackers}
    for i in range(40):
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=i * FRAME_NS)
        for s, tracker in trackers.items():
            for name, limb in tracker.process(Frame(image, i, i * FRAME_NS, 4000, 2.0)).limbs.items():
                if limb.valid:
                    valid[s] += 1
                    err[s].append(np.linalg.norm(np.array(limb.pos_mm) - truth.limbs_ref_mm[name]))
    assert valid["predict"] >= valid["full"] - 2
    assert np.mean(err["predict"]) < np.mean(err["full"]) + 0.5  # mm (measured 2.2 against 2.1)


def test_markers_are_found_again_within_three_frames_after_vanishing_for_a_second():
    renderer, markers = scene(seed=2)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    back = None
    for i in range(100):
        t_ns = i * FRAME_NS
        hidden = 30 <= i < 70  # 1 s without a single marker
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=t_ns, draw_markers=not hidden)
        record = tracker.process(Frame(image, i, t_ns, 4000, 2.0))
        if hidden:
            assert not any(s.valid for s in record.limbs.values())
        elif i >= 70 and back is None:
            corners = renderer.true_corners(truth)
            seen = [n for n in record.limbs
                    if min(truth.face_view_deg[n].values()) < 60
                    and any(np.all(corners[f.id] >= 0) and np.all(corners[f.id] < CAL.size) for f in
                            next(m for m in markers.bracelets if m.name == n).faces)]
            if record.reference.valid and not record.reference.held and all(record.limbs[n].valid for n in seen):
                back = i - 70 + 1
    assert back is not None and back <= 3


def test_merging_keeps_windows_that_only_touch_apart():
    a = Window(0, 0, 100, 100, 30, 30)
    b = Window(90, 90, 200, 200, 30, 30)  # a corner in common: the union would be mostly empty
    c = Window(10, 10, 110, 110, 30, 40)  # nearly the same as a
    out = merge_windows([a, b, c])
    assert len(out) == 2
    assert Window(0, 0, 110, 110, 30, 40) in out


@pytest.fixture(scope="module")
def small_face():
    import cv2
    from movitd.sim.render import Optics, Sensor, render_single_marker
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.geometry import Pose
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.0]))[0] @ np.diag([1.0, -1.0, -1.0])
    img = render_single_marker(CAL, "DICT_4X4_50", 3, 20.0, Pose(R, np.array([30.0, -20.0, 500.0])),
                               optics=Optics(CAL), sensor=Sensor(CAL.size, 0, 1.0))
    return img, MarkerDetector("DICT_4X4_50", {3, 4}, CAL)


@pytest.mark.parametrize("shift_px", [0.0, 2.5, 5.0])
def test_a_face_is_re_found_from_predicted_corners_up_to_half_a_cell_off(small_face, shift_px):
    img, det = small_face  # 50 px across, q = 8.4 px
    predicted = img.corners_px + np.array([0.8, -0.6]) * shift_px
    found = det.track(img.image, predicted[None], [3])
    assert len(found) == 1 and found[0].id == 3
    assert np.linalg.norm(found[0].image - img.corners_px, axis=1).max() < 0.15


def test_re_finding_checks_the_code_under_the_corners(small_face):
    img, det = small_face
    assert det.track(img.image, img.corners_px[None], [4]) == []  # another id's code
    assert det.track(img.image, np.roll(img.corners_px, 1, axis=0)[None], [3]) == []  # turned a quarter


def test_tracking_with_re_finding_stays_as_accurate():
    renderer, markers = scene(seed=0)
    trackers = {r: Tracker(markers, "DICT_4X4_50", CAL, TrackerOptions(refind=r)) for r in (True, False)}
    err = {r: [] for r in trackers}
    for i in range(30):
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=i * FRAME_NS)
        for r, tracker in trackers.items():
            for name, limb in tracker.process(Frame(image, i, i * FRAME_NS, 4000, 2.0)).limbs.items():
                if limb.valid:
                    err[r].append(np.linalg.norm(np.array(limb.pos_mm) - truth.limbs_ref_mm[name]))
    assert len(err[True]) >= len(err[False]) - 2
    assert np.mean(err[True]) < np.mean(err[False]) + 0.3


def test_far_small_faces_are_acquired_at_full_resolution():
    # dim-fast-small: the camera 1000 mm away, 18-25 px faces that a halved frame loses
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from bench_tracking import visible_objects

    cfg = config.parse("""\
camera: {backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 2500, gain: 8,
         synthetic: {seed: 0, scenario: dim-fast-small}}
markers:
  reference: {id: 0, size_mm: 60}
""")
    renderer, markers = Renderer(cfg, CAL), marker_set(cfg.markers)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    missed = eligible = 0
    sweep = len(tracker.planner.search.tiles)  # a limb the first, whole-frame search missed is found within one sweep
    for i in range(sweep + 6):
        image, truth = renderer.render(i / 40, 2500, 8.0, t_ns=i * FRAME_NS)
        record = tracker.process(Frame(image, i, i * FRAME_NS, 2500, 8.0))
        seen = visible_objects(renderer, markers, truth, CAL.size)
        if i > sweep:
            for name, limb in record.limbs.items():
                eligible += seen[name] and seen["reference"]
                missed += seen[name] and seen["reference"] and not limb.valid
    assert tracker.planner.search.smallest_face_px < 36  # so the acquisition ran undecimated
    assert eligible > 10 and missed == 0


def test_decimation_takes_whole_cells_only():
    import cv2
    from movitd.vision.search import decimated
    crop = np.random.default_rng(0).integers(0, 256, (405, 1297), dtype=np.uint8)  # odd: a partial cell each way
    out = decimated(crop, 2)
    assert out.shape == (202, 648)
    assert np.array_equal(out, cv2.resize(crop[:404, :1296], (648, 202), interpolation=cv2.INTER_AREA))
    assert int(out[0, 0]) == (int(crop[0, 0]) + int(crop[0, 1]) + int(crop[1, 0]) + int(crop[1, 1]) + 2) // 4


def test_decimation_by_four_is_a_four_by_four_box_in_two_halvings():
    from movitd.vision.search import decimated, power_of_two
    crop = np.random.default_rng(1).integers(0, 256, (403, 1298), dtype=np.uint8)
    out = decimated(crop, 4)
    assert out.shape == (100, 324)
    box = crop[:400, :1296].reshape(100, 4, 324, 4).mean(axis=(1, 3))
    assert np.abs(out - box).max() <= 1.0  # two roundings
    with pytest.raises(ValueError):
        decimated(crop, 3)  # by 3 INTER_AREA has no fast path: the callers round down (power_of_two)
    assert [power_of_two(d) for d in (0.4, 1, 1.9, 2, 3.7, 4, 7, 8.5)] == [1, 1, 1, 2, 2, 4, 4, 8]


def test_the_tracker_keeps_the_last_frames_detections_and_reference_pose_for_the_live_view():
    renderer, markers = scene(seed=0)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    assert tracker.last_detections == [] and tracker.last_reference_pose is None
    for i in range(5):
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=i * FRAME_NS)
        record = tracker.process(Frame(image, i, i * FRAME_NS, 4000, 2.0))
    assert {d.id for d in tracker.last_detections} >= {0}
    assert record.reference.valid and tracker.last_reference_pose is not None
    assert np.linalg.norm(tracker.last_reference_pose.t - truth.reference.t) < 10.0  # mm, camera frame
    tracker.reset()
    assert tracker.last_detections == [] and tracker.last_reference_pose is None


@pytest.mark.parametrize("reference", ["{ids: [0, 21], size_mm: 40, layout: tent, fold_deg: 110}",
                                       "{ids: [0, 21], size_mm: 40, layout: board}"])
def test_a_reference_body_is_tracked_by_re_finding_its_faces(reference):
    # a reference of several faces is no bracelet: its faces turning into view are looked for every frame
    cfg = config.parse(SCENE.format(seed=0, background="cluttered").replace("{id: 0, size_mm: 60}", reference))
    renderer, markers = Renderer(cfg, CAL), marker_set(cfg.markers)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    valid = 0
    for i in range(15):
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=i * FRAME_NS)
        record = tracker.process(Frame(image, i, i * FRAME_NS, 4000, 2.0))
        for name, limb in record.limbs.items():
            if limb.valid:
                valid += 1
                assert np.linalg.norm(np.array(limb.pos_mm) - truth.limbs_ref_mm[name]) < 12.0
    assert record.reference.valid and valid >= 30


def test_a_window_wholly_outside_the_frame_is_none():
    from movitd.vision.search import corners_window
    face = np.array([[[700.0, 100.0], [760.0, 100.0], [760.0, 160.0], [700.0, 160.0]]])
    assert corners_window(face, 0.75, (640, 480)) is None
    assert corners_window(np.full((1, 4, 2), np.nan), 0.75, (640, 480)) is None
    assert corners_window(face - [200.0, 0.0], 0.75, (640, 480)) is not None


def test_a_repeated_timestamp_does_not_stop_tracking():
    # a camera that stamps two frames alike (or a replay): the corner history must not divide by zero
    renderer, markers = scene(seed=1)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    stamps = [0, 1, 2, 2, 3, 4, 5]
    valid = 0
    for seq, k in enumerate(stamps):
        image, _ = renderer.render(k / 40, 4000, 2.0, t_ns=k * FRAME_NS)
        record = tracker.process(Frame(image, seq, k * FRAME_NS, 4000, 2.0))
        valid += sum(limb.valid for limb in record.limbs.values())
    assert valid >= 20


def test_no_window_is_searched_for_a_face_predicted_partly_outside_the_frame(monkeypatch):
    # the whole view pans left, 12 px a frame: faces cross the left border one after another.
    # ArUco cannot find a face that is not wholly inside, so no window is spent around one
    # (on the bench scene whose wrists leave the frame a third of the windows were such)
    import movitd.vision.planner as planner
    renderer, markers = scene(seed=1)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    w, h = CAL.size
    partly_outside = lambda quads: bool(((quads < 0) | (quads > (w - 1, h - 1))).any())
    # more than a grid cell (a sixth of the black square) outside: no edge of it is left to re-find
    side = lambda q: float(np.linalg.norm(q - np.roll(q, 1, axis=0), axis=1).max())
    beyond = lambda q: max(-q.min(axis=0).min(), (q.max(axis=0) - (w - 1, h - 1)).max()) > side(q) / 6
    windowed, predicted_out, predicted_beyond = [], 0, 0
    # every window around predicted corners is made by points_window (the faces' own, and corners_window's)
    import movitd.vision.search as search
    points_window = search.points_window
    spy_window = lambda pts, *a: (windowed.append(partly_outside(np.array(pts))), points_window(pts, *a))[1]
    monkeypatch.setattr(planner, "points_window", spy_window)
    monkeypatch.setattr(search, "points_window", spy_window)
    track = tracker.detector.track

    def spy(gray, predicted, ids, *a):
        nonlocal predicted_out, predicted_beyond
        predicted_out += sum(partly_outside(q) for q in predicted)
        predicted_beyond += sum(beyond(q) for q in predicted)
        return track(gray, predicted, ids, *a)

    tracker.detector.track = spy
    image, _ = renderer.render(0.0, 4000, 2.0, t_ns=0)
    for i in range(40):
        shifted = np.full_like(image, 128)
        shifted[:, :w - 12 * i] = image[:, 12 * i:]
        tracker.process(Frame(shifted, i, i * FRAME_NS, 4000, 2.0))
    assert predicted_out >= 5  # faces were predicted across the border and re-found while they may be
    assert predicted_beyond == 0  # but not once they are past it
    assert not any(windowed)


def test_a_window_cut_to_a_sliver_by_the_frame_edge_finds_nothing_and_loses_no_frame():
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search, Window
    gray = np.random.default_rng(2).integers(0, 256, (972, 1296), dtype=np.uint8)
    search = Search(MarkerDetector("DICT_4X4_50", {0, 1}, CAL), CAL.size)
    # big faces expected (decimated by 4), the window one row tall: an empty crop once decimated
    assert search.find(gray, [Window(100, 971, 700, 972, 200.0, 200.0)], acquire=False) == []
    assert search.find(gray, [Window(1295, 0, 1296, 600, 30.0, 30.0)], acquire=False) == []


def _bracelet_outline_and_lens():
    from movitd.vision import edges, search
    from movitd.vision.geometry import bracelet_model
    if edges.compiled is None:
        pytest.skip("the compiled kernel (vision/kernels/) is not built here")
    outline = search.Outline.of(bracelet_model("w", (1, 2, 3, 4, 5), 32))
    return outline, edges.LensMap(CAL.camera_matrix, CAL.dist_coeffs, CAL.size)


def _random_poses(seed: int, count: int, x_mm: float, y_mm: float):
    """count random (R, t): any rotation, 300-700 mm away, within x_mm, y_mm of the optical axis."""
    import cv2
    rng = np.random.default_rng(seed)
    for _ in range(count):
        R = cv2.Rodrigues(rng.normal(size=3))[0]
        yield R, np.array([rng.uniform(-x_mm, x_mm), rng.uniform(-y_mm, y_mm), rng.uniform(300, 700)])


def _kernel_and_numpy(monkeypatch, fn, *args):
    """fn(*args) with the kernel, and without it."""
    from movitd.vision import search
    out = fn(*args)
    with monkeypatch.context() as m:
        m.setattr(search, "compiled", None)
        return out, fn(*args)


def test_the_kernels_facing_faces_are_numpys_within_the_lens_tables_accuracy(monkeypatch):
    from movitd.vision import search
    outline, lens = _bracelet_outline_and_lens()
    shown = 0
    for R, t in _random_poses(5, 200, 250, 180):
        (ids, uv), (ids_np, uv_np) = _kernel_and_numpy(monkeypatch, search.facing_faces, outline, R, t,
                                                       CAL.camera_matrix, CAL.dist_coeffs, 70.0, lens)
        assert ids == ids_np
        inside = ((uv_np >= 0) & (uv_np < CAL.size)).all(axis=(1, 2))
        assert np.abs(uv - uv_np)[inside].max(initial=0.0) < 0.005
        shown += len(ids)
    assert shown > 200


def test_the_kernels_object_window_is_numpys(monkeypatch):
    from movitd.vision import search
    outline, lens = _bracelet_outline_and_lens()
    windows = 0
    for R, t in _random_poses(6, 300, 150, 120):  # near enough the view that most have a window
        w, w_np = _kernel_and_numpy(monkeypatch, search.object_window, outline, R, t, CAL.camera_matrix,
                                    CAL.dist_coeffs, 10.0, CAL.size, lens)
        assert (w is None) == (w_np is None)
        if w is not None:
            windows += 1
            assert max(abs(w.x0 - w_np.x0), abs(w.y0 - w_np.y0), abs(w.x1 - w_np.x1), abs(w.y1 - w_np.y1)) <= 1
            assert (w.face_min_px, w.face_max_px) == pytest.approx((w_np.face_min_px, w_np.face_max_px))
    assert windows > 150


def test_a_configured_decimation_of_three_is_taken_as_two():
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    gray = np.random.default_rng(4).integers(0, 256, (972, 1296), dtype=np.uint8)
    search = Search(MarkerDetector("DICT_4X4_50", {0, 1}, CAL), CAL.size, decimate=3)
    search.smallest_face_px = 200.0  # faces large enough for any decimation: the configured one
    _, ids, found_at = search._acquire(gray, whole=False)
    assert found_at == 2.0 and ids == []


def test_with_no_face_seen_yet_the_acquisition_runs_at_full_size_with_arucos_own_thresholds():
    # halved, the ChArUco photos' 20 mm markers were 5 of the 17 OpenCV's default detector finds
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    detector = MarkerDetector("DICT_4X4_50", {0, 1}, CAL)
    search = Search(detector, CAL.size)
    asked = []
    detector.quads = lambda crop, perimeter, thresholds="tuned": asked.append((crop.shape, thresholds)) or (
        np.zeros((0, 4, 2)), [])
    gray = np.full((CAL.size[1], CAL.size[0]), 200, np.uint8)
    _, _, found_at = search._acquire(gray, whole=True)
    assert found_at == 1.0 and asked == [((CAL.size[1], CAL.size[0]), "stock")]


def test_a_whole_frame_that_keeps_finding_nothing_halved_takes_turns_at_full_size():
    # touching or tightly spaced markers merge when halved: a fruitless halved whole frame (the reference
    # lost) is followed by one at full size; the tiles inline stay halved (their cost lasts while a limb hides)
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    detector = MarkerDetector("DICT_4X4_50", {0, 1}, CAL)
    search = Search(detector, CAL.size)
    search.smallest_face_px = 60.0
    asked = []
    detector.quads = lambda crop, perimeter, thresholds="tuned": asked.append(thresholds) or (np.zeros((0, 4, 2)), [])
    gray = np.full((CAL.size[1], CAL.size[0]), 200, np.uint8)
    assert [search._acquire(gray, whole=True)[2] for _ in range(4)] == [2.0, 1.0, 2.0, 1.0]
    assert asked == ["window", "stock", "window", "stock"]
    sweep = len(search.tiles)
    assert [search._acquire(gray, whole=False)[2] for _ in range(2 * sweep)] == [2.0] * 2 * sweep


def test_an_object_lost_at_the_border_is_looked_for_on_the_border_alone_for_a_while():
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import BORDER_DEPTH_FACES, BORDER_SEARCH_FRAMES, Search
    w, h = CAL.size
    face = 50.0
    search = Search(MarkerDetector("DICT_4X4_50", {0, 1}, CAL), CAL.size)
    search.focus(w - 20.0, 15.0, face)  # a wrist that left the view at the top-right corner
    assert search.on_border
    pieces = list(search._border.pieces)
    frames = [search.next_boxes() for _ in range(BORDER_SEARCH_FRAMES)]
    exit_box = frames[0][0]
    assert exit_box[0] <= w - 20 < exit_box[2] and exit_box[1] <= 15 < exit_box[3]
    assert all(boxes[0] == exit_box for boxes in frames)  # every frame: where it left
    assert [len(boxes) for boxes in frames] == [2, 1] * (BORDER_SEARCH_FRAMES // 2)  # every other: a piece too
    depth = BORDER_DEPTH_FACES * face
    tile = (search.tiles[0][2] - search.tiles[0][0]) * (search.tiles[0][3] - search.tiles[0][1])
    for boxes in frames:
        for x0, y0, x1, y1 in boxes:
            assert y1 <= depth or y0 >= h - depth or x1 <= depth or x0 >= w - depth or (x0, y0, x1, y1) == exit_box
            assert (x1 - x0) * (y1 - y0) < 0.6 * tile
    assert [boxes[1] for boxes in frames[0::2]] == pieces[:len(frames[0::2])]  # the pieces in turn
    # the pieces cover the border's band, so that a face coming back anywhere is wholly in one of them
    rng = np.random.default_rng(0)
    for _ in range(500):
        edge = rng.integers(4)
        a = rng.uniform(0, (w if edge < 2 else h) - face)
        b = rng.uniform(0, depth - face)
        fx, fy = {0: (a, b), 1: (a, h - face - b), 2: (b, a), 3: (w - face - b, a)}[edge]
        assert any(x0 <= fx and fx + face <= x1 and y0 <= fy and fy + face <= y1 for x0, y0, x1, y1 in pieces)
    # then the sweep again, the exit's tile first
    assert not search.on_border and search.next_boxes() == [search.tiles[search.focus_tile]]


def test_the_borders_piece_waits_for_a_frame_with_time_to_spare():
    # a frame with a window, an object just given up, or a face found in the exit's box already has
    # its extra work: the band's piece due is searched next frame, none skipped
    import cv2
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    w, h = CAL.size
    detector = MarkerDetector("DICT_4X4_50", {0, 1}, CAL)
    search = Search(detector, CAL.size)
    search.focus(w - 20.0, 15.0, 50.0)
    pieces = list(search._border.pieces)
    assert search.next_boxes(spare=False) == [search._border.exit_box]
    assert search.next_boxes()[1:] == [pieces[0]]  # the piece that was due
    assert len(search.next_boxes()) == 1 and search.next_boxes()[1:] == [pieces[1]]
    # the exit's box finds a face: the piece due is left for the next frame
    gray = np.full((h, w), 220, np.uint8)
    face = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 1, 60)
    gray[20:80, w - 90:w - 30] = face
    searched = []
    quads = detector.quads
    detector.quads = lambda crop, *a: searched.append(crop.shape) or quads(crop, *a)
    search.next_boxes()  # (the exit's box alone)
    assert search._acquire(gray, whole=False)[1] == [1] and len(searched) == 1
    gray[:] = 220
    searched.clear()
    assert search._acquire(gray, whole=False)[1] == [] and len(searched) == 2  # the exit's box and pieces[2]
    assert search.next_boxes()[1:] == []
    assert search.next_boxes()[1:] == [pieces[3]]
    # a face tracked already (another limb's, the reference's) in the exit's box postpones nothing
    gray[20:80, w - 90:w - 30] = face
    search.next_boxes()
    searched.clear()
    assert search._acquire(gray, whole=False, known={1})[1] == [1] and len(searched) == 2
    assert search.next_boxes()[1:] == []


def test_the_border_looks_for_faces_of_about_the_size_of_those_that_left():
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    detector = MarkerDetector("DICT_4X4_50", {0, 1}, CAL)
    search = Search(detector, CAL.size)
    asked = []
    detector.quads = lambda crop, perimeter, *a: asked.append(perimeter) or (np.zeros((0, 4, 2)), [])
    gray = np.full((CAL.size[1], CAL.size[0]), 200, np.uint8)
    search.smallest_face_px = 50.0
    search.focus(CAL.size[0] - 20.0, 15.0, 50.0)  # 50 px faces left at the top-right corner
    search._acquire(gray, whole=False)
    assert asked and all(p == (50.0, 200.0) for p in asked)  # halved: 25 px faces, perimeters 50-200 px
    search.focus(600.0, 480.0, 50.0)  # lost inside: the sweep looks for any face
    asked.clear()
    search._acquire(gray, whole=False)
    assert asked[0][0] < 30 and asked[0][1] > 300


def test_an_object_lost_inside_the_frame_is_looked_for_by_the_sweep():
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    search = Search(MarkerDetector("DICT_4X4_50", {0, 1}, CAL), CAL.size)
    search.focus(600.0, 480.0, 50.0)  # under the body, say
    assert not search.on_border
    assert all(len(boxes) == 1 and boxes[0] in search.tiles for boxes in (search.next_boxes() for _ in range(30)))


def test_a_wrist_that_swings_out_of_view_is_searched_for_on_the_border_and_found_when_back():
    # the bench's scene (bench/bench_speed.py): the camera close enough that the wrists swing out of view
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from bench_tracking import visible_objects

    renderer, markers = bench_scene()
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    boxes = []
    next_boxes = tracker.planner.search.next_boxes

    def spy(whole=False, spare=True):
        boxes.append((frame, tracker.planner.search.on_border, whole))
        return next_boxes(whole, spare)

    tracker.planner.search.next_boxes = spy
    out = back = None
    for frame in range(24):
        image, truth = renderer.render(frame / 40, 2500, 6.0, t_ns=frame * FRAME_NS)
        record = tracker.process(Frame(image, frame, frame * FRAME_NS, 2500, 6.0))
        in_view = visible_objects(renderer, markers, truth, CAL.size)["left_wrist"]
        if out is None and "left_wrist" in tracker.planner.pursuit.lost:
            out = frame
        if out is not None and back is None and in_view:
            back = frame
        if back is not None and record.limbs["left_wrist"].valid:
            break
    assert out is not None and back is not None, "the left wrist leaves the view and comes back in this scene"
    assert frame - back <= 1  # found again the frame it is back, or the next
    searched = [b for b in boxes if out <= b[0] < frame]
    assert len(searched) >= 8 and all(on_border for _, on_border, _ in searched)


def test_a_face_the_frames_border_cuts_is_not_mended():
    # ArUco takes a face the border cuts; its edges cannot be measured across there, and mending its
    # corners cost 1-2 ms a face on the bench scene for nothing better: one that fails the corner
    # checks is dropped at once (one that passes them is kept: the real video's reference needs them)
    from movitd.vision.detect import MarkerDetector
    detector = MarkerDetector("DICT_4X4_50", {0, 1}, CAL)
    gray = np.full((972, 1296), 200, np.uint8)
    gray[100:160, 0:60] = gray[100:160, 300:360] = 30  # two black squares, one cut by the border
    quads = np.array([[[0.0, 100.0], [59.5, 100.0], [59.5, 159.5], [0.0, 159.5]]])
    quads = np.concatenate([quads, quads + [300.0, 0.0]])
    assert len(detector.refine(gray, quads, [1, 0], np.array([2.0, 2.0]))) == 2  # both pass the checks
    detector.square_fits_px = lambda q: np.full(len(q), 99.0)  # now neither is a square's view
    mended = []
    detector._mend = lambda g, fit, i, *a: mended.append(i)
    assert detector.refine(gray, quads, [1, 0], np.array([2.0, 2.0])) == []
    assert mended == [1]  # the face inside the frame alone


def test_the_acquisition_leaves_a_face_the_border_cuts_until_it_is_wholly_in_view():
    # a wrist's face on its way out or in: refining it cost 0.3-1 ms for corners its edges cannot give
    import cv2
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    aruco = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    gray = np.full((972, 1296), 220, np.uint8)
    gray[20:80, 0:60] = cv2.aruco.generateImageMarker(aruco, 1, 60)  # its white border beyond the frame
    detector = MarkerDetector("DICT_4X4_50", {0, 1}, CAL)
    search = Search(detector, CAL.size)
    search.focus(10.0, 50.0, 60.0)  # a wrist that left there
    assert detector.quads(gray)[1] == [1]  # ArUco sees it
    assert search._acquire(gray, whole=False)[1] == []  # the acquisition waits
    assert search._acquire(gray, whole=True)[1] == [1]  # the whole-frame search (the reference lost) does not
    gray[:] = 220
    gray[20:80, 8:68] = cv2.aruco.generateImageMarker(aruco, 1, 60)  # wholly in view, white border and all
    assert search._acquire(gray, whole=False)[1] == [1]


def test_a_limbs_window_is_searched_halved_as_the_acquisition_is():
    # a bracelet's crisp faces are found halved (at a third of the cost, full-size 0.33-0.46 ms a
    # window on the bench scene); a reference's soft ones are not (the real video's 23 px faces)
    import cv2
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search
    gray = np.full((972, 1296), 220, np.uint8)
    gray[400:454, 600:654] = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 1, 54)
    search = Search(MarkerDetector("DICT_4X4_50", {0, 1}, CAL), CAL.size)
    limb = Window(540, 340, 714, 514, 50.0, 56.0, limb=True)
    _, ids, found_at = search._in_window(gray, limb)
    assert ids == [1] and found_at == 2.0
    _, ids, found_at = search._in_window(gray, Window(540, 340, 714, 514, 50.0, 56.0))
    assert ids == [1] and found_at == 1.0
    assert not limb.union(Window(0, 0, 10, 10, 50.0, 56.0)).limb  # merged with a reference's window: not a limb's


def test_a_wrist_back_in_view_is_re_found_the_next_frame_where_its_face_moved(monkeypatch):
    # the bench's scene again: the left wrist comes back in at frame 17, its face moving 1-2 grid cells
    # a frame. Seen once, its object with no velocity yet, the face is followed by its appearance
    # (vision/appearance.py) and re-found from there: no window search for it
    renderer, markers = bench_scene()
    wrist = {f.id for f in next(m for m in markers.objects if m.name == "left_wrist").faces}

    def refound_after_return(follow: bool) -> bool:
        tracker = Tracker(markers, "DICT_4X4_50", CAL)
        if not follow:
            monkeypatch.setattr(tracker.planner._appearances, "moved", lambda *a: None)
        direct = []
        track = tracker.detector.track
        tracker.detector.track = lambda g, p, ids: direct.append(track(g, p, ids)) or direct[-1]
        back, lost_at = None, set()
        for frame in range(30):
            image, _ = renderer.render(frame / 40, 2500, 6.0, t_ns=frame * FRAME_NS)
            direct.clear()
            record = tracker.process(Frame(image, frame, frame * FRAME_NS, 2500, 6.0))
            if back is not None:
                # the first track() of a frame is the re-find of last frame's faces
                return bool(direct) and any(d.id in wrist for d in direct[0]) and record.limbs["left_wrist"].valid
            if frame > 5 and "left_wrist" not in tracker.planner.pursuit.lost and frame - 1 in lost_at:
                back = frame
            if "left_wrist" in tracker.planner.pursuit.lost:
                lost_at.add(frame)
        raise AssertionError("the left wrist leaves the view and comes back in this scene")

    assert refound_after_return(follow=True)
    assert not refound_after_return(follow=False)  # left where it was, the re-find misses it


def test_each_frames_search_plan_says_what_it_searched():
    # the limb-hidden scene: the left wrist's bracelet under the body from 0.25 s (frame 10)
    cfg = config.parse("camera: {backend: synthetic, mode: [1296, 972], exposure_us: 2500, gain: 6,\n"
                       "         synthetic: {seed: 0, scenario: limb-hidden}}\n"
                       "markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}}\n")
    markers = marker_set(cfg.markers)
    renderer = Renderer(cfg, CAL)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    plans, valid = [], []
    for i in range(90):
        image, _ = renderer.render(i / 40, 2500, 6.0, t_ns=i * FRAME_NS)
        valid.append(tracker.process(Frame(image, i, i * FRAME_NS, 2500, 6.0)).limbs["left_wrist"].valid)
        plans.append(tracker.planner.last_plan)
    # nothing tracked yet: the whole frame at full size
    assert plans[0].acquisition.kind == "whole" and plans[0].acquisition.decimation == 1 and not plans[0].refind
    # all tracked: every visible face re-found, nothing acquired
    assert all(p.acquisition.kind == "none" and p.refind and set(p.confirmed) <= set(p.refind) for p in plans[3:9])
    # the wrist hidden inside the view: one halved tile a frame, every other one where it went; a
    # frame with face windows to search passes over every other plain tile
    hidden = plans[14:40]
    assert all(p.acquisition.kind == "tiles" and len(p.acquisition.boxes) == 1 and p.acquisition.decimation == 2
               or p.acquisition.kind == "none" and p.face_windows for p in hidden)
    assert any(p.acquisition.kind == "none" for p in hidden)  # such frames are in the scene
    boxes = [p.acquisition.boxes for p in hidden if p.acquisition.kind == "tiles"]
    focus = max(boxes, key=boxes.count)
    assert sum(p.acquisition.boxes == focus for p in hidden) >= len(hidden) // 2
    # and none of the wrist's faces is predicted for the re-find while it is lost
    wrist = {f.id for m in markers.bracelets if m.name == "left_wrist" for f in m.faces}
    assert not any(wrist & set(p.refind) for p in hidden)
    # the right ankle back (2.0 s, frame 80), only the wrist away, for over LOST_SLOW_S: the wrist's own
    # tile still every other frame, and every other plain tile rests
    later = plans[82:90]
    assert all(focus in (a.acquisition.boxes, b.acquisition.boxes) for a, b in zip(later, later[1:]))
    assert [p.acquisition.kind for p in later].count("none") == 2
    assert not any(valid[20:90])


def test_faces_found_in_their_own_windows_are_reported_but_left_out_of_the_bracelets_fit():
    renderer, markers = scene(seed=1, background="cluttered")
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    owner = markers.owner()
    left_out = 0
    for frame in range(60):
        image, _ = renderer.render(frame / 40, 4000, 2.0, t_ns=frame * FRAME_NS)
        record = tracker.process(Frame(image, frame, frame * FRAME_NS, 4000, 2.0))
        plan = tracker.planner.last_plan
        for d in tracker.last_detections:
            name = owner[d.id][0].name
            if not plan.face_windows or d.id in plan.confirmed or name not in record.limbs:
                continue
            held_by = set(plan.confirmed) & set(record.limbs[name].faces)
            if held_by:  # found in a face window beside faces the re-find confirmed
                assert d.id not in record.limbs[name].faces
                left_out += 1
    assert left_out > 0  # the scene has such faces: the check above ran
