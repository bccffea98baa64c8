"""How far off a position may be: corner noise propagated through the pose and the reference transform.

Perturbation model (used by the reference filter too): an object pose R, t (object -> camera) is
off by a small rotation w in the *object's* frame and a shift dt, R = R0·exp([w]×), t = t0 + dt.
A corner X of the object projects to u(w, dt); with every corner coordinate off by independent
noise of sigma_px, the Gauss-Newton covariance of (w, dt) is sigma_px²·(JᵀJ)⁻¹ (J the 2N×6
projection Jacobian). An object's reported point is its frame origin, which in the camera is t:
its covariance is the dt block.

In the reference frame p_ref = R_refᵀ (p_cam − t_ref); to first order
    d p_ref = R_refᵀ d p_cam − R_refᵀ d t_ref + [p_ref]× w_ref,
so the reference's orientation error w_ref enters times the lever arm |p_ref|.

sigma_mm is the radius of the sphere that holds the true position with 68 % probability under that
3-D Gaussian (not a per-axis sigma: for an isotropic error it is 1.88 per-axis sigmas).
"""

from __future__ import annotations

import math

import numpy as np

from .edges import compiled
from .geometry import Pose

P68_Z = 0.46770  # standard normal quantile of 0.68
PRIOR_DOF = 4.0  # degrees of freedom the a-priori corner noise is worth against a fit's residual
DEFAULT_SIGMA_PX = 0.05  # corner noise floor, 1 sigma per coordinate (bench/bench_accuracy.py: 60-80 % within 1 sigma)


def projection_jacobian(obj: np.ndarray, pose: Pose, k: np.ndarray) -> np.ndarray:
    """d(pixels)/d(w, dt), (2N, 6), for the object-frame rotation perturbation of the module doc."""
    obj = np.asarray(obj, dtype=np.float64)
    return _jacobians(obj[None], np.ones((1, len(obj))), pose.R[None], np.asarray(pose.t, np.float64)[None], k)[0]


def _jacobians(obj: np.ndarray, mask: np.ndarray, R: np.ndarray, t: np.ndarray, k: np.ndarray) -> np.ndarray:
    """projection_jacobian of m objects at once: corners (m, n, 3) weighted by mask (m, n, 0 for padding),
    poses R (m, 3, 3), t (m, 3) -> (m, 2n, 6)."""
    p = obj @ R.transpose(0, 2, 1) + t[:, None, :]  # (m, n, 3) camera frame
    z = p[..., 2]
    fx, fy = k[0, 0], k[1, 1]
    du = np.zeros(p.shape[:2] + (2, 3))  # d(pixels)/d(camera point)
    du[..., 0, 0] = fx / z
    du[..., 0, 2] = -fx * p[..., 0] / z ** 2
    du[..., 1, 1] = fy / z
    du[..., 1, 2] = -fy * p[..., 1] / z ** 2
    du *= mask[..., None, None]
    # dp/dw = -R0 [X]x, computed as R0 @ skew(X)ᵀ for all X at once
    sk = np.zeros(p.shape[:2] + (3, 3))
    sk[..., 0, 1], sk[..., 0, 2] = -obj[..., 2], obj[..., 1]
    sk[..., 1, 0], sk[..., 1, 2] = obj[..., 2], -obj[..., 0]
    sk[..., 2, 0], sk[..., 2, 1] = -obj[..., 1], obj[..., 0]
    return np.concatenate([du @ (-R[:, None] @ sk), du], axis=-1).reshape(len(obj), -1, 6)


def pose_covariance(obj: np.ndarray, pose: Pose, k: np.ndarray, sigma_px: float) -> np.ndarray:
    """6x6 covariance of (w, dt) for corners `obj` with independent pixel noise sigma_px."""
    j = projection_jacobian(obj, pose, k)
    return covariance_of(j.T @ j, sigma_px)


def covariance_of(info: np.ndarray, sigma_px: float | np.ndarray) -> np.ndarray:
    """6x6 covariance of (w, dt) from JᵀJ (the fit's own, vision/pose.refine_lm gives it) and the corner
    noise; or a stack of them, (m, 6, 6) with m noises."""
    if compiled is not None and info.shape == (6, 6) and isinstance(sigma_px, float):
        out = np.empty((6, 6))
        if compiled.inverse6(np.ascontiguousarray(info, np.float64), out):  # np.linalg.inv's wrapper costs 30x more
            out *= sigma_px * sigma_px
            return out
    scale = (np.asarray(sigma_px, dtype=np.float64) ** 2)[..., None, None]
    try:
        return scale * np.linalg.inv(info)  # a fifth of pinv's cost; 4+ corners pin all 6 down
    except np.linalg.LinAlgError:
        return scale * np.linalg.pinv(info, rcond=1e-12)


def in_reference_covariance(ref: Pose, ref_cov: np.ndarray, point_cam: np.ndarray,
                            point_cov_cam: np.ndarray) -> np.ndarray:
    """3x3 covariance of a camera-frame point expressed in the reference frame (module doc)."""
    return _in_reference(ref, ref_cov, np.asarray(point_cam, dtype=np.float64)[None], point_cov_cam[None])[0]


def _in_reference(ref: Pose, ref_cov: np.ndarray, points: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """in_reference_covariance of m points (m, 3) with covariances (m, 3, 3) at once."""
    rt = ref.R.T
    p_ref = (points - ref.t) @ ref.R  # rows: R_refᵀ (p - t_ref)
    a = np.zeros((len(points), 3, 6))  # d p_ref / d (w_ref, dt_ref) = [skew(p_ref), -R_refᵀ]
    a[:, 0, 1], a[:, 0, 2] = -p_ref[:, 2], p_ref[:, 1]
    a[:, 1, 0], a[:, 1, 2] = p_ref[:, 2], -p_ref[:, 0]
    a[:, 2, 0], a[:, 2, 1] = -p_ref[:, 1], p_ref[:, 0]
    a[:, :, 3:] = -rt
    return rt @ covs @ ref.R + a @ ref_cov @ a.transpose(0, 2, 1)


def radius68(cov: np.ndarray) -> float:
    """Radius of the sphere holding 68 % of a zero-mean Gaussian with covariance `cov`.

    |e|² = Σ λ_i z_i², a weighted chi-square; it is matched to a scaled chi-square (same mean and
    variance, Satterthwaite) whose quantile comes from Wilson-Hilferty. Holds 68-70 % in Monte Carlo
    from isotropic to one-axis-dominant errors (tests/test_uncertainty.py).
    """
    return float(radii68(np.asarray(cov, dtype=np.float64)[None])[0])


def residual_sigma_px(rms_px: float, n_corners: int) -> float:
    """Per-coordinate corner noise implied by a pose fit's RMS corner distance (2N coordinates, 6 fitted)."""
    dof = 2 * n_corners - 6
    return rms_px * math.sqrt(n_corners / dof) if dof > 0 else 0.0


class CornerNoise:
    """The camera's corner noise over the last seconds, pooled from every fit's residual.

    One flat marker's fit leaves 2 degrees of freedom: its residual alone says little (a chi-square
    with 2 dof is below half its mean a fifth of the time). The noise is a property of the camera,
    its gain and its compression rather than of one marker, so the sums of squared residuals and of
    dof of all fits are pooled, forgotten with time constant `memory_s`. On the real test video
    this is 0.5-0.6 px, ten times the render's floor; Detection.sigma_px does not see it.
    """

    def __init__(self, memory_s: float = 2.0):
        self.memory_s = memory_s
        self.ssr = 0.0  # px², forgotten
        self.dof = 0.0  # forgotten
        self._t_ns: int | None = None

    def reset(self) -> None:
        self.ssr, self.dof, self._t_ns = 0.0, 0.0, None

    def add(self, rms_px: float, n_corners: int, t_ns: int) -> None:
        """A fit of n_corners (6 pose parameters) that left an RMS corner distance of rms_px."""
        dof = 2 * n_corners - 6
        if dof <= 0 or not math.isfinite(rms_px):
            return
        if self._t_ns is not None and t_ns > self._t_ns:
            keep = math.exp(-(t_ns - self._t_ns) * 1e-9 / self.memory_s)
            self.ssr, self.dof = keep * self.ssr, keep * self.dof
        self._t_ns = t_ns if self._t_ns is None else max(t_ns, self._t_ns)
        self.ssr += rms_px * rms_px * n_corners  # sum of squared corner distances
        self.dof += dof

    @property
    def sigma_px(self) -> float:
        """Pooled per-coordinate corner noise, 0 before any fit."""
        return math.sqrt(self.ssr / self.dof) if self.dof > 0 else 0.0


def corner_sigma_px(detector_sigmas: list[float | None], rms_px: float | None, n_corners: int,
                    floor_px: float = DEFAULT_SIGMA_PX, noise: CornerNoise | None = None) -> float:
    """Corner noise for one object's fit, 1 sigma per coordinate: the a-priori figure and the fit's
    own residual, each weighted by the degrees of freedom behind it.

    A priori: the camera's pooled noise (`noise`), the detector's edge-fit figure or `floor_px`
    (the camera model's own, calibration_floor_px), whichever is largest. That is worth PRIOR_DOF
    degrees of freedom; the residual of a fit over N corners measures this object's noise with
    2N - 6 (the scaled-inverse-chi-square update of the prior). One face (2 dof) leans on the
    prior; a bracelet seen on two faces (10 dof) mostly on what it measured.

    Motion blur adds nothing: an edge smeared evenly by the motion is fitted at its mid-exposure
    place (the record's instant), and what the smear costs in noise is in the edge fit's scatter
    and in the residual. On the rendered scenes the corner error's median stays at 0.065-0.077 px
    from 0 to 2.5 px of blur, where an allowance of 0.15 px per px of blur asked for 0.05-0.25 px
    and made one-face limbs twice too cautious.
    """
    measured = [s for s in detector_sigmas if s is not None]
    edges = math.sqrt(sum(s * s for s in measured) / len(measured)) if measured else 0.0
    pooled = noise.sigma_px if noise is not None else 0.0
    prior_sq = max(floor_px, edges, pooled) ** 2
    dof = max(2 * n_corners - 6, 0)
    residual = residual_sigma_px(rms_px or 0.0, n_corners)
    return math.sqrt((PRIOR_DOF * prior_sq + dof * residual * residual) / (PRIOR_DOF + dof))


def calibration_floor_px(rms_px: float | None) -> float:
    """Corner noise floor of a camera, 1 sigma per coordinate, from its calibration's reprojection RMS.

    The RMS (OpenCV's calibrateCamera and its sample's avg_reprojection_error) is per corner
    *distance*, sqrt(dx² + dy²): per coordinate it is 1/√2 of that. It is what the camera model
    leaves over a whole board: errors smooth across the image (the lens model's, a sheet not flat)
    that one small marker's pose absorbs and its 4-corner residual never shows. On the real test
    video (0.847 px RMS: 0.60 px) still frames leave 0.5-0.7 px on a fit of all six markers, while
    the edge fits say 0.09 px. No calibration (the nominal camera): DEFAULT_SIGMA_PX.
    """
    if rms_px is None or not math.isfinite(rms_px) or rms_px <= 0:
        return DEFAULT_SIGMA_PX
    return max(DEFAULT_SIGMA_PX, rms_px / math.sqrt(2.0))


def object_sigma_mm(corners: np.ndarray, pose: Pose, sigma_px: float, ref: Pose, ref_cov: np.ndarray,
                    k: np.ndarray) -> float:
    """sigma_mm of an object's origin in the reference frame: its own pose noise plus the reference's."""
    return float(object_sigmas_mm([corners], [pose], [sigma_px], ref, ref_cov, k)[0])


def object_sigmas_mm(corners: list[np.ndarray], poses: list[Pose], sigma_px: list[float], ref: Pose,
                     ref_cov: np.ndarray, k: np.ndarray, infos: list[np.ndarray | None] | None = None) -> np.ndarray:
    """object_sigma_mm for several objects at once (one frame's limbs and singles).

    The same algebra as pose_covariance, in_reference_covariance and radius68, batched over the
    objects (their corners padded to the longest with zero weight): a few dozen array calls for the
    frame instead of as many per object. `infos`: each fit's own JᵀJ (vision/pose.refine_lm), when
    every object has one: then no Jacobian is built here at all.
    """
    t = np.array([p.t for p in poses], dtype=np.float64)
    if infos is not None and all(i is not None for i in infos):
        info = np.array(infos)
    else:
        info = _information(corners, poses, t, k)
    sigma = np.asarray(sigma_px, dtype=np.float64)
    if compiled is not None:
        # the same algebra in one call (17 against 162 us a frame on the bench frames' four limbs);
        # False: an information matrix is singular, which the pseudo-inverse below handles
        out = np.empty(len(poses))
        if compiled.sigmas68(info, sigma * sigma, t, np.ascontiguousarray(ref.R, np.float64),
                             np.ascontiguousarray(ref.t, np.float64), np.ascontiguousarray(ref_cov, np.float64),
                             P68_Z, out):
            return out
    cov_t = covariance_of(info, sigma)[:, 3:, 3:]
    return radii68(_in_reference(ref, ref_cov, t, cov_t))


def _information(corners: list[np.ndarray], poses: list[Pose], t: np.ndarray, k: np.ndarray) -> np.ndarray:
    """JᵀJ (m, 6, 6) of each object's corners at its pose, the corners padded to the longest with zero weight."""
    n = max(len(c) for c in corners)
    obj = np.zeros((len(corners), n, 3))
    mask = np.zeros((len(corners), n))
    for i, c in enumerate(corners):
        obj[i, :len(c)] = c
        mask[i, :len(c)] = 1.0
    j = _jacobians(obj, mask, np.array([p.R for p in poses]), t, k)
    return j.transpose(0, 2, 1) @ j


def radii68(cov: np.ndarray) -> np.ndarray:
    """radius68 of each covariance in a stack (m, 3, 3) (a zero covariance: radius 0; one with a NaN: NaN,
    never a radius that claims certainty).

    Σλ and Σλ² are the trace and the sum of the squared entries (of the symmetrized matrix): no
    eigenvalues needed."""
    sym = 0.5 * (cov + cov.transpose(0, 2, 1))
    s1, s2 = np.trace(sym, axis1=1, axis2=2), (sym * sym).sum(axis=(1, 2))
    ok = (s1 > 0.0) & (s2 > 0.0)
    s1s, s2s = np.where(ok, s1, 1.0), np.where(ok, s2, 1.0)
    scale, dof = s2s / s1s, s1s * s1s / s2s
    h = 2.0 / (9.0 * dof)
    q = dof * (1.0 - h + P68_Z * np.sqrt(h)) ** 3
    return np.where(ok, np.sqrt(scale * np.maximum(q, 0.0)), np.where(np.isnan(s1) | np.isnan(s2), np.nan, 0.0))
