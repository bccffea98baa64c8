"""Chapter 2's requirements checked against a configured set-up (`movitd predict requirements`).

Section 2.5: the smallest motion to detect is 74.6 mm (the 3-5-month wrist, forward propulsion,
Table 2.3), at speeds from 42.7 to 304 mm/s. A set-up meets them when
- the smallest motion is measured to within `max_error_fraction` of itself (95th percentile of the
  displacement error between two fixes, limb position in the reference frame as the robot gets it);
- the exposure keeps blur within gamma·q at 304 mm/s for the smallest face (eq 3.8);
- the fastest smallest motion (74.6 mm at 304 mm/s) spans at least MIN_FRAMES frames;
- the slowest motion (42.7 mm/s) is told from standing still within `speed_window_s`: its
  displacement over that window exceeds the 95th-percentile displacement error.

The set-up modelled: the camera `height_mm` above the infant's back looking straight down, over
the point between the hands and the feet; the reference flat on the back; the smallest bracelet
on a 3-5-month hand resting on the support in front of the shoulder, its axis pointing forward,
at its worse of two rolls (one face square to the camera, or two faces at ±36°).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..exposure import max_speed_for, plan_exposure
from ..sim.scene import INFANT_SIZES
from ..vision.geometry import MarkerSet, Pose, RigidModel
from .camera import ModelCamera
from .kinematics import MOTIONS, ModelInputError, displacement_mm, smallest_motion_mm
from .montecarlo import ErrorStats, NoiseModel, simulate_relative
from .usecases import look_at, placed_on_plane

MIN_SPEED_MM_S = 42.7  # section 2.4.3: the ankle's threshold speed for a deliberate motion
MAX_SPEED_MM_S = 304.0  # section 2.4.3: 95th-percentile wrist speed on the SIPPC-3
MIN_FRAMES = 3  # a motion seen in fewer frames than start, middle and end is a blip
AIM_IN_BACK_MM = np.array([0.0, 135.0, -90.0])  # between the hands and feet on the support (body frame)


def hand_in_back_mm(age_group: str = "3-5") -> np.ndarray:
    """Where a hand rests on the support, in the reference (body) frame: in front of the shoulder
    (0.42 of the shoulder breadth out, the shoulder-rump length forward) and 90 mm below the back."""
    s = INFANT_SIZES[age_group]
    return np.array([0.42 * s["shoulder_breadth"], s["shoulder_rump"] + 40.0, -90.0])


@dataclass(frozen=True)
class Check:
    name: str
    required: str
    predicted: str
    margin: float  # > 1 meets it, the factor of room left
    ok: bool


@dataclass(frozen=True)
class Report:
    checks: list[Check]
    table_2_3: list[tuple[str, float, float]]  # motion, reproduced mm, dissertation mm
    stats: ErrorStats  # limb-in-reference error at the worse roll
    displacement_p95_mm: float
    bracelet: str
    exposure_us: int
    warnings: list[str]

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)


def _displacement_p95(errors: np.ndarray) -> float:
    """95th percentile of |e_i - e_j| over independent pairs of fixes."""
    half = len(errors) // 2
    if half == 0:
        return math.inf
    return float(np.percentile(np.linalg.norm(errors[:half] - errors[half:2 * half], axis=1), 95))


def check(cfg: Config, markers: MarkerSet, camera: ModelCamera, noise: NoiseModel, *, height_mm: float = 450.0,
          n: int = 1000, max_error_fraction: float = 0.1, speed_window_s: float = 0.25) -> Report:
    tracked = markers.bracelets or markers.singles
    if not tracked:
        raise ModelInputError("the config tracks no bracelet or single marker: nothing to check")
    target: RigidModel = min(tracked, key=lambda m: m.q_mm)
    aim = AIM_IN_BACK_MM
    body_to_cam = look_at(aim + np.array([0.0, 0.0, height_mm - aim[2]]), aim)
    ref_pose = Pose(body_to_cam.R, body_to_cam.t)  # the reference's frame is the body frame
    hand = hand_in_back_mm()
    worst: tuple[float, ErrorStats, np.ndarray] | None = None
    for roll in (0.0, 36.0) if len(target.faces) > 1 else (0.0,):
        p = placed_on_plane(target, hand[0], hand[1], roll)  # forearm forward, face 0 up
        pose = Pose(body_to_cam.R @ p.R, body_to_cam.apply(p.t + [0.0, 0.0, hand[2]]))
        stats, e = simulate_relative(markers.reference, ref_pose, target, pose, camera, noise, n)
        d95 = _displacement_p95(e) if stats.n else math.inf
        if worst is None or d95 > worst[0]:
            worst = (d95, stats, e)
    d95, stats, _ = worst
    motion, smallest = smallest_motion_mm("3-5")
    checks = []
    allowed = max_error_fraction * smallest
    checks.append(Check(f"smallest motion {smallest:.1f} mm ({motion.name}, 3-5 months)",
                        f"p95 displacement error <= {allowed:.1f} mm ({max_error_fraction:.0%})",
                        f"{d95:.2f} mm ({target.name} in the reference frame, {stats.lost} of {n} fixes lost)"
                        if stats.n else f"no fix: {target.name} or the reference out of view or unsolvable",
                        allowed / d95 if d95 > 0 else math.inf, d95 <= allowed and stats.lost < 0.05 * n))
    plan = plan_exposure(cfg, markers)
    supported = max_speed_for(plan.exposure_us, plan.q_min_mm, plan.gamma)
    checks.append(Check(f"blur at {MAX_SPEED_MM_S:g} mm/s (eq 3.8)",
                        f"exposure <= {plan.gamma:g} x {plan.q_min_mm:.2f} mm / {MAX_SPEED_MM_S:g} mm/s = "
                        f"{plan.gamma * plan.q_min_mm / MAX_SPEED_MM_S * 1e3:.2f} ms",
                        f"{plan.exposure_us / 1e3:.2f} ms ({plan.source}): blur within gamma*q up to {supported:.0f} mm/s",
                        supported / MAX_SPEED_MM_S, supported >= MAX_SPEED_MM_S * 0.999))
    frames = smallest / MAX_SPEED_MM_S * cfg.camera.fps
    checks.append(Check(f"{smallest:.1f} mm at {MAX_SPEED_MM_S:g} mm/s sampled",
                        f">= {MIN_FRAMES} frames", f"{frames:.1f} frames at {cfg.camera.fps:g} fps",
                        frames / MIN_FRAMES, frames >= MIN_FRAMES))
    moved = MIN_SPEED_MM_S * speed_window_s
    checks.append(Check(f"{MIN_SPEED_MM_S:g} mm/s told from rest within {speed_window_s:g} s",
                        f"p95 displacement error < {moved:.1f} mm", f"{d95:.2f} mm",
                        moved / d95 if d95 > 0 else math.inf, d95 < moved))
    table = [(m.name, displacement_mm(m, "3-5"), m.dissertation_mm) for m in MOTIONS]
    return Report(checks, table, stats, d95, target.name, plan.exposure_us, list(plan.warnings))
