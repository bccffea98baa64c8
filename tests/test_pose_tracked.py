"""A tracked bracelet seen on two faces is refined from its last pose: the same answer as the full search."""

import numpy as np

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
