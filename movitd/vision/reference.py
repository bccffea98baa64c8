"""The reference pose over time: every limb position is measured against it, so it must not jump.

A flat marker has two poses that explain its four corners almost equally well when it is small or
seen head-on (the planar ambiguity). Choosing by the previous frame alone keeps a wrong choice once
it is made (on a real 18-marker video 8 of 101 frames moved every position 42-58 mm that way). So:

- Flip test over a longer history: the two solutions are followed as two hypotheses, each frame's
  pair assigned to them by nearest rotation, and each hypothesis keeps an exponentially forgotten
  sum of its reprojection chi-square (time constant `evidence_s`). The one with the smaller sum is
  the reference. One frame in which the wrong pose happens to fit better no longer wins.
- Checks on every new pose: a fit that leaves more than `max_reproj_px` or `reproj_ratio` times the
  recent typical RMS (4 points of one marker, or one face of a body) means a corner is off; a pose
  that turned further from the last accepted one than `max_rate_deg_s` plus its measured turn rate
  plus the noise allows is inconsistent. Either way the frame's reference is rejected.
- Filter: accepted poses go through a constant-velocity filter on rotation and translation whose
  steady-state gains come from each fit's own noise and the accelerations the back can have
  (`turn_accel_deg_s2`, `accel_mm_s2`); on the rendered scenes it changes little, because the
  flat reference's orientation error there is mostly a bias, not noise.
- Hold: a missed or rejected reference is replaced by the last accepted pose for at most `hold_ms`,
  and only while it would have moved less than `hold_turn_deg` / `hold_shift_mm` at its measured
  rate (a handheld camera moves the reference fast: the old pose then stands for nothing); it is
  reported held, with its age, and its covariance grows with the age. Beyond that the reference is
  invalid; a measurement that keeps failing the consistency check for that long is taken as the
  new truth (the history is what was wrong).
- A new start (nothing accepted within the hold) is taken at once when its other solution fits
  `NEW_START_RATIO` times worse; an ambiguous one waits for the next frame to agree with it.
- A reference body (tent, board) is solved jointly over its visible faces, which settles the
  ambiguity by construction; with one face in view it is a flat marker again.

The covariance uses vision/uncertainty.py's perturbation model (object-frame rotation, then shift).
What the filter and the checks use is the fit's own noise (the residual and the edge fits), as
before. What is reported (ReferenceEstimate.cov, so every sigma_mm) adds what that misses: the
filter's lag when its innovations show a worse prediction than its model assumes (_smooth), and an
error that no residual of the reference shows and no filtering averages, because it repeats from
frame to frame: the camera model's floor (`floor_px`, from the calibration's RMS). A rolling
shutter's skew of a moving reference, which was such an error too, is taken out of its corners
before they get here (vision/shutter.py).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from .detect import Detection
from .edges import FOCAL_CENTRE, compiled
from .geometry import Pose, RigidModel
from .pose import FULL_LM, IPPE_SEED_LM, angle_deg, face_to_object, ippe_candidates, refine_lm, rotation_of, view_angle_deg
from .uncertainty import DEFAULT_SIGMA_PX, CornerNoise, corner_sigma_px, covariance_of

FORGET_S = 1.0  # a gap this long in the reference ends the flip test's history
NEW_START_RATIO = 4.0  # a new start is taken at once when the other solution fits this much worse
RATE_WINDOW_S = 0.15  # the reference's turn rate and speed are measured over this span


@dataclass(frozen=True)
class ReferenceOptions:
    hold_ms: float = 250.0  # longest a missed or rejected reference is held (10 frames at 40 fps)
    hold_turn_deg: float = 2.0  # ... and only while it turns less than this in the time held
    hold_shift_mm: float = 5.0  # ... and moves less than this (at its last measured speed)
    max_reproj_px: float = 0.8  # RMS over one face's 4 corners; normal < 0.25, a corner 3+ px off > 0.8
    reproj_ratio: float = 3.0  # ... or over this many times the recent typical RMS (soft or compressed video)
    max_rate_deg_s: float = 180.0  # fastest the reference turns against the camera (beyond its measured rate)
    gate_min_deg: float = 3.0  # consistency slack beyond the rate and the noise
    evidence_s: float = 1.0  # time constant of the flip test's memory
    sigma_px: float = DEFAULT_SIGMA_PX  # corner noise floor; Detection.sigma_px is used when larger
    max_view_deg: float = 75.0  # a face seen more obliquely pins nothing down
    smooth: bool = True  # filter the pose over time (constant velocity); False = each frame's own fit
    turn_accel_deg_s2: float = 400.0  # 1 sigma angular acceleration of the reference against the camera
    accel_mm_s2: float = 2000.0  # 1 sigma acceleration
    # reported covariance only (never the filter or the checks):
    floor_px: float | None = None  # the camera model's corner noise (uncertainty.calibration_floor_px); None: sigma_px


@dataclass(frozen=True)
class ReferenceEstimate:
    pose: Pose  # reference -> camera
    cov: np.ndarray  # 6x6 over (w, dt), uncertainty.py's model
    reproj_px: float  # RMS of the fit (of the pose's own frame when held)
    faces: tuple[int, ...]
    held: bool = False
    age_ms: float = 0.0


@dataclass(frozen=True)
class _Motion:
    """The filter's state: R (9, row-major), t (3), omega (3, rad/s, camera frame), v (3, mm/s) in one
    array (the kernel's layout), and its time."""
    state: np.ndarray
    t_ns: int


def _psd_part(m: np.ndarray) -> np.ndarray | None:
    """The positive semi-definite part of a symmetric 3x3 matrix (its negative eigenvalues set to 0),
    or None when that is zero: the matrix is negative semi-definite (every principal minor of -m is
    >= 0), which is tested first in plain floats (the eigendecomposition costs ~10 us a call, and a
    filter whose innovations agree with its model has nothing to add, frame after frame)."""
    (a, b, c), (_, d, e), (_, _, f) = (-0.5 * (m + m.T)).tolist()
    if a >= 0 and d >= 0 and f >= 0 and a * d >= b * b and a * f >= c * c and d * f >= e * e \
            and a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d) >= 0:
        return None
    lam, vec = np.linalg.eigh(0.5 * (m + m.T))
    return (vec * np.clip(lam, 0.0, None)) @ vec.T


def _smooth_step(motion: np.ndarray, dt: float, pose_R: np.ndarray, pose_t: np.ndarray, cov: np.ndarray,
                 gains: np.ndarray, innovations: np.ndarray, out_motion: np.ndarray, filtered: np.ndarray,
                 reported: np.ndarray) -> None:
    """ReferenceTracker._smooth's step once the filter runs, in numpy (the kernel's smooth_step without
    it): `motion` (R, t, omega, v) and `innovations` (weight, turn turnᵀ, shift shiftᵀ) in their packed
    layouts, `gains` (turn acceleration rad/s², acceleration mm/s², the innovations' keep this step);
    `innovations` is updated in place, the rest written to the out arrays."""
    m_R, m_t, m_w, m_v = motion[:9].reshape(3, 3), motion[9:12], motion[12:15], motion[15:18]
    r_pred = rotation_of(m_w * dt) @ m_R
    t_pred = m_t + m_v * dt
    turn = cv2.Rodrigues(pose_R @ r_pred.T)[0].ravel()  # camera frame
    shift = pose_t - t_pred
    var = cov.diagonal().tolist()
    sd_w = math.sqrt(max(sum(var[:3]) / 3.0, 1e-12))
    sd_t = math.sqrt(max(sum(var[3:]) / 3.0, 1e-12))
    a_w, b_w = _alpha_beta(float(gains[0]) * dt * dt / sd_w)
    a_t, b_t = _alpha_beta(float(gains[1]) * dt * dt / sd_t)
    out_motion[:9] = (rotation_of(a_w * turn) @ r_pred).ravel()
    out_motion[9:12] = t_pred + a_t * shift
    out_motion[12:15] = m_w + b_w * turn / dt
    out_motion[15:18] = m_v + b_t * shift / dt
    d = np.array([math.sqrt(a_w)] * 3 + [math.sqrt(a_t)] * 3)  # steady-state posterior = alpha x measured
    filtered[:] = cov * np.outer(d, d)
    # the innovations' covariance over the last second, against the model's R / (1 - alpha)
    keep = float(gains[2])
    innovations[0] = keep * innovations[0] + 1.0
    innovations[1:10] = keep * innovations[1:10] + np.outer(turn, turn).ravel()
    innovations[10:19] = keep * innovations[10:19] + np.outer(shift, shift).ravel()
    w_sum, c_w, c_t = innovations[0], innovations[1:10].reshape(3, 3), innovations[10:19].reshape(3, 3)
    r_w = pose_R @ cov[:3, :3] @ pose_R.T  # the rotation block in the camera frame, where `turn` is
    reported[:] = filtered
    lag_w = _psd_part(c_w / w_sum - r_w / (1.0 - a_w))
    lag_t = _psd_part(c_t / w_sum - cov[3:, 3:] / (1.0 - a_t))
    if lag_w is not None:
        reported[:3, :3] += (1.0 - a_w) ** 2 * pose_R.T @ lag_w @ pose_R
    if lag_t is not None:
        reported[3:, 3:] += (1.0 - a_t) ** 2 * lag_t


def _alpha_beta(index: float) -> tuple[float, float]:
    """Steady-state gains of a constant-velocity Kalman filter for Kalata's tracking index
    (process acceleration x dt² / measurement noise)."""
    r = (4.0 + index - math.sqrt(8.0 * index + index * index)) / 4.0
    alpha = 1.0 - r * r
    return alpha, 2.0 * (2.0 - alpha) - 4.0 * math.sqrt(1.0 - alpha)


@dataclass
class _Hypothesis:
    pose: Pose
    score: float = 0.0  # forgotten chi-square sum


@dataclass
class _Fit:
    pose: Pose
    ssr: float  # sum of squared residuals, px²
    n: int  # corners
    faces: tuple[int, ...]
    worst_face_px: float  # largest per-face RMS
    info: np.ndarray  # JᵀJ at the pose (uncertainty.py's model): its covariance is sigma² (JᵀJ)⁻¹

    @property
    def rms(self) -> float:
        return math.sqrt(self.ssr / max(self.n, 1))


class ReferenceTracker:
    """Per-frame reference pose with a flip test over a history, consistency checks and a hold."""

    def __init__(self, model: RigidModel, camera_matrix: np.ndarray, options: ReferenceOptions = ReferenceOptions()):
        self.model = model
        self.camera_matrix = np.asarray(camera_matrix, dtype=np.float64)
        self.options = options
        self._kc = self.camera_matrix.take(FOCAL_CENTRE)  # the kernel's intrinsics
        self._max_view_cos = math.cos(math.radians(options.max_view_deg))
        # each face's size, rotation, centre and corners as the kernel reads them (_flat_fits)
        self._faces = {f.id: (float(f.size), np.ascontiguousarray(f.rotation, np.float64),
                              np.ascontiguousarray(f.centre, np.float64), np.ascontiguousarray(f.corners, np.float64))
                       for f in model.faces}
        self._hyp: list[_Hypothesis] = []
        self._accepted: ReferenceEstimate | None = None
        self._t_accepted = 0
        self._t_last: int | None = None
        self._tentative: tuple[_Fit, int] | None = None  # a pose not yet confirmed by the next frame
        self._recent: deque[tuple[int, Pose, float]] = deque()  # accepted (t, pose, rms) of the last second
        self._rate_span: deque[tuple[int, Pose, float]] = deque()  # ... of the last RATE_WINDOW_S (_measured_rate)
        self._rate = (0.0, 0.0)  # measured turn (deg/s) and speed (mm/s) of the reference
        self.last: ReferenceEstimate | None = None  # what the latest update returned
        self._motion: _Motion | None = None
        self.noise = CornerNoise()  # the reference's corner noise over its recent fits
        self._gate_cov: np.ndarray | None = None  # the accepted pose's covariance from its fit's own noise (the checks')
        # the filter's innovations over the last second: forgotten weight, sums of turn turnᵀ and shift shiftᵀ
        # (3x3, row-major), in one array (the kernel's layout)
        self._innovations = np.zeros(19)

    def reset(self) -> None:
        self._hyp.clear()
        self._recent.clear()
        self._rate_span.clear()
        self._accepted, self._t_last, self._tentative = None, None, None
        self._rate = (0.0, 0.0)
        self._motion = None
        self.noise.reset()
        self._gate_cov = None

    # -- the per-frame step ------------------------------------------------------------------

    def update(self, detections: list[Detection], t_ns: int) -> ReferenceEstimate | None:
        """This frame's reference (measured or held), or None when there is none to trust."""
        self.last = self._update(detections, t_ns)
        return self.last

    def _update(self, detections: list[Detection], t_ns: int) -> ReferenceEstimate | None:
        o = self.options
        dt = 0.0 if self._t_last is None else max((t_ns - self._t_last) * 1e-9, 0.0)
        self._t_last = t_ns
        if dt > FORGET_S:
            self._hyp.clear()  # after so long the hypotheses say nothing
        fits = self._candidates(detections)
        sigma = max([o.sigma_px] + [d.sigma_px for d in detections if d.sigma_px is not None])
        chosen = self._flip_test(fits, dt, sigma) if fits else None
        decisive = len(fits) == 1 or (bool(fits) and fits[1].ssr > NEW_START_RATIO * max(fits[0].ssr, fits[0].n * sigma ** 2))
        if chosen is None or chosen.worst_face_px > self._reproj_limit():
            return self._held(t_ns)  # missed, or a corner is off and the pose is bent by it
        a = self._accepted
        if a is not None and (t_ns - self._t_accepted) * 1e-6 <= o.hold_ms:
            if self._consistent(chosen, a.pose, self._gate_cov, t_ns - self._t_accepted):
                return self._accept(chosen, t_ns, detections)
            self._tentative = (chosen, t_ns)
            return self._held(t_ns)
        # nothing recent to judge it by: an ambiguous new start must be confirmed by the next frame
        if decisive and chosen is fits[0]:
            return self._accept(chosen, t_ns, detections)
        tent = self._tentative
        self._tentative = (chosen, t_ns)
        if tent is not None and (t_ns - tent[1]) * 1e-6 <= o.hold_ms:
            if self._consistent(chosen, tent[0].pose, covariance_of(tent[0].info, sigma), t_ns - tent[1]):
                return self._accept(chosen, t_ns, detections)
        return self._held(t_ns)

    def _accept(self, fit: _Fit, t_ns: int, detections: list[Detection]) -> ReferenceEstimate:
        self.noise.add(fit.rms, fit.n, t_ns)
        noise = corner_sigma_px([d.sigma_px for d in detections if d.id in fit.faces], fit.rms, fit.n,
                                floor_px=self.options.sigma_px, noise=self.noise)
        unit = covariance_of(fit.info, 1.0)  # the fit's covariance per unit corner noise (one inverse a frame)
        pose, cov, reported = self._smooth(fit.pose, noise * noise * unit, t_ns)
        self._gate_cov = cov
        est = ReferenceEstimate(pose, reported + self._floor_cov(fit, noise, unit, detections), fit.rms, fit.faces)
        self._accepted, self._t_accepted, self._tentative = est, t_ns, None
        recent = self._recent
        while recent and t_ns - recent[0][0] >= FORGET_S * 1e9:
            recent.popleft()
        recent.append((t_ns, fit.pose, fit.rms))
        span = self._rate_span
        span.append(recent[-1])
        while t_ns - span[0][0] > RATE_WINDOW_S * 1e9:
            span.popleft()
        self._rate = self._measured_rate()
        return est

    def _floor_cov(self, fit: _Fit, noise: float, unit: np.ndarray, detections: list[Detection]) -> np.ndarray | float:
        """What the reported covariance adds to the filtered one: the camera model's floor beyond the
        noise the fit was weighed with, which the filter does not average (it repeats frame to frame)."""
        o = self.options
        if o.floor_px is None or o.floor_px <= o.sigma_px:
            return 0.0
        # the same weighing as the fit's own noise, with the camera model's floor under the prior
        floored = corner_sigma_px([d.sigma_px for d in detections if d.id in fit.faces], fit.rms, fit.n,
                                  floor_px=o.floor_px, noise=self.noise)
        return max(floored * floored - noise * noise, 0.0) * unit

    def _smooth(self, pose: Pose, cov: np.ndarray, t_ns: int) -> tuple[Pose, np.ndarray, np.ndarray]:
        """Constant-velocity filter on rotation and translation (steady-state Kalman gains from the
        measurement's own noise and the accelerations the back can have); first frame: the measurement.

        Returns the pose, its covariance as the filter's model has it (alpha x the measurement's: what
        the checks use) and the covariance reported. The model's alpha holds only while the
        prediction is as good as the model says; the innovations tell: with P the prediction's error,
        the output's is (1 - alpha)² P + alpha² R and P = E[innovation innovationᵀ] - R, which the model
        puts at alpha R / (1 - alpha). What the innovations of the last second show beyond that (per
        direction) is added; they may raise the figure, never lower it, since an error that repeats
        from frame to frame (a bias) does not show in them. Their normalized square is 16-34 on the real
        test video (3 when consistent: a hand-held camera's jerks), 0.1-4.5 on the rendered scenes."""
        o = self.options
        m = self._motion
        if m is None or not o.smooth or (t_ns - m.t_ns) * 1e-6 > o.hold_ms:
            self._motion = _Motion(np.concatenate([pose.R.ravel(), pose.t, np.zeros(6)]), t_ns)
            self._innovations = np.zeros(19)
            return pose, cov, cov
        dt = (t_ns - m.t_ns) * 1e-9
        if dt <= 0:
            return pose, cov, cov
        gains = np.array([math.radians(o.turn_accel_deg_s2), o.accel_mm_s2, math.exp(-dt / FORGET_S)])
        state, filtered, reported = np.empty(18), np.empty((6, 6)), np.empty((6, 6))
        args = (m.state, dt, np.ascontiguousarray(pose.R, np.float64), np.ascontiguousarray(pose.t, np.float64),
                np.ascontiguousarray(cov, np.float64), gains, self._innovations, state, filtered, reported)
        if compiled is not None:
            compiled.smooth_step(*args)  # the same step in one call (16 against ~140 us a frame on the bench frames)
        else:
            _smooth_step(*args)
        self._motion = _Motion(state, t_ns)
        return Pose(state[:9].reshape(3, 3), state[9:12]), filtered, reported

    def _measured_rate(self) -> tuple[float, float]:
        """Turn rate and speed from the oldest accepted pose within RATE_WINDOW_S to the newest."""
        t1, p1, _ = self._recent[-1]
        old = self._rate_span[0]  # the oldest within RATE_WINDOW_S (kept as they are accepted)
        if not old[0] < t1:
            return 0.0, 0.0
        t0, p0, _ = old
        dt = (t1 - t0) * 1e-9
        x, y, z = (p1.t - p0.t).tolist()
        return angle_deg(p1.R, p0.R) / dt, math.sqrt(x * x + y * y + z * z) / dt

    def _reproj_limit(self) -> float:
        o = self.options
        if not self._recent:
            return o.max_reproj_px
        rms = sorted([r[2] for r in self._recent])
        n = len(rms)
        return max(o.max_reproj_px, o.reproj_ratio * (0.5 * (rms[(n - 1) // 2] + rms[n // 2])))  # their median

    def _held(self, t_ns: int) -> ReferenceEstimate | None:
        a = self._accepted
        if a is None:
            return None
        age_ms = (t_ns - self._t_accepted) * 1e-6
        o = self.options
        turn, speed = self._rate
        if age_ms > o.hold_ms or turn * age_ms * 1e-3 > o.hold_turn_deg or speed * age_ms * 1e-3 > o.hold_shift_mm:
            return None  # too old, or moving too fast for the old pose to stand for the new one
        # the back may have turned and moved since: grow the covariance with the age (a turn at a
        # tenth of the gate's rate, 20 mm/s, both as 1 sigma)
        s = age_ms * 1e-3
        grow = np.diag([math.radians(0.1 * self.options.max_rate_deg_s) * s] * 3 + [20.0 * s] * 3) ** 2
        return ReferenceEstimate(a.pose, a.cov + grow, a.reproj_px, a.faces, held=True, age_ms=age_ms)

    # -- checks --------------------------------------------------------------------------------

    def _consistent(self, fit: _Fit, pose: Pose, cov: np.ndarray, dt_ns: int) -> bool:
        """Has the reference turned from `pose` no more than it can in dt, plus the noise of both?"""
        o = self.options
        noise_deg = 3.0 * math.degrees(math.sqrt(2.0 * max(float(cov[0, 0] + cov[1, 1] + cov[2, 2]), 0.0)))
        rate = o.max_rate_deg_s + self._rate[0]
        return angle_deg(fit.pose.R, pose.R) <= o.gate_min_deg + rate * dt_ns * 1e-9 + noise_deg

    def _flip_test(self, fits: list[_Fit], dt: float, sigma: float) -> _Fit:
        """The candidate of the hypothesis with the least forgotten reprojection chi-square."""
        if len(fits) == 1 or not self._hyp:
            if len(fits) == 1:
                self._hyp = [_Hypothesis(fits[0].pose)]
                return fits[0]
            self._hyp = [_Hypothesis(f.pose) for f in fits[:2]]
        h = self._hyp
        if len(h) == 1:  # the ambiguity is back (a body down to one face): split the hypothesis
            h.append(_Hypothesis(h[0].pose, h[0].score))
        a, b = fits[0], fits[1]
        straight = angle_deg(a.pose.R, h[0].pose.R) + angle_deg(b.pose.R, h[1].pose.R)
        crossed = angle_deg(a.pose.R, h[1].pose.R) + angle_deg(b.pose.R, h[0].pose.R)
        pair = (a, b) if straight <= crossed else (b, a)
        keep = math.exp(-dt / self.options.evidence_s) if dt > 0 else 1.0
        for hyp, fit in zip(h, pair):
            hyp.pose = fit.pose
            hyp.score = keep * hyp.score + fit.ssr / (sigma * sigma)
        best = 0 if h[0].score <= h[1].score else 1
        return pair[best]

    # -- candidates ----------------------------------------------------------------------------

    def _candidates(self, detections: list[Detection]) -> list[_Fit]:
        """Pose candidates from this frame's faces, best fit first: two for one flat face, one for a body in view."""
        dets = [d for d in detections if d.id in self.model.ids]
        if not dets:
            return []
        k = self.camera_matrix
        fits = self._flat_fits(dets[0]) if len(dets) == 1 and compiled is not None and k[0, 1] == 0.0 else None
        if fits is None:
            seeds: list[Pose] = []
            for d in dets:
                face = self.model.face(d.id)
                seeds.extend(face_to_object(face, marker) for _, marker in ippe_candidates(face.size, d.ideal, k))
            fits = [self._fit(s, dets) for s in seeds]
            fits = [f for f in fits if f is not None]
        fits.sort(key=lambda f: f.ssr)
        distinct: list[_Fit] = []
        for f in fits:
            if all(angle_deg(f.pose.R, g.pose.R) > 1.0 for g in distinct):
                distinct.append(f)
        if len(dets) > 1 and len(distinct) > 1 and distinct[1].ssr > 4.0 * max(distinct[0].ssr, 0.01 * len(dets)):
            distinct = distinct[:1]  # several faces settle it
        return distinct[:2]

    def _fit(self, seed: Pose, dets: list[Detection]) -> _Fit | None:
        """Joint LM refinement over the faces that face the camera under `seed`; a bad face is dropped."""
        used = [d for d in dets if self._view_deg(seed, d.id) < self.options.max_view_deg]
        if not used:
            return None
        info = np.empty((6, 6))
        pose, res = self._refine(seed, used, IPPE_SEED_LM, info)  # IPPE's seed is within a fraction of a pixel
        if len(used) > 1:
            per_face = np.sqrt((res.reshape(-1, 4) ** 2).sum(axis=1) * 0.25)
            worst = int(np.argmax(per_face))
            if per_face[worst] > self.options.max_reproj_px:
                used = [d for i, d in enumerate(used) if i != worst]
                pose, res = self._refine(pose, used, FULL_LM, info)
        if pose.t[2] <= 0:
            return None
        ssr = float(res @ res)
        worst = math.sqrt(ssr * 0.25) if len(used) == 1 else float(np.sqrt((res.reshape(-1, 4) ** 2).sum(axis=1).max() * 0.25))
        return _Fit(pose, ssr, len(res), tuple(d.id for d in used), worst, info)

    def _flat_fits(self, det: Detection) -> list[_Fit] | None:
        """_fit of both IPPE seeds of one flat face in one kernel call (the candidates 49 against 116 us a
        frame on the bench frames, the Python path's IPPE, carrying, view checks and refines); None
        where IPPE gave no finite pose pair (the cv2 path then)."""
        size, rotation, centre, corners = self._faces[det.id]
        R, t, res, info, ok = np.empty((2, 3, 3)), np.empty((2, 3)), np.empty((2, 4)), np.empty((2, 6, 6)), np.empty(2, np.uint8)
        if compiled.flat_fits(np.ascontiguousarray(det.ideal, np.float64), self._kc, size, rotation, centre, corners,
                              self._max_view_cos, int(IPPE_SEED_LM[1]), R, t, res, info, ok) < 2:
            return None
        fits = []
        for i, (good, r, z) in enumerate(zip(ok.tolist(), res.tolist(), t[:, 2].tolist())):
            if not good or z <= 0:
                continue
            ssr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]
            fits.append(_Fit(Pose(R[i], t[i]), ssr, 4, (det.id,), math.sqrt(ssr * 0.25), info[i]))
        return fits

    def _view_deg(self, pose: Pose, marker_id: int) -> float:
        return view_angle_deg(self.model.face(marker_id), pose)

    def _refine(self, pose: Pose, dets: list[Detection], criteria: tuple = FULL_LM,
                info: np.ndarray | None = None) -> tuple[Pose, np.ndarray]:
        if len(dets) == 1:
            obj, img = self.model.face(dets[0].id).corners, dets[0].ideal
        else:
            obj = np.concatenate([self.model.face(d.id).corners for d in dets])
            img = np.concatenate([d.ideal for d in dets])
        return refine_lm(obj, img, self.camera_matrix, pose, criteria, info, self._kc)


def view_moved(before: dict[str, Sequence[float]], after: dict[str, Sequence[float]], min_shift_mm: float) -> bool:
    """Did everything seen in both frames move together (camera frame, mm)? Then the camera moved
    against the scene (or the scene as a whole), and a reference pose held from the earlier frame no
    longer stands for this one. Two objects at least; each moved more than `min_shift_mm`, and all by
    nearly the same vector (each within half the common shift of it)."""
    shifts = [np.subtract(after[name], before[name]) for name in after.keys() & before.keys()]
    if len(shifts) < 2:
        return False
    common = np.mean(shifts, axis=0)
    size = float(np.linalg.norm(common))
    return (size > min_shift_mm and all(float(np.linalg.norm(d)) > min_shift_mm for d in shifts)
            and all(float(np.linalg.norm(d - common)) < 0.5 * size for d in shifts))
