"""PoseSolver's paths: the kernel where it is built and the camera has no skew, cv2 where the camera has
skew (the kernel reads fx, fy, cx, cy only), the prototype's method, the ambiguity's ratio, and the
single-face view limit on a tracked bracelet too."""

from __future__ import annotations

import collections

import cv2
import numpy as np
import pytest

from movitd.vision import pose as pose_module
from movitd.vision.edges import compiled
from movitd.vision.geometry import Pose, bracelet_model, single_model
from movitd.vision.pose import (AMBIGUITY_RATIO, MAX_SINGLE_FACE_VIEW_DEG, PoseSolver, _disambiguate, _residuals,
                                angle_deg, view_angle_deg)

from test_reference import K, detections

WRIST = bracelet_model("left_wrist", (1, 2, 3, 4, 5), 32.0, None, 0.0)
FLAT = single_model("s", "single", 7, 60.0)
SKEWED = K.copy()
SKEWED[0, 1] = 40.0  # a sensor whose pixel columns lean: cv2 models it, the kernel does not


def turned(rvec, t) -> Pose:
    return Pose(cv2.Rodrigues(np.asarray(rvec, float))[0] @ np.diag([1.0, -1.0, -1.0]), np.asarray(t, float))


def seen_by(k: np.ndarray, model, pose: Pose) -> list:
    """The faces' detections through camera `k` (test_reference.detections is for K only)."""
    from movitd.vision.detect import Detection

    out = []
    for d in detections(model, pose):
        f = model.face(d.id)
        uv = cv2.projectPoints(f.corners, cv2.Rodrigues(pose.R)[0], pose.t, k, None)[0].reshape(-1, 2)
        out.append(Detection(d.id, uv, uv))
    return out


def most_head_on(model, dets: list, pose: Pose) -> list:
    """The one face of `dets` seen nearest head-on, as a list."""
    return [min(dets, key=lambda d: view_angle_deg(model.face(d.id), pose))]


class Counting:
    """The compiled kernel with its calls counted."""

    def __init__(self, kernel):
        self.kernel, self.calls = kernel, collections.Counter()

    def __getattr__(self, name):
        fn = getattr(self.kernel, name)

        def counted(*a, **kw):
            self.calls[name] += 1
            return fn(*a, **kw)
        return counted


needs_kernel = pytest.mark.skipif(compiled is None, reason="the compiled kernel is not built")


# --- the ambiguity's ratio: a second candidate up to 2x the best's error is close, beyond it is not ---

@pytest.mark.parametrize("second, follows_prior", [(1.99, True), (2.01, False)])
def test_a_candidate_within_twice_the_best_error_lets_the_prior_decide(second, follows_prior):
    assert AMBIGUITY_RATIO == 2.0
    best, other = turned([0.0, 0.0, 0.0], [0, 0, 500]), turned([0.5, 0.0, 0.0], [0, 0, 500])
    prior = turned([0.45, 0.0, 0.0], [0, 0, 500])  # nearer `other`
    err, chosen = _disambiguate([(1.0, best), (second, other)], prior)
    assert chosen is (other if follows_prior else best) and err == (second if follows_prior else 1.0)


def test_below_a_twentieth_of_a_pixel_the_ratio_is_taken_of_a_twentieth():
    best, other = turned([0.0, 0.0, 0.0], [0, 0, 500]), turned([0.5, 0.0, 0.0], [0, 0, 500])
    assert _disambiguate([(0.001, best), (0.099, other)], other)[1] is other  # 0.099 < 2 x 0.05
    assert _disambiguate([(0.001, best), (0.101, other)], other)[1] is best


# --- the kernel where it can, cv2 where the camera has skew ---

@needs_kernel
def test_without_skew_the_fits_run_in_the_kernel(monkeypatch):
    counting = Counting(compiled)
    monkeypatch.setattr(pose_module, "compiled", counting)
    truth = turned([0.4, 0.3, 0.0], [10.0, 0.0, 400.0])
    solver = PoseSolver(K)
    assert solver.solve(WRIST, detections(WRIST, truth), 0) is not None  # no prior: the candidate search
    assert counting.calls["bracelet_search"] == 1
    assert solver.solve(WRIST, most_head_on(WRIST, detections(WRIST, truth), truth), 25_000_000)  # tracked, one face
    assert counting.calls["one_face"] == 1
    assert solver.solve(FLAT, detections(FLAT, turned([0.3, 0.0, 0.0], [0, 0, 450])), 0) is not None
    assert counting.calls["ippe_square"] >= 1
    obj = FLAT.faces[0].corners
    _residuals(obj, detections(FLAT, turned([0.3, 0.0, 0.0], [0, 0, 450]))[0].ideal, truth, K)
    assert counting.calls["refine"] >= 1


@needs_kernel
def test_with_skew_no_fit_runs_in_the_kernel_and_every_pose_is_still_right(monkeypatch):
    counting = Counting(compiled)
    monkeypatch.setattr(pose_module, "compiled", counting)
    solver = PoseSolver(SKEWED)
    truth = turned([0.4, 0.3, 0.0], [10.0, 0.0, 400.0])
    for i, t in enumerate(([10.0, 0.0, 400.0], [11.0, 0.0, 400.0])):  # found, then tracked
        moved = Pose(truth.R, np.array(t))
        got = solver.solve(WRIST, seen_by(SKEWED, WRIST, moved), i * 25_000_000)
        assert len(got.faces) >= 2 and angle_deg(got.pose.R, moved.R) < 0.01
        assert np.linalg.norm(got.pose.t - moved.t) < 0.01 and got.reproj_px < 1e-3
    one = Pose(truth.R, np.array([12.0, 0.0, 400.0]))
    got = solver.solve(WRIST, most_head_on(WRIST, seen_by(SKEWED, WRIST, one), one), 50_000_000)  # tracked, one face
    assert np.linalg.norm(got.pose.t - one.t) < 0.5 and got.reproj_px < 1e-3
    flat = turned([0.3, 0.0, 0.0], [0, 0, 450])
    got = solver.solve(FLAT, seen_by(SKEWED, FLAT, flat), 0)
    assert angle_deg(got.pose.R, flat.R) < 0.01 and got.reproj_px < 1e-3
    assert not counting.calls


def test_residuals_through_a_skewed_camera_are_cv2s_corner_distances():
    obj = WRIST.face(1).corners
    truth = turned([0.4, 0.3, 0.0], [10.0, 0.0, 400.0])
    img = cv2.projectPoints(obj, cv2.Rodrigues(truth.R)[0], truth.t, SKEWED, None)[0].reshape(-1, 2)
    off = img + np.array([[3.0, 4.0], [0.0, 0.0], [-1.0, 0.0], [0.0, 2.0]])
    assert np.allclose(_residuals(obj, off, truth, SKEWED), [5.0, 0.0, 1.0, 2.0], atol=1e-9)


# --- the prototype's method: one face, SOLVEPNP_ITERATIVE ---

def test_the_prototype_solves_on_its_largest_face_alone():
    truth = turned([0.4, 0.3, 0.0], [10.0, 0.0, 400.0])
    dets = detections(WRIST, truth)
    assert len(dets) >= 2
    got = PoseSolver(K, method="prototype").solve(WRIST, dets, 0)
    largest = max(dets, key=lambda d: cv2.contourArea(d.ideal.astype(np.float32)))
    assert got.faces == (largest.id,) and got.reproj_px < 1e-3
    assert angle_deg(got.pose.R, truth.R) < 0.05 and np.linalg.norm(got.pose.t - truth.t) < 0.1


# --- the single face's view limit holds for a tracked bracelet as for a flat marker ---

@pytest.mark.parametrize("beyond", [False, True])
def test_a_tracked_bracelet_on_one_face_is_reported_up_to_70_degrees_from_head_on(beyond):
    """Tracked where it is, then seen on one face 1 degree inside or outside the limit: a tracked fit
    from the last pose would fit that face well, and must still be refused beyond it."""
    start = turned([0.4, 0.3, 0.0], [10.0, 0.0, 400.0])
    limit = MAX_SINGLE_FACE_VIEW_DEG + (1.0 if beyond else -1.0)
    for deg in np.arange(120.0, 150.0, 0.02):  # turned about the bracelet's axis, face 2 passes the limit
        pose = Pose(start.R @ cv2.Rodrigues(np.array([np.radians(deg), 0.0, 0.0]))[0], start.t)
        if abs(view_angle_deg(WRIST.face(2), pose) - limit) < 0.05:
            break
    else:
        pytest.fail("face 2 does not reach the limit")
    solver = PoseSolver(K)
    assert len(solver.solve(WRIST, detections(WRIST, pose), 0).faces) >= 2  # the prior, where it is now
    moved = Pose(pose.R, pose.t + [0.5, 0.0, 0.0])
    got = solver.solve(WRIST, [d for d in detections(WRIST, moved) if d.id == 2], 25_000_000)
    if beyond:
        assert got is None
    else:
        assert got is not None and got.faces == (2,) and np.linalg.norm(got.pose.t - moved.t) < 0.5
