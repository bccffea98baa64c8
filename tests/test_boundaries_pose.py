"""PoseSolver's limits, just inside and just outside: the prior's age (PRIOR_MAX_AGE_NS), the
single face's view angle (MAX_SINGLE_FACE_VIEW_DEG) and the reprojection error's unit (the RMS
corner distance, as every other fit reports it)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from movitd.vision.geometry import Pose, single_model
from movitd.vision.pose import (MAX_SINGLE_FACE_VIEW_DEG, PRIOR_MAX_AGE_NS, PoseSolver, angle_deg, ippe_candidates,
                                view_angle_deg)

from test_reference import K, detections

SMALL = single_model("s", "single", 7, 20.0)  # 37 px at 700 mm: the planar ambiguity at its worst


def pose_about(deg: float, axis=(1.0, 0.0, 0.0), t=(20.0, -10.0, 700.0)) -> Pose:
    R = cv2.Rodrigues(np.radians(deg) * np.array(axis))[0] @ np.diag([1.0, -1.0, -1.0])
    return Pose(R, np.array(t))


def test_the_prior_is_half_a_second():
    assert PRIOR_MAX_AGE_NS == 500_000_000


@pytest.mark.parametrize("age_ns, nearest_prior", [(PRIOR_MAX_AGE_NS, True), (PRIOR_MAX_AGE_NS + 1, False),
                                                   (-PRIOR_MAX_AGE_NS, True), (-PRIOR_MAX_AGE_NS - 1, False)])
def test_an_ambiguous_face_follows_a_prior_up_to_half_a_second_old_and_its_best_fit_beyond(age_ns, nearest_prior):
    """Seed 10's noise makes the solution further from the prior fit a little better (measured)."""
    clear = pose_about(30.0)  # the first frame: no ambiguity
    dets = detections(SMALL, pose_about(5.0), 0.3, np.random.default_rng(10))
    (e0, best), (e1, other) = ippe_candidates(20.0, dets[0].ideal, K)[:2]
    assert e0 < e1 < 2 * e0 and angle_deg(other.R, clear.R) < angle_deg(best.R, clear.R)
    solver = PoseSolver(K)
    t0 = 10 * PRIOR_MAX_AGE_NS
    assert angle_deg(solver.solve(SMALL, detections(SMALL, clear), t0).pose.R, clear.R) < 0.01
    got = solver.solve(SMALL, dets, t0 + age_ns)
    assert angle_deg(got.pose.R, (other if nearest_prior else best).R) < 1e-6


@pytest.mark.parametrize("deg, seen", [(MAX_SINGLE_FACE_VIEW_DEG - 1.0, True), (MAX_SINGLE_FACE_VIEW_DEG + 1.0, False)])
def test_a_single_face_is_reported_up_to_70_degrees_from_head_on(deg, seen):
    model = single_model("s", "single", 7, 60.0)
    pose = pose_about(deg, axis=(0.0, 1.0, 0.0), t=(0.0, 0.0, 500.0))
    assert view_angle_deg(model.faces[0], pose) == pytest.approx(deg, abs=0.01)
    got = PoseSolver(K).solve(model, detections(model, pose), 0)
    assert (got is not None) is seen
    if seen:
        assert angle_deg(got.pose.R, pose.R) < 0.1


def test_a_flat_faces_reprojection_error_is_the_rms_corner_distance():
    model = single_model("s", "single", 7, 60.0)
    dets = detections(model, pose_about(30.0, t=(0.0, 0.0, 450.0)), 0.5, np.random.default_rng(3))
    got = PoseSolver(K).solve(model, dets, 0)
    proj = cv2.projectPoints(model.faces[0].corners, cv2.Rodrigues(got.pose.R)[0], got.pose.t, K, None)[0]
    rms = float(np.sqrt((np.linalg.norm(proj.reshape(-1, 2) - dets[0].ideal, axis=1) ** 2).mean()))
    assert got.reproj_px == pytest.approx(rms, rel=1e-6) and got.faces == (7,)


def test_no_detections_no_pose():
    assert PoseSolver(K).solve(SMALL, [], 0) is None


def test_a_tracked_bracelets_reprojection_error_is_the_rms_corner_distance():
    from movitd.vision.geometry import bracelet_model

    wrist = bracelet_model("left_wrist", (1, 2, 3, 4, 5), 32.0, None, 0.0)
    solver = PoseSolver(K)
    rng = np.random.default_rng(5)
    R = cv2.Rodrigues(np.array([0.4, 0.3, 0.0]))[0] @ np.diag([1.0, -1.0, -1.0])
    for i, t in enumerate((np.array([10.0, 0.0, 400.0]), np.array([11.0, 0.0, 400.0]))):
        dets = detections(wrist, Pose(R, t), 0.3, rng)
        got = solver.solve(wrist, dets, i * 25_000_000)
    assert len(got.faces) >= 2
    obj = np.concatenate([wrist.face(f).corners for f in got.faces])
    img = np.concatenate([d.ideal for d in dets if d.id in got.faces])
    proj = cv2.projectPoints(obj, cv2.Rodrigues(got.pose.R)[0], got.pose.t, K, None)[0].reshape(-1, 2)
    rms = float(np.sqrt((np.linalg.norm(proj - img, axis=1) ** 2).mean()))
    assert got.reproj_px == pytest.approx(rms, rel=1e-3)


@pytest.mark.parametrize("corner", [0, 1, 2, 3])
def test_a_tracked_bracelet_drops_a_face_with_a_corner_20_px_off(corner):
    """Its face's residuals sum past 4 px: not taken from the tracked fit; the full search drops the face."""
    from movitd.vision.detect import Detection
    from movitd.vision.geometry import bracelet_model

    wrist = bracelet_model("left_wrist", (1, 2, 3, 4, 5), 32.0, None, 0.0)
    R = cv2.Rodrigues(np.array([0.4, 0.3, 0.0]))[0] @ np.diag([1.0, -1.0, -1.0])
    t = np.array([10.0, 0.0, 400.0])
    solver = PoseSolver(K)
    assert solver.solve(wrist, detections(wrist, Pose(R, t)), 0).faces == (1, 2)
    moved = Pose(R, t + [1.0, 0.0, 0.0])
    dets = detections(wrist, moved)
    img = dets[0].ideal.copy()
    img[corner] += [20.0, 0.0]
    dets[0] = Detection(dets[0].id, img, img)
    got = solver.solve(wrist, dets, 25_000_000)
    assert got.faces == (2,) and np.linalg.norm(got.pose.t - moved.t) < 0.01
