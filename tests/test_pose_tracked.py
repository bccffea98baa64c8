"""A tracked bracelet seen on two faces is refined from its last pose: the same answer as the full search."""

import numpy as np
import pytest

from movitd.vision.detect import Detection
from movitd.vision.geometry import Pose, bracelet_model
from movitd.vision.pose import PoseSolver

K = np.array([[1000.0, 0, 648], [0, 1000.0, 486], [0, 0, 1]])


def _rot(axis, deg):
    import cv2
    return cv2.Rodrigues(np.asarray(axis, float) * np.radians(deg))[0]


def _detections(model, pose, ids, noise_px, rng):
    out = []
    for i in ids:
        face = model.face(i)
        cam = face.corners @ pose.R.T + pose.t
        uv = cam[:, :2] / cam[:, 2:] * 1000.0 + [648, 486]
        uv = uv + rng.normal(0, noise_px, uv.shape)
        out.append(Detection(i, uv, uv))
    return out


def _no_full_search(*args):
    raise AssertionError("the tracked bracelet went through the full candidate search")


def test_the_tracked_refinement_lands_where_the_full_candidate_search_does():
    rng = np.random.default_rng(1)
    model = bracelet_model("left_wrist", (1, 2, 3, 4, 5), 32.0)
    tracked, fresh = PoseSolver(K), PoseSolver(K)
    for i in range(30):
        pose = Pose(_rot([0.3, 1, 0.2], 150 + 2 * i), np.array([20.0 + i, -10.0, 420.0]))
        # the faces turned toward the camera
        view = [f.id for f in model.faces if (pose.R @ f.normal) @ -(pose.R @ f.centre + pose.t) > 0]
        assert len(view) >= 2
        dets = _detections(model, pose, view, 0.2, rng)
        a = tracked.solve(model, dets, i * 25_000_000)
        if i == 0:  # from now on the tracked solver must not need the per-face IPPE candidates at all
            tracked._ippe = _no_full_search
        fresh.reset()  # no prior: the full IPPE candidate search every time
        b = fresh.solve(model, dets, i * 25_000_000)
        assert a is not None and b is not None
        assert np.linalg.norm(a.pose.t - b.pose.t) < 1e-3
        assert np.allclose(a.pose.R, b.pose.R, atol=1e-6)
        assert abs(a.reproj_px - b.reproj_px) < 1e-6


def test_a_face_far_off_the_tracked_pose_still_goes_through_the_outlier_check():
    rng = np.random.default_rng(2)
    model = bracelet_model("left_wrist", (1, 2, 3, 4, 5), 32.0)
    solver = PoseSolver(K)
    for deg in range(0, 360, 5):  # a view with three faces turned toward the camera
        pose = Pose(_rot([0.0, 0.0, 1.0], deg) @ _rot([1.0, 0.0, 0.0], 90), np.array([20.0, -10.0, 420.0]))
        view = [f.id for f in model.faces if (pose.R @ f.normal) @ -(pose.R @ f.centre + pose.t) > 0]
        if len(view) >= 3:
            break
    assert len(view) >= 3
    solver.solve(model, _detections(model, pose, view, 0.1, rng), 0)
    dets = _detections(model, pose, view, 0.1, rng)
    bad = dets[0]
    dets[0] = Detection(bad.id, bad.image + 15.0, bad.ideal + 15.0)  # a misdetected face
    result = solver.solve(model, dets, 25_000_000)
    assert result is not None and bad.id not in result.faces
    assert np.linalg.norm(result.pose.t - pose.t) < 2.0


@pytest.mark.skipif(__import__("movitd.vision.edges", fromlist=["compiled"]).compiled is None,
                    reason="the compiled kernel (vision/kernels/) is not built here (no C compiler?)")
def test_the_compiled_refinement_ends_where_opencvs_lm_ends(monkeypatch):
    import cv2
    from movitd.vision import pose
    from movitd.vision.geometry import Pose, square_corners
    k = np.array([[1285.7, 0.0, 647.5], [0.0, 1285.7, 485.5], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    obj = np.concatenate([square_corners(20.0),
                          square_corners(20.0) @ cv2.Rodrigues(np.array([0.0, 1.2, 0.0]))[0].T + [25.0, 0.0, -8.0]])
    for _ in range(50):
        rvec = rng.normal(0, 0.5, 3)
        tvec = np.array([rng.normal(0, 40), rng.normal(0, 40), 400 + rng.normal(0, 50)])
        img = cv2.projectPoints(obj, rvec, tvec, k, None)[0].reshape(-1, 2) + rng.normal(0, 0.2, (8, 2))
        seed = Pose(cv2.Rodrigues(rvec + rng.normal(0, 0.02, 3))[0], tvec + rng.normal(0, 3, 3))
        ours, ours_res = pose.refine_lm(obj, img, k, seed)
        with monkeypatch.context() as m:
            m.setattr(pose, "compiled", None)
            cv, cv_res = pose.refine_lm(obj, img, k, seed)
        assert np.abs(ours.t - cv.t).max() < 1e-3  # mm
        assert np.abs(ours.R - cv.R).max() < 1e-6
        np.testing.assert_allclose(ours_res, cv_res, atol=1e-4)
        # and two iterations from such a seed are already there
        near, _ = pose.refine_lm(obj, img, k, seed, pose.NEAR_SEED_LM)
        assert np.abs(near.t - ours.t).max() < 0.01


@pytest.mark.parametrize("noise_px", [0.0, 0.3, 2.0])
def test_the_compiled_ippe_gives_opencvs_two_poses_and_errors(monkeypatch, noise_px):
    import cv2
    from movitd.vision import pose
    from movitd.vision.geometry import square_corners
    if pose.compiled is None:
        pytest.skip("the compiled kernel is not built (CI requires it: test_the_kernel_is_built_in_ci)")
    k = np.array([[1285.7, 0.0, 647.5], [0.0, 1290.1, 485.5], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(2)
    for _ in range(200):
        size = rng.uniform(20.0, 80.0)
        R = cv2.Rodrigues(rng.normal(0, 0.6, 3))[0] @ np.diag([1.0, -1.0, -1.0])
        t = np.array([rng.uniform(-200, 200), rng.uniform(-150, 150), rng.uniform(250, 1500)])
        ideal = cv2.projectPoints(square_corners(size), cv2.Rodrigues(R)[0], t, k, None)[0].reshape(4, 2)
        ideal += rng.normal(0, noise_px, ideal.shape)
        ours = pose.ippe_candidates(size, ideal, k)
        with monkeypatch.context() as m:
            m.setattr(pose, "compiled", None)
            theirs = pose.ippe_candidates(size, ideal, k)
        assert len(ours) == len(theirs) == 2
        for (e1, p1), (e2, p2) in zip(ours, theirs):
            assert abs(e1 - e2) < 1e-5 * max(1.0, e2)  # px (cv2 sums the error in float)
            assert np.abs(p1.R - p2.R).max() < 1e-6
            assert np.abs(p1.t - p2.t).max() < 1e-6 * size


def test_a_head_on_square_centred_on_the_principal_point_gets_its_pose(monkeypatch):
    # a noise-free square centred on the principal point, seen head-on: cv2's IPPEs return NaN there
    # (SQPNP then gives the pose); the kernel's IPPE solves it, and a square it cannot solve (NaN)
    # goes the same way as cv2's
    from types import SimpleNamespace
    from movitd.vision import pose
    from movitd.vision.geometry import square_corners
    k = np.array([[1000.0, 0.0, 648.0], [0.0, 1000.0, 486.0], [0.0, 0.0, 1.0]])
    cam = square_corners(50.0) @ np.diag([1.0, -1.0, -1.0]) + [0.0, 0.0, 500.0]
    ideal = cam[:, :2] / cam[:, 2:] * 1000.0 + [648.0, 486.0]
    cands = pose.ippe_candidates(50.0, ideal, k)
    assert cands and abs(cands[0][1].t[2] - 500.0) < 1e-6
    unsolved = SimpleNamespace(ippe_square=lambda q, k4, size, R, t, err: (R.fill(np.nan), t.fill(np.nan), err.fill(np.nan)))
    monkeypatch.setattr(pose, "compiled", unsolved)
    cands = pose.ippe_candidates(50.0, ideal, k)
    assert cands and abs(cands[0][1].t[2] - 500.0) < 1e-3


def _kernel_and_python(monkeypatch, path):
    """Two solvers: one with the kernel's `path` (PoseSolver._one_face or _search), one with it off, so
    that the Python code it stands for answers."""
    from movitd.vision import pose
    if pose.compiled is None:
        pytest.skip("the compiled kernel is not built (CI requires it: test_the_kernel_is_built_in_ci)")
    kernel, python = PoseSolver(K), PoseSolver(K)
    monkeypatch.setattr(python, path, lambda *a: pose._UNSOLVED)
    return bracelet_model("left_wrist", (1, 2, 3, 4, 5), 32.0), kernel, python


def _random_pose(rng):
    return Pose(_rot(rng.normal(0, 1, 3), rng.uniform(0, 180)),
                np.array([rng.uniform(-150, 150), rng.uniform(-100, 100), rng.uniform(250, 900)]))


def _assert_same_pose(a, b):
    # the same candidate and steps: the two differ only where a short refinement has not converged,
    # by what rounding does to its seed
    assert a.faces == b.faces
    assert np.abs(a.pose.R - b.pose.R).max() < 1e-7
    assert np.abs(a.pose.t - b.pose.t).max() < 1e-4  # mm
    assert abs(a.reproj_px - b.reproj_px) < 1e-7
    assert np.abs(a.info - b.info).max() < 1e-6 * np.abs(b.info).max()  # JᵀJ at those poses
    assert a.corners.shape == b.corners.shape and np.array_equal(a.corners, b.corners)


def test_one_face_of_a_tracked_bracelet_gets_the_same_pose_from_the_kernel_as_from_python(monkeypatch):
    # the kernel's one call (PoseSolver._one_face) against the Python path it stands for: the same
    # candidates, the same disambiguation by the prior, the same short LM and view check; over faces
    # head-on (their two IPPE poses alike: the prior decides) to past MAX_SINGLE_FACE_VIEW_DEG (no pose),
    # with priors near the truth and others turned 25 degrees off
    model, kernel, python = _kernel_and_python(monkeypatch, "_one_face")
    rng = np.random.default_rng(5)
    outcomes = {"pose": 0, "none": 0}
    for i in range(300):
        truth = _random_pose(rng)
        facing = [(-(truth.R @ f.normal) @ (truth.R @ f.centre + truth.t), f.id) for f in model.faces]
        cos, face_id = max(facing)
        if cos <= 0.05:
            continue
        prior = Pose(_rot(rng.normal(0, 1, 3), rng.choice([0.5, 3.0, 25.0])) @ truth.R,
                     truth.t + rng.normal(0, 5.0, 3))
        dets = _detections(model, truth, [face_id], rng.choice([0.0, 0.3, 1.5]), rng)
        for solver in (kernel, python):
            solver._prior[model.name] = (prior, 0)
        a = kernel.solve(model, dets, 1_000_000)
        b = python.solve(model, dets, 1_000_000)
        assert (a is None) == (b is None)
        outcomes["none" if a is None else "pose"] += 1
        if a is not None:
            assert a.faces == (face_id,)
            _assert_same_pose(a, b)
    assert outcomes["pose"] > 100 and outcomes["none"] > 5  # both answers were exercised


def test_a_bracelet_without_a_prior_that_holds_gets_the_same_pose_from_the_kernel_as_from_python(monkeypatch):
    # PoseSolver._search (one kernel call) against the Python candidate search it stands for: a bracelet
    # back in view (no prior) on one face or several, and a tracked one whose prior no longer fits
    # (turned 40 degrees off, the tracked refinement fails); some with a misdetected face the search
    # must drop, some seen too obliquely on their one face to be posed
    model, kernel, python = _kernel_and_python(monkeypatch, "_search")
    rng = np.random.default_rng(6)
    seen = {"one face": 0, "faces": 0, "a face dropped": 0, "no pose": 0}
    for i in range(400):
        truth = _random_pose(rng)
        view = [f.id for f in model.faces if -(truth.R @ f.normal) @ (truth.R @ f.centre + truth.t) > 0]
        if not view:
            continue
        ids = view[:int(rng.integers(1, len(view) + 1))]
        dets = _detections(model, truth, ids, rng.choice([0.0, 0.3, 1.5]), rng)
        if len(dets) > 2 and i % 3 == 0:
            bad = dets[1]
            dets[1] = Detection(bad.id, bad.image + 12.0, bad.ideal + 12.0)  # a misdetected face
        prior = None if len(dets) == 1 or i % 2 else Pose(_rot(rng.normal(0, 1, 3), 40.0) @ truth.R, truth.t)
        for solver in (kernel, python):
            solver.reset()
            if prior is not None:
                solver._prior[model.name] = (prior, 0)
        a = kernel.solve(model, dets, 1_000_000)
        b = python.solve(model, dets, 1_000_000)
        assert (a is None) == (b is None)
        if a is None:
            seen["no pose"] += 1
            continue
        seen["one face" if len(dets) == 1 else "faces"] += 1
        seen["a face dropped"] += len(a.faces) < len(dets)
        _assert_same_pose(a, b)
    assert all(v >= 5 for v in seen.values()), seen  # every branch was exercised
