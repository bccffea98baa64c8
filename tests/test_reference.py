"""The reference over time: flip test against a history, checks, hold and expiry, reference bodies."""

import math

import cv2
import numpy as np
import pytest

from movitd import config
from movitd.calibration import nominal_ov5647
from movitd.vision.detect import Detection
from movitd.vision.geometry import Pose, reference_model, reference_net, single_model, tent_model
from movitd.vision.pose import PoseSolver
from movitd.vision.reference import ReferenceOptions, ReferenceTracker, angle_deg

K = nominal_ov5647((1296, 972)).camera_matrix
FACING = np.diag([1.0, -1.0, -1.0])  # marker z towards the camera
FRAME_NS = 25_000_000  # 40 fps


def detections(model, pose, noise=0.0, rng=None, skip=()):
    out = []
    for f in model.faces:
        if f.id in skip or (pose.R @ f.normal) @ -(pose.R @ f.centre + pose.t) <= 0:
            continue
        uv = cv2.projectPoints(f.corners, cv2.Rodrigues(pose.R)[0], pose.t, K, None)[0].reshape(-1, 2)
        if noise:
            uv = uv + rng.normal(0, noise, uv.shape)
        out.append(Detection(f.id, uv, uv))
    return out


def tilted(tilt_deg, t_s, distance=700.0):
    """A flat marker nearly head-on whose tilt circles slowly: the planar ambiguity at its worst."""
    a = math.radians(tilt_deg)
    R = cv2.Rodrigues(np.array([a * math.cos(0.5 * t_s), a * math.sin(0.5 * t_s), 0.0]))[0] @ FACING
    return Pose(R, np.array([20.0, -10.0, distance]))


def test_flip_test_over_a_history_keeps_the_true_pose_where_one_frame_of_memory_flips():
    model = single_model("reference", "reference", 0, 20.0)  # 37 px at 700 mm, 15° off head-on
    rng = np.random.default_rng(0)
    solver, tracker = PoseSolver(K), ReferenceTracker(model, K)
    wrong = {"one frame": 0, "history": 0}
    for i in range(300):
        truth = tilted(15, i / 40)
        dets = detections(model, truth, 0.3, rng)
        one = solver.solve(model, dets, i * FRAME_NS)
        ours = tracker.update(dets, i * FRAME_NS)
        # the other solution lies about 2 x 15° away: more than 15° off is the wrong one
        wrong["one frame"] += one is not None and angle_deg(one.pose.R, truth.R) > 15
        wrong["history"] += ours is not None and angle_deg(ours.pose.R, truth.R) > 15
    assert wrong["one frame"] > 60  # measured 144 of 300
    assert wrong["history"] <= 3, wrong  # measured 0


def test_a_clear_new_start_is_taken_at_once():
    model = single_model("reference", "reference", 0, 60.0)
    tracker = ReferenceTracker(model, K)
    pose = tilted(30, 0.0, 450)  # 30° off head-on: the other solution fits far worse
    est = tracker.update(detections(model, pose), 0)
    assert est is not None and not est.held and est.age_ms == 0.0
    assert angle_deg(est.pose.R, pose.R) < 0.01


def test_an_ambiguous_new_start_waits_for_the_next_frame_to_agree():
    model = single_model("reference", "reference", 0, 20.0)
    tracker = ReferenceTracker(model, K)
    rng = np.random.default_rng(0)
    pose = tilted(5, 0.0)  # 37 px, 5° off head-on: both solutions fit about as well
    assert tracker.update(detections(model, pose, 0.3, rng), 0) is None
    est = tracker.update(detections(model, pose, 0.3, rng), FRAME_NS)
    assert est is not None and not est.held


def test_a_missed_reference_is_held_with_its_age_then_expires():
    model = single_model("reference", "reference", 0, 60.0)
    tracker = ReferenceTracker(model, K, ReferenceOptions(hold_ms=250.0))
    pose = tilted(30, 0.0, 450)
    for i in range(3):
        last = tracker.update(detections(model, pose), i * FRAME_NS)
    held = []
    for i in range(3, 20):
        est = tracker.update([], i * FRAME_NS)
        if est is None:
            break
        held.append(est)
    assert len(held) == 10  # 25 ms frames up to 250 ms
    assert all(h.held and np.array_equal(h.pose.R, last.pose.R) for h in held)
    assert [h.age_ms for h in held] == pytest.approx([25.0 * k for k in range(1, 11)])
    # its uncertainty grows with the age
    assert np.trace(held[-1].cov) > np.trace(held[0].cov) > np.trace(last.cov)
    # back in view: measured again at once (the hold was recent enough to judge it by)
    est = tracker.update(detections(model, pose), 12 * FRAME_NS)
    assert est is not None and not est.held


def test_a_reference_turning_fast_is_not_held_for_long():
    model = single_model("reference", "reference", 0, 60.0)
    tracker = ReferenceTracker(model, K)
    rng = np.random.default_rng(4)
    for i in range(6):  # turning at 30°/s
        R = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(30.0 * i / 40)]))[0] @ tilted(30, 0.0, 450).R
        assert tracker.update(detections(model, Pose(R, np.array([0.0, 0.0, 450.0])), 0.05, rng), i * FRAME_NS)
    ages = []
    for i in range(6, 20):
        est = tracker.update([], i * FRAME_NS)
        if est is None:
            break
        ages.append(est.age_ms)
    assert ages == pytest.approx([25.0, 50.0])  # 2° of turn at most: 67 ms at 30°/s


def test_a_bad_corner_rejects_that_frames_reference():
    model = single_model("reference", "reference", 0, 60.0)  # about 170 px at 450 mm
    tracker = ReferenceTracker(model, K)
    pose = tilted(30, 0.0, 450)
    rng = np.random.default_rng(1)
    for i in range(4):
        good = tracker.update(detections(model, pose, 0.1, rng), i * FRAME_NS)
    bad = detections(model, pose, 0.1, rng)[0]
    img = bad.ideal.copy()
    img[2] += [8.0, -5.0]  # one corner 9 px off, as a dark stripe along the border does
    est = tracker.update([Detection(0, img, img)], 4 * FRAME_NS)
    assert est.held and est.age_ms == pytest.approx(25.0)
    assert np.array_equal(est.pose.R, good.pose.R)


def test_a_turn_faster_than_the_back_can_turn_is_rejected():
    model = single_model("reference", "reference", 0, 60.0)
    tracker = ReferenceTracker(model, K)
    pose = tilted(30, 0.0, 450)
    for i in range(4):
        tracker.update(detections(model, pose), i * FRAME_NS)
    jumped = Pose(cv2.Rodrigues(np.array([0.0, math.radians(20.0), 0.0]))[0] @ pose.R, pose.t)
    est = tracker.update(detections(model, jumped), 4 * FRAME_NS)  # 20° in 25 ms
    assert est.held
    # and the same pose seen again and again becomes the reference once the hold is over
    for i in range(5, 30):
        est = tracker.update(detections(model, jumped), i * FRAME_NS)
        if est is not None and not est.held:
            break
    assert not est.held and angle_deg(est.pose.R, jumped.R) < 0.01
    assert (i - 4) * 25 <= 250 + 2 * 25


# --- reference bodies --------------------------------------------------------------------

def parse(reference: str):
    return config.parse(f"markers:\n  dictionary: DICT_4X4_50\n  reference: {reference}\n", source="movitd.yaml")


def test_a_tent_is_solved_in_one_go_without_the_ambiguity():
    cfg = parse("{ids: [0, 21], size_mm: 40, layout: tent, fold_deg: 110}")
    model = reference_model(cfg.markers.reference)
    tracker = ReferenceTracker(model, K)
    rng = np.random.default_rng(2)
    errors = []
    for i in range(40):
        truth = tilted(10, i / 40, 450)
        dets = detections(model, truth, 0.2, rng)
        assert len(dets) == 2
        assert len(tracker._candidates(dets)) == 1  # both faces: one pose explains them
        est = tracker.update(dets, i * FRAME_NS)
        if est is not None:
            errors.append(angle_deg(est.pose.R, truth.R))
    assert len(errors) == 40
    flat = ReferenceTracker(single_model("reference", "reference", 0, 40.0), K)
    flat_err = []
    for i in range(40):
        truth = tilted(10, i / 40, 450)
        est = flat.update(detections(flat.model, truth, 0.2, rng), i * FRAME_NS)
        if est is not None:
            flat_err.append(angle_deg(est.pose.R, truth.R))
    # two faces at 35° to the view pin the orientation down far better than one face head-on
    assert np.median(errors) < 0.5 * np.median(flat_err)


def test_tent_geometry_follows_the_documented_frame():
    m = tent_model("reference", (0, 21), 40.0, 90.0)
    left, right = m.faces
    np.testing.assert_allclose(left.normal, [-math.sqrt(0.5), 0, math.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(right.normal, [math.sqrt(0.5), 0, math.sqrt(0.5)], atol=1e-12)
    for f in m.faces:
        assert np.linalg.det(f.rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(f.rotation[:, 1], [0, 1, 0])  # printed upright along the ridge
        # the black square stops 1q (size/6) short of the ridge, measured along the slope
        near = min(np.linalg.norm(c[[0, 2]]) for c in f.corners)
        assert near == pytest.approx(40.0 / 6.0)
    net = reference_net(parse("{ids: [0, 21], size_mm: 40, layout: tent, fold_deg: 90}").markers.reference)
    assert net.folds_x_mm == (0.0,) and net.fold_deg == 90.0
    assert [f.id for f in net.faces] == [0, 21]
    np.testing.assert_allclose([f.centre_mm for f in net.faces], [(-40.0 * 2 / 3, 0.0), (40.0 * 2 / 3, 0.0)])


def test_a_board_has_its_faces_in_reading_order_around_its_centre():
    ref = parse("{ids: [0, 21, 22, 23], size_mm: 30, layout: board, columns: 2, spacing_mm: 50}").markers.reference
    m = reference_model(ref)
    np.testing.assert_allclose([f.centre for f in m.faces], [[-25, 25, 0], [25, 25, 0], [-25, -25, 0], [25, -25, 0]])
    assert [f.centre_mm for f in reference_net(ref).faces] == [(-25, 25), (25, 25), (-25, -25), (25, -25)]


@pytest.mark.parametrize("reference, message", [
    ("{id: 0, ids: [21, 22], size_mm: 40, layout: tent}",
     "movitd.yaml:3: markers.reference: give either id (one flat marker) or ids and layout (a rigid body), not both"),
    ("{size_mm: 40}", "movitd.yaml:3: markers.reference: give either id"),
    ("{ids: [0, 21], size_mm: 40}", "movitd.yaml:3: markers.reference.layout: missing (required with ids): tent or board"),
    ("{ids: [0, 21, 22], size_mm: 40, layout: tent}", "movitd.yaml:3: markers.reference.ids: a tent has 2 faces, got 3"),
    ("{ids: [0, 21], size_mm: 40, layout: tent, fold_deg: 200}",
     "movitd.yaml:3: markers.reference.fold_deg: must be 60..150 degrees"),
    ("{ids: [0, 21], size_mm: 40, layout: tnet}", "markers.reference.layout: must be one of tent, board; got 'tnet'"),
    ("{ids: [0, 21, 22], size_mm: 40, layout: board, columns: 2}",
     "markers.reference.columns: 3 faces do not fill rows of 2"),
    ("{ids: [0, 21], size_mm: 40, layout: board, spacing_mm: 45}", "markers.reference.spacing_mm: faces would overlap"),
    ("{ids: [0, 21], size_mm: 40, layout: board, fold_deg: 100}", "markers.reference.fold_deg: a tent key"),
    ("{id: 0, size_mm: 40, layout: tent}", "markers.reference.layout: only a reference body"),
    ("{ids: [0, 3], size_mm: 40, layout: tent}", "markers.bracelets.left_wrist.ids[2]: id 3 is already used by "
                                                 "markers.reference.ids[1]"),
    ("{ids: [0, 0], size_mm: 40, layout: tent}", "markers.reference.ids: an id appears twice"),
])
def test_reference_body_config_errors_name_the_line_and_key(reference, message):
    with pytest.raises(config.ConfigError) as e:
        parse(reference)
    assert message in str(e.value)


def test_reference_body_config_errors_point_at_the_offending_line(tmp_path):
    p = tmp_path / "movitd.yaml"
    p.write_text("markers:\n  reference:\n    ids: [0, 21, 22]\n    size_mm: 40\n    layout: tent\n")
    with pytest.raises(config.ConfigError, match=r"movitd.yaml:3: markers.reference.ids: a tent has 2 faces"):
        config.load(p)


def test_a_held_reference_does_not_stand_when_the_whole_view_moved():
    """Every object seen in both frames moved by the same ~20 mm: the camera moved, so the pose held
    from the frame before would shift every position by that much (real video, frame 90)."""
    from movitd.vision.reference import view_moved
    before = {"a": np.array([-59.2, -144.6, 483.2]), "b": np.array([5.4, -23.7, 395.2]), "c": np.array([0, 0, 400.0])}
    moved = {"a": np.array([-60.4, -167.1, 481.7]), "b": np.array([-1.7, -43.5, 384.5])}
    assert view_moved(before, moved, 5.0)
    # limbs crawling their own ways, or still, or a single object: the view did not move
    apart = {"a": before["a"] + [0, 20, 0], "b": before["b"] + [0, -20, 0]}
    assert not view_moved(before, apart, 5.0)
    assert not view_moved(before, {"a": before["a"] + 1.0, "b": before["b"] + 1.0}, 5.0)
    assert not view_moved(before, {"a": moved["a"]}, 5.0)


def test_the_kernels_filter_step_is_the_numpy_step(monkeypatch):
    # a reference turning and sliding with jerks (so the innovations' lag terms come in), noisy
    # corners, run through the filter with the kernel's step and with numpy's: the same poses and covariances
    from movitd.vision import edges, reference
    if edges.compiled is None:
        pytest.skip("the compiled kernel (vision/kernels/) is not built here")
    model = single_model("reference", "reference", 0, 60.0)

    def run():
        rng = np.random.default_rng(9)
        tracker = ReferenceTracker(model, K)
        out = []
        for i in range(40):
            jerk = 3.0 if i % 9 == 4 else 0.0
            R = cv2.Rodrigues(np.array([0.01 * i + 0.02 * jerk, -0.004 * i, 0.02 * i]))[0] @ tilted(25, 0.0, 450).R
            pose = Pose(R, np.array([-40.0 + 3.0 * i + jerk, 10.0 - 1.5 * i, 450.0 + 2.0 * jerk]))
            est = tracker.update(detections(model, pose, 0.08, rng), i * FRAME_NS)
            out.append((est.pose.R.copy(), est.pose.t.copy(), est.cov.copy()))
        return out

    kernel = run()
    monkeypatch.setattr(reference, "compiled", None)
    psd = reference._psd_part
    lagged = []
    monkeypatch.setattr(reference, "_psd_part", lambda m: lagged.append(psd(m)) or lagged[-1])
    numpy = run()
    for (Rk, tk, ck), (Rn, tn, cn) in zip(kernel, numpy):
        np.testing.assert_allclose(Rk, Rn, atol=1e-12)
        np.testing.assert_allclose(tk, tn, atol=1e-9)
        np.testing.assert_allclose(ck, cn, rtol=1e-7, atol=1e-15)
    # the jerks made the innovations exceed the model: the lag terms were added, and agree too
    assert sum(x is not None for x in lagged) >= 10


@pytest.mark.parametrize("layout", ["flat", "tent"])
def test_the_kernels_candidates_from_one_face_are_the_python_paths(monkeypatch, layout):
    # one face in view (a flat reference, or a tent down to one face): both IPPE seeds carried to the
    # object frame, checked for facing and refined, in one kernel call or in Python: the same fits
    from movitd.vision import edges, reference
    if edges.compiled is None:
        pytest.skip("the compiled kernel (vision/kernels/) is not built here")
    model = single_model("reference", "reference", 0, 60.0) if layout == "flat" else tent_model("reference", (0, 1), 40.0, 110.0)
    rng = np.random.default_rng(12)
    compared = 0
    for i in range(30):
        pose = tilted(10 + i, i * 0.3, 400 + 5 * i)
        dets = [d for d in detections(model, pose, 0.1, rng)][:1]
        if not dets:
            continue
        tracker = ReferenceTracker(model, K)
        kernel = tracker._candidates(dets)
        with monkeypatch.context() as m:
            m.setattr(reference, "compiled", None)
            python = tracker._candidates(dets)
        assert len(kernel) == len(python) >= 1
        for a, b in zip(kernel, python):
            np.testing.assert_allclose(a.pose.R, b.pose.R, atol=1e-9)
            np.testing.assert_allclose(a.pose.t, b.pose.t, atol=1e-6)
            assert a.ssr == pytest.approx(b.ssr, rel=1e-6, abs=1e-12) and a.faces == b.faces and a.n == b.n
            np.testing.assert_allclose(a.info, b.info, rtol=1e-6)
        compared += len(kernel)
    assert compared >= 40  # both candidates of most views
