"""The motion model: no lag at constant velocity, the speed it reports, the blur limit of eq 3.8."""

import math

import cv2
import numpy as np
import pytest

from movitd import config
from movitd.calibration import nominal_ov5647
from movitd.camera.base import Frame
from movitd.pipeline import Tracker, TrackerOptions
from movitd.sim.render import Renderer
from movitd.vision import motion
from movitd.vision.geometry import marker_set
from movitd.vision.motion import ConstantVelocity, Track, blur_speed_limit_mm_s

FRAME_NS = 25_000_000  # 40 fps


def test_constant_velocity_is_predicted_without_lag():
    f = ConstantVelocity()
    v = np.array([304.0, -120.0, 40.0])  # mm/s, the design speed and more
    x0 = np.array([10.0, 20.0, 400.0])
    for i in range(12):
        f.update(i * FRAME_NS, x0 + v * i * FRAME_NS * 1e-9)
    t_next = 12 * FRAME_NS
    truth = x0 + v * t_next * 1e-9
    assert np.linalg.norm(np.array(f.predict(t_next)) - truth) < 0.05  # mm; a 1-frame lag would be 8.4 mm
    assert f.speed_mm_s == pytest.approx(float(np.linalg.norm(v)), rel=0.01)


def test_speed_follows_a_crawling_hand_within_a_few_frames():
    f = ConstantVelocity()
    rng = np.random.default_rng(1)
    errors = []
    for i in range(200):
        t = i * FRAME_NS * 1e-9
        # 80 mm swing at 1.6 s per cycle: peak speed 314 mm/s; 0.3 mm measurement noise
        x = np.array([80.0 * math.sin(2 * math.pi * t / 1.6), 0.0, 450.0]) + rng.normal(0, 0.3, 3)
        f.update(i * FRAME_NS, x)
        true_speed = abs(80.0 * 2 * math.pi / 1.6 * math.cos(2 * math.pi * t / 1.6))
        if i > 20:
            errors.append(f.speed_mm_s - true_speed)
    assert abs(np.mean(errors)) < 10.0  # mm/s
    assert np.sqrt(np.mean(np.square(errors))) < 30.0


def test_no_speed_before_two_measurements_and_none_after_reset():
    f = ConstantVelocity()
    assert f.speed_mm_s is None
    f.update(0, (0.0, 0.0, 400.0))
    assert f.speed_mm_s is None
    f.update(FRAME_NS, (5.0, 0.0, 400.0))
    assert f.speed_mm_s == pytest.approx(200.0, rel=0.2)
    f.reset()
    assert f.speed_mm_s is None and not f.started


def test_a_track_predicts_for_a_tenth_of_a_second_then_gives_up():
    track = Track()
    assert track.prediction(0) is None
    track.seen(0, np.eye(3), (0.0, 0.0, 400.0))
    track.seen(FRAME_NS, np.eye(3), (7.6, 0.0, 400.0))
    R, pos, pad = track.prediction(2 * FRAME_NS)
    assert pos[0] == pytest.approx(15.2, abs=1.5)
    _, _, pad_later = track.prediction(4 * FRAME_NS)
    assert pad_later > pad  # missed frames widen the window
    assert pad_later <= 3.0 + 500.0 * 3 * FRAME_NS * 1e-9  # but no further than 500 mm/s would go
    assert track.prediction(FRAME_NS + 150_000_000) is None


def test_an_object_seen_again_after_a_gap_starts_without_a_velocity():
    # a limb that left the view for a second: its old velocity says nothing of now, and one update
    # over the gap would make a velocity up from the distance it moved meanwhile
    track = Track()
    track.seen(0, np.eye(3), (0.0, 0.0, 400.0))
    track.seen(FRAME_NS, np.eye(3), (7.6, 0.0, 400.0))
    assert track.filter.speed_mm_s == pytest.approx(304.0, rel=0.3)
    back = FRAME_NS + 1_000_000_000
    track.seen(back, np.eye(3), (-200.0, 90.0, 420.0))
    assert track.filter.updates == 1 and track.filter.speed_mm_s is None
    assert track.prediction(back + FRAME_NS)[1] == pytest.approx((-200.0, 90.0, 420.0))


def _about_z(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_turning_bracelet_is_predicted_at_its_turn_rate():
    track = Track()
    for i in range(3):  # 3 degrees a frame at 40 fps
        track.seen(i * 25_000_000, _about_z(3.0 * i), (0.0, 0.0, 400.0))
    R, _, _ = track.prediction(3 * 25_000_000)
    assert np.allclose(R, _about_z(9.0), atol=1e-9)


def test_a_jump_in_orientation_is_not_extrapolated():
    track = Track()
    track.seen(0, _about_z(0.0), (0.0, 0.0, 400.0))
    track.seen(25_000_000, _about_z(40.0), (0.0, 0.0, 400.0))  # a flipped single face, not a turn
    R, _, _ = track.prediction(50_000_000)
    assert np.allclose(R, _about_z(40.0))


def test_a_turn_is_extrapolated_no_further_than_one_step_may_turn():
    track = Track()
    for i in range(3):  # 15 degrees a frame, the fastest turn extrapolated is 20 degrees a step
        track.seen(i * 25_000_000, _about_z(15.0 * i), (0.0, 0.0, 400.0))
    R, _, _ = track.prediction(2 * 25_000_000 + 100_000_000)  # 100 ms on, at the edge of the coast
    assert np.allclose(R, _about_z(30.0 + math.degrees(0.35)), atol=1e-9)


def test_a_timestamp_glitch_makes_no_turn_rate():
    track = Track()
    track.seen(0, _about_z(0.0), (0.0, 0.0, 400.0))
    track.seen(25_000_000, _about_z(2.0), (0.0, 0.0, 400.0))
    track.seen(27_000_000, _about_z(4.0), (0.0, 0.0, 400.0))  # 2 ms after: 1000 deg/s, not a turn to extrapolate
    R, _, _ = track.prediction(52_000_000)
    assert np.allclose(R, _about_z(4.0))

def test_blur_limit_is_eq_3_8_turned_round():
    # gamma 0.5 cells of a wrist face (17.4 mm black square, q = 2.9 mm) in 4 ms: 362 mm/s
    assert blur_speed_limit_mm_s(0.5, 17.4 / 6, 4000) == pytest.approx(362.5, rel=1e-3)
    assert blur_speed_limit_mm_s(0.5, 17.4 / 6, 8000) == pytest.approx(181.25, rel=1e-3)


SCENE = """\
camera: {backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 4000,
         synthetic: {seed: 3, speed_mm_s: 304, background: clean}}
markers:
  reference: {id: 0, size_mm: 60}
"""


def test_records_carry_the_speed_and_too_fast_from_the_exposure():
    cfg = config.parse(SCENE)
    cal = nominal_ov5647((1296, 972))
    renderer = Renderer(cfg, cal)
    markers = marker_set(cfg.markers)
    # the same frames, once stamped 4 ms (the design exposure) and once 30 ms
    short = Tracker(markers, "DICT_4X4_50", cal, TrackerOptions(blur_gamma=0.5))
    long = Tracker(markers, "DICT_4X4_50", cal, TrackerOptions(blur_gamma=0.5))
    q_mm = {m.name: m.q_mm for m in markers.bracelets}
    ratios, fast_short, fast_long, moving = [], 0, 0, 0
    for i in range(40):
        t_ns = i * FRAME_NS
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=t_ns)
        a = short.process(Frame(image, i, t_ns, 4000, 2.0))
        b = long.process(Frame(image, i, t_ns, 30000, 2.0))
        for name, s in a.limbs.items():
            if not s.valid or s.speed_mm_s is None or i < 5:
                continue
            limit_long = blur_speed_limit_mm_s(0.5, q_mm[name], 30000)  # 48-56 mm/s
            true = truth.speed_mm_s[name]
            ratios.append(s.speed_mm_s / max(true, 1.0))
            fast_short += s.too_fast
            if true > 1.5 * limit_long:
                moving += 1
                fast_long += b.limbs[name].too_fast
    assert ratios, "no limb was tracked"
    assert 0.8 < float(np.median(ratios)) < 1.25
    assert fast_short == 0  # <= 304 mm/s against a 4 ms limit of >= 362 mm/s
    assert moving > 0 and fast_long >= 0.9 * moving


def test_the_turns_rotation_helpers_are_opencvs_rodrigues():
    import cv2
    import numpy as np
    from movitd.vision.motion import _rotation_matrix, _rotation_vector
    rng = np.random.default_rng(3)
    for w in list(rng.normal(size=(50, 3)) * 0.3) + [np.array([1e-13, 0, 0]), np.array([0.0, 2.5, -1.0])]:
        R = cv2.Rodrigues(w)[0]
        np.testing.assert_allclose(_rotation_matrix(tuple(w)), R, atol=1e-12)
        np.testing.assert_allclose(_rotation_vector(R.tolist()), cv2.Rodrigues(R)[0].ravel(), atol=1e-9)


@pytest.mark.skipif(motion.compiled is None, reason="the compiled kernel (vision/kernels/) is not built here (no C compiler?)")
def test_the_kernels_turns_are_the_plain_float_ones(monkeypatch):
    rng = np.random.default_rng(8)
    for _ in range(20):
        a = cv2.Rodrigues(rng.normal(0, 1.0, 3))[0]
        w = tuple(rng.normal(0, 0.2, 3).tolist())
        b = a @ motion._rotation_matrix(w)
        turn, turned = motion._turn(a, b), motion._turned(a, w)
        with monkeypatch.context() as m:
            m.setattr(motion, "compiled", None)
            np.testing.assert_allclose(turn, motion._turn(a, b), atol=1e-12)
            np.testing.assert_allclose(turned, motion._turned(a, w), atol=1e-12)
        np.testing.assert_allclose(turn, w, atol=1e-9)  # and the turn is the one applied
