"""sigma_mm: corner noise through the PnP Jacobian and the reference transform, checked against Monte Carlo."""

import math

import cv2
import numpy as np
import pytest

from movitd.calibration import nominal_ov5647
from movitd.vision.geometry import Pose, bracelet_model, single_model
from movitd.vision.uncertainty import (in_reference_covariance, object_sigma_mm, pose_covariance,
                                       projection_jacobian, radius68, residual_sigma_px)

K = nominal_ov5647((1296, 972)).camera_matrix


def rot(axis, deg):
    return cv2.Rodrigues(np.asarray(axis, float) * math.radians(deg) / np.linalg.norm(axis))[0]


def project(obj, pose):
    uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(pose.R)[0], pose.t, K, None)
    return uv.reshape(-1, 2)


def monte_carlo_poses(obj, pose, sigma_px, n=600, seed=1):
    """Fit the pose to n noisy copies of the projected corners: (w, dt) samples in the module's model."""
    rng = np.random.default_rng(seed)
    clean = project(obj, pose)
    out = []
    for _ in range(n):
        img = clean + rng.normal(0, sigma_px, clean.shape)
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, cv2.Rodrigues(pose.R)[0], pose.t.reshape(3, 1).copy())
        R = cv2.Rodrigues(rvec)[0]
        w = cv2.Rodrigues(pose.R.T @ R)[0].ravel()  # R = R0 exp([w]x)
        out.append(np.concatenate([w, tvec.ravel() - pose.t]))
    return np.array(out)


BRACELET = bracelet_model("w", (1, 2, 3, 4, 5), 32)
POSE = Pose(rot([1, 0.3, 0.2], 70), np.array([40.0, -30.0, 450.0]))


def test_translation_columns_are_opencvs_projection_jacobian():
    obj = np.concatenate([f.corners for f in BRACELET.faces[:2]])
    _, jac = cv2.projectPoints(obj, cv2.Rodrigues(POSE.R)[0], POSE.t, K, None)
    np.testing.assert_allclose(projection_jacobian(obj, POSE, K)[:, 3:], jac[:, 3:6], rtol=1e-9, atol=1e-9)


def test_rotation_columns_match_a_numerical_derivative():
    obj = BRACELET.faces[0].corners
    j = projection_jacobian(obj, POSE, K)
    eps = 1e-6
    for a in range(3):
        w = np.zeros(3)
        w[a] = eps
        plus = project(obj, Pose(POSE.R @ cv2.Rodrigues(w)[0], POSE.t))
        minus = project(obj, Pose(POSE.R @ cv2.Rodrigues(-w)[0], POSE.t))
        np.testing.assert_allclose(j[:, a], ((plus - minus) / (2 * eps)).ravel(), rtol=1e-4, atol=1e-4)


def test_pose_covariance_matches_monte_carlo_on_projected_corners():
    faces = [f for f in BRACELET.faces if (POSE.R @ f.normal) @ -(POSE.R @ f.centre + POSE.t) > 0]
    obj = np.concatenate([f.corners for f in faces])
    predicted = pose_covariance(obj, POSE, K, 0.2)
    samples = monte_carlo_poses(obj, POSE, 0.2)
    sampled = np.cov(samples.T)
    # the standard deviations of all six agree within Monte Carlo's own scatter (600 samples: ~6 %)
    np.testing.assert_allclose(np.sqrt(np.diag(sampled)), np.sqrt(np.diag(predicted)), rtol=0.15)
    # and the origin's 68 % radius holds 68 % of the sampled origins
    r = radius68(predicted[3:, 3:])
    share = np.mean(np.linalg.norm(samples[:, 3:], axis=1) <= r)
    assert 0.62 < share < 0.74, share


def test_sigma_shrinks_with_more_faces_and_nearer_markers():
    ref = Pose(np.eye(3), np.array([0.0, 0.0, 400.0]))
    ref_cov = np.zeros((6, 6))
    one = object_sigma_mm(BRACELET.faces[0].corners, POSE, 0.2, ref, ref_cov, K)
    two = object_sigma_mm(np.concatenate([f.corners for f in BRACELET.faces[:2]]), POSE, 0.2, ref, ref_cov, K)
    near = object_sigma_mm(BRACELET.faces[0].corners, Pose(POSE.R, POSE.t * 0.6), 0.2, ref, ref_cov, K)
    assert two < 0.7 * one
    assert near < 0.6 * one
    # and it scales with the corner noise
    assert object_sigma_mm(BRACELET.faces[0].corners, POSE, 0.4, ref, ref_cov, K) == pytest.approx(2 * one)


def test_the_references_turn_enters_times_the_lever_arm():
    ref = Pose(np.eye(3), np.array([0.0, 0.0, 450.0]))
    ref_cov = np.diag([math.radians(0.5) ** 2] * 3 + [0.0] * 3)  # 0.5° per axis, no shift
    zero = np.zeros((3, 3))
    near = radius68(in_reference_covariance(ref, ref_cov, ref.t + [20.0, 0, 0], zero))
    far = radius68(in_reference_covariance(ref, ref_cov, ref.t + [200.0, 0, 0], zero))
    assert far == pytest.approx(10 * near, rel=1e-6)
    # a point 200 mm out, 0.5° about the two axes across the lever: 1.75 mm per axis
    assert far == pytest.approx(radius68(np.diag([0.0, 1.745, 1.745]) ** 2), rel=0.01)


@pytest.mark.parametrize("sd", [(1, 1, 1), (1, 0.3, 0.1), (3, 1, 0.5), (1, 1, 0)])
def test_radius68_holds_68_percent_of_gaussian_samples(sd):
    cov = np.diag(np.square(sd))
    rng = np.random.default_rng(3)
    e = rng.normal(size=(200_000, 3)) * sd
    share = np.mean(np.linalg.norm(e, axis=1) <= radius68(cov))
    assert share == pytest.approx(0.68, abs=0.02)  # measured 0.680-0.696


def test_residual_sigma_undoes_the_fit_shrinking_the_residual():
    obj = np.concatenate([f.corners for f in BRACELET.faces[:2]])
    rng = np.random.default_rng(5)
    clean = project(obj, POSE)
    est = []
    for _ in range(300):
        img = clean + rng.normal(0, 0.3, clean.shape)
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, cv2.Rodrigues(POSE.R)[0], POSE.t.reshape(3, 1).copy())
        res = project(obj, Pose(cv2.Rodrigues(rvec)[0], tvec.ravel())) - img
        est.append(residual_sigma_px(float(np.sqrt(np.mean(np.sum(res ** 2, axis=1)))), len(obj)) ** 2)
    assert math.sqrt(np.mean(est)) == pytest.approx(0.3, rel=0.05)


def test_a_flat_markers_origin_is_its_translation():
    m = single_model("s", "single", 7, 40)
    cov = pose_covariance(m.faces[0].corners, POSE, K, 0.2)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def flat_fits(sigma_px, n, seed=3):
    """A 50 mm single seen n times with corner noise sigma_px, through the daemon's own solver."""
    from movitd.vision.detect import Detection
    from movitd.vision.pose import PoseSolver
    m = single_model("s", "single", 7, 50)
    pose = Pose(rot([1, 0.2, 0], 155), np.array([30.0, -20.0, 450.0]))
    clean = project(m.faces[0].corners, pose)
    rng = np.random.default_rng(seed)
    solver = PoseSolver(K)
    fits = []
    for i in range(n):
        img = clean + rng.normal(0, sigma_px, clean.shape)
        fits.append(solver.solve(m, [Detection(7, img, img)], i * 25_000_000))
    return solver, fits, m


def test_a_flat_fit_reports_the_rms_corner_distance():
    _, fits, m = flat_fits(0.4, 1)
    f = fits[0]
    # the same measure as a bracelet's fit (cv2's IPPE error is per coordinate, 1/√2 of it)
    rng = np.random.default_rng(3)
    clean = project(m.faces[0].corners, Pose(rot([1, 0.2, 0], 155), np.array([30.0, -20.0, 450.0])))
    noisy = clean + rng.normal(0, 0.4, clean.shape)
    rms = float(np.sqrt(np.mean(np.sum((project(m.faces[0].corners, f.pose) - noisy) ** 2, axis=1))))
    assert f.reproj_px == pytest.approx(rms, rel=1e-6)


def test_the_pooled_corner_noise_finds_what_one_flat_fit_cannot():
    from movitd.vision.uncertainty import CornerNoise
    _, fits, _ = flat_fits(0.5, 200)
    one = [residual_sigma_px(f.reproj_px, 4) for f in fits]
    # a 4-corner fit leaves 2 dof: its own figure is below half the truth in about a fifth of frames
    assert 0.1 < np.mean(np.array(one) < 0.25) < 0.35
    noise = CornerNoise()  # (the reference's pools its fits so, vision/reference.py)
    for i, f in enumerate(fits):
        noise.add(f.reproj_px, 4, i * 25_000_000)
    assert noise.sigma_px == pytest.approx(0.5, rel=0.15)


def test_corner_sigma_weighs_prior_and_residual_by_their_degrees_of_freedom():
    from movitd.vision.uncertainty import PRIOR_DOF, CornerNoise, corner_sigma_px
    # two faces (8 corners, 10 dof) whose residual says 0.06 px, against the 0.05 px floor; motion blur adds nothing
    rms = 0.06 / residual_sigma_px(1.0, 8)
    s = corner_sigma_px([0.02, 0.03], rms, 8)
    assert s == pytest.approx(math.sqrt((PRIOR_DOF * 0.05 ** 2 + 10 * 0.06 ** 2) / (PRIOR_DOF + 10)))
    # one face with a lucky small residual leans on the camera's pooled noise
    noise = CornerNoise()
    for i in range(50):
        noise.add(0.5 / residual_sigma_px(1.0, 4), 4, i * 25_000_000)
    assert noise.sigma_px == pytest.approx(0.5)
    assert corner_sigma_px([], 0.01, 4, noise=noise) > 0.4
    assert corner_sigma_px([], 0.01, 4) < 0.05


def test_the_calibrations_rms_is_a_per_coordinate_floor():
    from movitd.vision.uncertainty import DEFAULT_SIGMA_PX, calibration_floor_px
    assert calibration_floor_px(0.847) == pytest.approx(0.599, abs=1e-3)  # per corner distance -> per coordinate
    assert calibration_floor_px(None) == DEFAULT_SIGMA_PX
    assert calibration_floor_px(0.02) == DEFAULT_SIGMA_PX


def test_the_kernels_sigmas_are_the_numpy_algebras(monkeypatch):
    from movitd.vision import edges, uncertainty
    if edges.compiled is None:
        pytest.skip("the compiled kernel (vision/kernels/) is not built here")
    rng = np.random.default_rng(7)
    faces = [np.concatenate([f.corners for f in BRACELET.faces[:k]]) for k in (1, 2, 3, 1)]
    poses = [Pose(rot(rng.normal(size=3), rng.uniform(20, 80)), np.array([rng.uniform(-150, 150),
                                                                         rng.uniform(-100, 100), rng.uniform(350, 600)]))
             for _ in faces]
    infos = [projection_jacobian(c, p, K).T @ projection_jacobian(c, p, K) for c, p in zip(faces, poses)]
    ref = Pose(rot([0.2, 1, 0.1], 160), np.array([10.0, 20.0, 420.0]))
    a = rng.normal(size=(6, 6)) * np.array([0.004] * 3 + [0.5] * 3)[:, None]  # rad, mm
    ref_cov = a @ a.T  # correlated, as a filtered reference's
    sigma_px = [0.08, 0.12, 0.3, 0.05]
    kernel = uncertainty.object_sigmas_mm(faces, poses, sigma_px, ref, ref_cov, K, infos)
    monkeypatch.setattr(uncertainty, "compiled", None)
    numpy = uncertainty.object_sigmas_mm(faces, poses, sigma_px, ref, ref_cov, K, infos)
    assert np.all(numpy > 0.1)
    np.testing.assert_allclose(kernel, numpy, rtol=1e-9)
    # a singular fit (a face seen edge-on pins nothing across it): the kernel declines, numpy's pseudo-inverse answers
    monkeypatch.setattr(uncertainty, "compiled", edges.compiled)
    flat = [np.zeros((6, 6))] + infos[1:]
    assert np.all(np.isfinite(uncertainty.object_sigmas_mm(faces, poses, sigma_px, ref, ref_cov, K, flat)))
    # a NaN in a fit: NaN (the record then carries no sigma_mm), never a radius of 0 claiming certainty
    broken = [infos[0].copy()] + infos[1:]
    broken[0][0, 1] = broken[0][1, 0] = np.nan
    out = uncertainty.object_sigmas_mm(faces, poses, sigma_px, ref, ref_cov, K, broken)
    assert np.isnan(out[0]) and np.all(np.isfinite(out[1:]))
    monkeypatch.setattr(uncertainty, "compiled", None)
    np.testing.assert_allclose(out, uncertainty.object_sigmas_mm(faces, poses, sigma_px, ref, ref_cov, K, broken))
