"""The rolling shutter's skew taken out of every face's corners (vision/shutter.py)."""

import numpy as np
import pytest

from movitd import config
from movitd.camera import row_time_s
from movitd.vision.detect import Detection
from movitd.vision.shutter import RollingShutter

ROWS = 972
ROW_TIME = 23.2e-6  # the OV5647 at 1296x972
FRAME_NS = 25_000_000
SQUARE = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 50.0], [0.0, 50.0]])


def seen(corners_at, t_ns: int, row_time: float = ROW_TIME) -> np.ndarray:
    """The corners a rolling shutter records of a face whose corners are corners_at(t) (t in s, 0 at
    the middle row's instant of the frame at t_ns): each corner as at its own row's time."""
    t_mid = t_ns * 1e-9
    out = corners_at(t_mid)
    for _ in range(20):  # the row a corner is seen on depends on where it is then: iterate to the fixed point
        out = np.array([corners_at(t_mid + (y - 0.5 * (ROWS - 1)) * row_time)[i] for i, y in enumerate(out[:, 1])])
    return out


def detection(marker_id: int, corners: np.ndarray) -> Detection:
    return Detection(marker_id, corners, corners.copy())  # an ideal lens: image and ideal alike


def test_a_face_sliding_sideways_is_carried_back_to_the_middle_rows_instant():
    # 2000 px/s to the right (a limb at 1.3 m/s, 600 mm away), low in the frame: its bottom corners are
    # seen ~9 ms after the middle row, 18 px further on, and the square is sheared by 1.2 px
    def at(t):
        return SQUARE + [300.0 + 2000.0 * t, 800.0]

    shutter = RollingShutter(ROW_TIME, ROWS)
    for k in range(3):
        raw = seen(at, k * FRAME_NS)
        out = shutter.correct([detection(7, raw)], k * FRAME_NS)[0]
    truth = at(2 * FRAME_NS * 1e-9)
    assert np.abs(raw - truth).max() > 15.0  # what the frame shows
    np.testing.assert_allclose(out.ideal, truth, atol=1e-9)  # sideways: exact
    np.testing.assert_array_equal(out.image, raw)  # the image corners stay as measured (the next prediction's)


def test_a_face_moving_down_the_frame_is_carried_back_too():
    # moving along the readout, a corner is seen on a later row than the frame before by more than
    # its frame interval's motion: the velocity is over the time between the two rows' exposures
    def at(t):
        return SQUARE + [640.0 + 300.0 * t, 600.0 + 900.0 * t]

    shutter = RollingShutter(ROW_TIME, ROWS)
    for k in range(2):
        raw = seen(at, k * FRAME_NS)
        out = shutter.correct([detection(3, raw)], k * FRAME_NS)[0]
    truth = at(FRAME_NS * 1e-9)
    assert np.abs(raw - truth).max() > 2.0
    np.testing.assert_allclose(out.ideal, truth, atol=1e-6)


def test_faces_seen_for_the_first_time_or_through_a_global_shutter_are_taken_as_they_are():
    def at(t):
        return SQUARE + [300.0 + 2000.0 * t, 800.0]

    first = RollingShutter(ROW_TIME, ROWS)
    d = detection(7, seen(at, 0))
    assert first.correct([d], 0)[0] is d
    # another face in the second frame: no velocity for it yet
    other = detection(8, SQUARE + 100.0)
    assert first.correct([detection(7, seen(at, FRAME_NS)), other], FRAME_NS)[1] is other
    # a gap (a lost frame stretch): the old corners say nothing of this frame's motion
    late = detection(7, seen(at, 10 * FRAME_NS))
    assert first.correct([late], 10 * FRAME_NS)[0] is late
    glob = RollingShutter(0.0, ROWS)
    for k in range(3):
        d = detection(7, at(k * FRAME_NS * 1e-9))
        assert glob.correct([d], k * FRAME_NS)[0] is d


WEBCAM_NS = 33_333_333  # a 30 fps webcam, its readout not known


def through_a_webcam(at, frames) -> tuple[np.ndarray, Detection]:
    """The last of `frames` (indices at 30 fps) as a webcam whose rows read out over the frame interval
    records a face at at(t), and as the shutter corrects it, not told the row time."""
    shutter = RollingShutter(None, ROWS)
    for k in frames:
        raw = seen(at, k * WEBCAM_NS, WEBCAM_NS * 1e-9 / ROWS)
        out = shutter.correct([detection(1, raw)], k * WEBCAM_NS)[0]
    return raw, out


def test_an_unknown_row_time_is_the_frame_interval_over_the_rows():
    # a webcam or a recording of one (camera.row_time_s None): the rows taken to read out over the
    # whole interval between frames, as a streaming sensor nearly does
    def at(t):
        return SQUARE + [300.0 + 1500.0 * t, 700.0]

    _, out = through_a_webcam(at, range(2))
    np.testing.assert_allclose(out.ideal, at(WEBCAM_NS * 1e-9), atol=1e-9)


def test_each_camera_says_its_row_time():
    text = "markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}}\ncamera: {backend: %s}"
    assert row_time_s(config.parse(text % "synthetic")) == 0.0  # renders every row at one instant
    assert row_time_s(config.parse(text % "picamera2")) == pytest.approx(ROW_TIME, rel=0.01)  # 1296x972
    assert row_time_s(config.parse(text % "opencv")) is None


def test_a_face_turning_into_view_moves_with_its_bracelets_other_faces():
    # a bracelet's second face appears in the third frame: it has no motion of its own yet, and left
    # skewed beside its corrected neighbour it would bend the bracelet's fit by the skew
    def at(t, dx=0.0):
        return SQUARE + [300.0 + dx + 2000.0 * t, 800.0]

    shutter = RollingShutter(ROW_TIME, ROWS, {7: "left_wrist", 8: "left_wrist", 9: "right_wrist"})
    for k in range(2):
        shutter.correct([detection(7, seen(at, k * FRAME_NS))], k * FRAME_NS)
    t = 2 * FRAME_NS
    new = seen(lambda s: at(s, 60.0), t)
    other = detection(9, SQUARE + [600.0, 300.0])  # another object's face, new too: nothing to go by
    out = shutter.correct([detection(7, seen(at, t)), detection(8, new), other], t)
    np.testing.assert_allclose(out[1].ideal, at(t * 1e-9, 60.0), atol=1e-6)
    assert out[2] is other


def test_the_kernels_deskew_is_the_numpy_one():
    from movitd.vision import edges, shutter
    if edges.compiled is None:
        pytest.skip("the compiled kernel (vision/kernels/) is not built here")
    rng = np.random.default_rng(5)
    n, m1, m2 = 7, 5, 4
    now, ideal1, ideal2 = (rng.uniform(0, 1296, (k, 4, 2)) for k in (n, m1, m2))
    rows, rows1, rows2 = (rng.uniform(0, 972, (k, 4)) for k in (n, m1, m2))
    k1 = np.array([0, 1, -1, 2, 3, 4, 0], np.int64)  # a face not seen before, one seen twice before ...
    k2 = np.array([1, -1, -1, 3, 0, 2, -1], np.int64)
    args = (now, rows, ideal1, rows1, k1, 0.025, ideal2, rows2, k2, 0.05, 485.5, ROW_TIME)
    kernel, numpy = ((np.empty_like(now), np.empty((n, 2)), np.empty(n)), (np.empty_like(now), np.empty((n, 2)), np.empty(n)))
    edges.compiled.deskew(*args, *kernel)
    shutter._deskew(*args, *numpy)
    for a, b in zip(kernel, numpy):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(kernel[0][2], now[2])  # not seen before: as it is, with no velocity
    assert np.all(kernel[1][2] == 0.0) and kernel[2][2] == 1.0
    with pytest.raises(ValueError):
        edges.compiled.deskew(*args, np.empty((n, 4, 3)), np.empty((n, 2)), np.empty(n))


def test_without_the_kernel_the_corners_come_out_the_same(monkeypatch):
    from movitd.vision import shutter

    def at(t, dx=0.0):
        return SQUARE + [640.0 + dx + 300.0 * t, 600.0 + 900.0 * t]

    def run():
        rs = RollingShutter(ROW_TIME, ROWS, {1: "a", 2: "a"})
        outs = []
        for k in range(4):  # face 2 turns into view in the third frame
            t = k * FRAME_NS
            dets = [detection(1, seen(at, t))] + ([detection(2, seen(lambda s: at(s, 70.0), t))] if k >= 2 else [])
            outs.append([d.ideal for d in rs.correct(dets, t)])
        return outs

    kernel = run()
    monkeypatch.setattr(shutter, "compiled", None)
    for a, b in zip(kernel, run()):
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-9)


def test_a_dropped_frame_does_not_stretch_an_unknown_readout():
    # a frame the webcam dropped (two intervals between sightings) must not be taken for a readout
    # twice as long
    def at(t):
        return SQUARE + [300.0 + 1000.0 * t, 880.0]

    raw, out = through_a_webcam(at, (0, 1, 2, 4))  # frame 3 lost
    assert np.abs(raw - at(4 * WEBCAM_NS * 1e-9)).max() > 10.0
    np.testing.assert_allclose(out.ideal, at(4 * WEBCAM_NS * 1e-9), atol=1e-6)


def test_an_id_seen_twice_in_a_frame_is_not_followed():
    # two quads with one id (a full-frame search can return both): which was which is not known, so
    # neither is paired with the last frame's corners
    def at(t, x0):
        return SQUARE + [x0 + 1000.0 * t, 800.0]

    shutter = RollingShutter(ROW_TIME, ROWS)
    for k in range(3):
        t = k * FRAME_NS
        pair = [detection(4, seen(lambda s: at(s, 100.0), t)), detection(4, seen(lambda s: at(s, 500.0), t))]
        out = shutter.correct(pair, t)
        assert out[0] is pair[0] and out[1] is pair[1]


def test_a_still_face_keeps_its_corners_and_their_noise():
    # at the top of the frame the parabola extrapolates: carrying a still face's corners through it
    # would only add the earlier sightings' noise (x2)
    rng = np.random.default_rng(2)
    shutter = RollingShutter(ROW_TIME, ROWS)
    for k in range(4):
        corners = SQUARE + [400.0, 10.0] + rng.normal(0, 0.05, (4, 2))  # the edge fits' noise
        d = Detection(2, corners, corners.copy(), 0.05)
        assert shutter.correct([d], k * FRAME_NS)[0] is d


def test_a_stated_row_time_overrides_the_backends():
    # frames replayed from files (the images backend) were taken by some camera: its shutter is stated
    text = ("markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}}\n"
            "camera: {backend: images, path: /tmp, row_time_us: %s}")
    assert row_time_s(config.parse(text % "0")) == 0.0
    assert row_time_s(config.parse(text % "23.2")) == pytest.approx(ROW_TIME)
    with pytest.raises(config.ConfigError, match="row_time_us"):
        config.parse(text % "-1")


def test_faces_predicted_from_a_pose_are_looked_for_where_the_skew_puts_them():
    # the pose is of the middle row's instant; a face turning into view low in the frame is seen later,
    # further on by the object's image velocity (2000 px/s: 18 px at row 880); a slow object's faces
    # are looked for where they are predicted
    def at(t):
        return SQUARE + [300.0 + 2000.0 * t, 880.0]

    shutter = RollingShutter(ROW_TIME, ROWS, {7: "left_wrist", 8: "left_wrist"})
    for k in range(2):
        shutter.correct([detection(7, seen(at, k * FRAME_NS))], k * FRAME_NS)
    predicted = (SQUARE + [360.0, 880.0])[None]
    lag = (predicted[..., 1] - 0.5 * (ROWS - 1)) * ROW_TIME
    np.testing.assert_allclose(shutter.skew(predicted, "left_wrist")[..., 0], predicted[..., 0] + 2000.0 * lag, rtol=1e-6)
    assert shutter.skew(predicted, "right_wrist") is predicted  # nothing known of its motion
    slow = RollingShutter(ROW_TIME, ROWS, {7: "left_wrist"})
    for k in range(2):
        slow.correct([detection(7, seen(lambda t: SQUARE + [300.0 + 20.0 * t, 880.0], k * FRAME_NS))], k * FRAME_NS)
    assert slow.skew(predicted, "left_wrist") is predicted


def test_the_simulator_renders_the_skew_the_tracker_takes_out():
    # the same scene through the OV5647's rolling shutter and through a global one: each moving face is
    # found shifted by its image velocity times its row's time from the middle row's
    from movitd.calibration import nominal_ov5647
    from movitd.sim.render import Renderer
    from movitd.vision.detect import MarkerDetector
    from movitd.vision.geometry import marker_set

    cfg = config.parse("camera: {backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 2000, gain: 2.0,\n"
                       "         synthetic: {seed: 3, speed_mm_s: 600, background: clean, noise: 0.3}}\n"
                       "markers: {reference: {id: 0, size_mm: 60}}\n")
    cal = nominal_ov5647((1296, 972))
    rolling, glob = Renderer(cfg, cal, row_time_s=ROW_TIME), Renderer(cfg, cal)
    detector = MarkerDetector(cfg.markers.dictionary, set(marker_set(cfg.markers).owner()), cal)
    shifts, misses = [], []
    for i in range(0, 40, 4):
        t = i / 40
        seen_rs = {d.id: d.image for d in detector.detect(rolling.render(t, 2000, 2.0)[0])}
        seen_gs = {d.id: d.image for d in detector.detect(glob.render(t, 2000, 2.0)[0])}
        before, after = (rolling.true_corners(rolling.scene.truth(t + dt, 0)) for dt in (-1e-3, 1e-3))
        for k in (seen_rs.keys() & seen_gs.keys()) - {0}:
            expect = (after[k] - before[k]) / 2e-3 * ((seen_gs[k][:, 1:2] - 0.5 * (ROWS - 1)) * ROW_TIME)
            shifts.append(np.abs(expect).max())
            misses.append(np.abs(seen_rs[k] - seen_gs[k] - expect).max())
    assert len(shifts) > 40 and max(shifts) > 10.0  # measured 86 faces, up to 15.7 px (4.4 median)
    assert np.median(misses) < 0.15 * np.median(shifts) and max(misses) < 2.0  # measured 0.38 and 1.2 px
