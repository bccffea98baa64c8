"""Monte Carlo over pixel noise, solved with the daemon's PoseSolver (dissertation 5.3, steps 2-4).

For one true pose: project the corners of the faces the camera sees, add Gaussian noise of
sigma px to every coordinate, solve, compare. The solver keeps its one-frame memory from trial
to trial (trials are successive frames of a still object, 25 ms apart), so the planar-ambiguity
choice is made the way the live daemon makes it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..vision.detect import Detection
from ..vision.geometry import Pose, RigidModel, in_reference_frame
from ..vision.pose import PoseSolver
from .camera import ModelCamera

FRAME_NS = 25_000_000


@dataclass(frozen=True)
class ErrorStats:
    """Position errors (mm) of the trials the solver accepted; `lost` it refused or could not see."""

    n: int
    lost: int
    mean_mm: float
    rms_mm: float
    p68_mm: float
    p95_mm: float
    rms_axis_mm: tuple[float, float, float]  # x, y, z of the frame the errors are in
    bias_mm: tuple[float, float, float]

    @classmethod
    def of(cls, errors: np.ndarray, lost: int) -> ErrorStats:
        e = np.asarray(errors, np.float64).reshape(-1, 3)
        if len(e) == 0:
            nan = float("nan")
            return cls(0, lost, nan, nan, nan, nan, (nan, nan, nan), (nan, nan, nan))
        norm = np.linalg.norm(e, axis=1)
        return cls(len(e), lost, float(norm.mean()), float(np.sqrt(np.mean(norm ** 2))),
                   float(np.percentile(norm, 68.27)), float(np.percentile(norm, 95)),
                   tuple(float(x) for x in np.sqrt(np.mean(e ** 2, axis=0))),
                   tuple(float(x) for x in e.mean(axis=0)))


class NoiseModel:
    """Independent Gaussian noise on every corner coordinate, `sigma_px` (1 sigma), seeded."""

    def __init__(self, sigma_px: float, seed: int = 0):
        if sigma_px < 0:
            raise ValueError(f"pixel noise must be >= 0, got {sigma_px:g}")
        self.sigma_px = sigma_px
        self.rng = np.random.default_rng(seed)

    def draw(self, shape: tuple[int, ...]) -> np.ndarray:
        return self.rng.normal(0.0, self.sigma_px, shape) if self.sigma_px > 0 else np.zeros(shape)


@dataclass
class Observation:
    """The faces of one object the camera sees at a true pose, and their exact corner pixels."""

    model: RigidModel
    pose: Pose
    ids: list[int]
    corners_px: np.ndarray  # (F, 4, 2) distorted

    @classmethod
    def of(cls, model: RigidModel, pose: Pose, camera: ModelCamera, ids: tuple[int, ...] | None = None) -> Observation:
        """The faces the camera sees, or exactly `ids` (e.g. the ones a tracker used on a real frame)."""
        faces = [f for f in model.faces if (camera.sees(f, pose) if ids is None else f.id in ids)]
        px = np.array([camera.project(pose.apply(f.corners)) for f in faces]).reshape(len(faces), 4, 2)
        return cls(model, pose, [f.id for f in faces], px)

    def trials(self, camera: ModelCamera, noise: NoiseModel, n: int) -> list[list[Detection]]:
        """n noisy frames' detections of this object."""
        if not self.ids:
            return [[] for _ in range(n)]
        noisy = self.corners_px[None] + noise.draw((n, *self.corners_px.shape))
        ideal = camera.undistort(noisy)
        return [[Detection(i, noisy[t, k], ideal[t, k], noise.sigma_px) for k, i in enumerate(self.ids)]
                for t in range(n)]


def _solved(solver: PoseSolver, obs: Observation, dets: list[Detection], t_ns: int) -> Pose | None:
    found = solver.solve(obs.model, dets, t_ns)
    return None if found is None else found.pose


def _primed(camera: ModelCamera, obs: Observation) -> PoseSolver:
    """A solver that has seen the object once without noise (the daemon mid-session)."""
    solver = PoseSolver(camera.k)
    if obs.ids:
        solver.solve(obs.model, obs.trials(camera, NoiseModel(0.0), 1)[0], 0)
    return solver


def simulate(model: RigidModel, pose: Pose, camera: ModelCamera, noise: NoiseModel, n: int = 1000) -> tuple[ErrorStats, np.ndarray]:
    """Errors of the object's origin in the camera frame (mm), and the (n_ok, 3) error vectors."""
    obs = Observation.of(model, pose, camera)
    if not obs.ids:
        return ErrorStats.of(np.empty((0, 3)), n), np.empty((0, 3))
    solver = _primed(camera, obs)
    errors, lost = [], 0
    for k, dets in enumerate(obs.trials(camera, noise, n), start=1):
        est = _solved(solver, obs, dets, k * FRAME_NS)
        if est is None:
            lost += 1
        else:
            errors.append(est.t - pose.t)
    e = np.array(errors).reshape(-1, 3)
    return ErrorStats.of(e, lost), e


def simulate_relative(reference: RigidModel, ref_pose: Pose, target: RigidModel, target_pose: Pose,
                      camera: ModelCamera, noise: NoiseModel, n: int = 1000,
                      ids: tuple[tuple[int, ...] | None, tuple[int, ...] | None] = (None, None)
                      ) -> tuple[ErrorStats, np.ndarray]:
    """Errors of the target's origin in the reference frame (eqs 3.1-3.3), what the robot receives.

    Both objects are disturbed independently each trial; the reference's rotation error swings
    the lever arm between them, which is often the larger part. `ids` (reference's, target's)
    fixes which faces are seen instead of asking the camera model.
    """
    ref_obs = Observation.of(reference, ref_pose, camera, ids[0])
    obs = Observation.of(target, target_pose, camera, ids[1])
    truth = in_reference_frame(ref_pose, target_pose.t)
    if not ref_obs.ids or not obs.ids:
        return ErrorStats.of(np.empty((0, 3)), n), np.empty((0, 3))
    ref_solver, solver = _primed(camera, ref_obs), _primed(camera, obs)
    errors, lost = [], 0
    for k, (rd, td) in enumerate(zip(ref_obs.trials(camera, noise, n), obs.trials(camera, noise, n)), start=1):
        r, p = _solved(ref_solver, ref_obs, rd, k * FRAME_NS), _solved(solver, obs, td, k * FRAME_NS)
        if r is None or p is None:
            lost += 1
        else:
            errors.append(in_reference_frame(r, p.t) - truth)
    e = np.array(errors).reshape(-1, 3)
    return ErrorStats.of(e, lost), e
