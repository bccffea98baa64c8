"""Infant limb kinematics (dissertation 5.3.1-5.3.2) and the smallest crawling motions (Table 2.3).

The limb is a 2-link, 4-DOF chain in its root frame (shoulder or hip; x right, y front, z up, both
links hanging down in the neutral pose): P_root = R1 R2 R3 (T1 + R4 (T2 + R5 (T3 + P_mkr)))
(eq 5.2, transforms of Table 5.1). R1 about x is flexion/extension, R2 about y abduction, R3
about z rotation, R4 about x the elbow/knee, R5 about z (the limb axis) the marker's placement
round the limb, T3 its offset along x (out to the limb's surface) and z (along the limb).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..sim.scene import INFANT_SIZES, rot_x, rot_y, rot_z
from ..vision.geometry import Pose

AGE_GROUPS = tuple(INFANT_SIZES)  # Table 5.2's columns: "3-5", "6-8", "9-11" months
JOINT_COLUMNS = ("t_s", "theta1_deg", "theta4_deg")  # required in a joint-angle CSV
OPTIONAL_COLUMNS = ("theta2_deg", "theta3_deg", "theta5_deg")  # 0 when absent


class ModelInputError(ValueError):
    """Input the model cannot use (unknown age group, a CSV without a needed column, ...)."""


@dataclass(frozen=True)
class LimbSizes:
    """Link lengths and the wrist/ankle diameter of one limb (Table 5.2), mm."""

    l1: float  # upper arm / thigh
    l2: float  # forearm / lower leg
    diameter: float  # wrist / ankle


def age_group_for(diameter_mm: float, limb: str) -> str:
    """The Table 5.2 age group whose wrist (arm) or ankle (leg) is nearest a bracelet's diameter."""
    key = "wrist" if limb == "arm" else "ankle"
    return min(AGE_GROUPS, key=lambda g: (abs(INFANT_SIZES[g][key] - diameter_mm), g))


def limb_sizes(age_group: str, limb: str) -> LimbSizes:
    """Table 5.2 for `limb` "arm" or "leg"."""
    if age_group not in INFANT_SIZES:
        raise ModelInputError(f"unknown age group {age_group!r}: use one of {', '.join(AGE_GROUPS)} (months)")
    s = INFANT_SIZES[age_group]
    if limb == "arm":
        return LimbSizes(s["upper_arm"], s["forearm"], s["wrist"])
    if limb == "leg":
        return LimbSizes(s["thigh"], s["lower_leg"], s["ankle"])
    raise ModelInputError(f"unknown limb {limb!r}: arm or leg")


@dataclass(frozen=True)
class JointAngles:
    """One instant of the chain, degrees (Table 5.1)."""

    theta1: float = 0.0  # flexion / extension (about x)
    theta2: float = 0.0  # abduction / adduction (about y)
    theta3: float = 0.0  # lateral / medial rotation (about z)
    theta4: float = 0.0  # elbow / knee flexion (about x)
    theta5: float = 0.0  # marker placement round the limb (about z)


def marker_pose(sizes: LimbSizes, q: JointAngles, t3: tuple[float, float] = (0.0, 0.0)) -> Pose:
    """Eq 5.2: the pose of the marker (or bracelet) frame in the limb's root frame.

    T3 = (x, z) offset in the end-effector frame; (0, 0) puts the frame on the limb axis at the
    wrist/ankle, which is where a bracelet's origin sits.
    """
    d = math.radians
    r123 = rot_x(d(q.theta1)) @ rot_y(d(q.theta2)) @ rot_z(d(q.theta3))
    r4, r5 = rot_x(d(q.theta4)), rot_z(d(q.theta5))
    t1 = np.array([0.0, 0.0, -sizes.l1])
    t2 = np.array([0.0, 0.0, -sizes.l2])
    t3v = np.array([t3[0], 0.0, t3[1]])
    R = r123 @ r4 @ r5
    t = r123 @ (t1 + r4 @ (t2 + r5 @ t3v))
    return Pose(R, t)


def end_point(sizes: LimbSizes, q: JointAngles) -> np.ndarray:
    """Eq 5.1 for P_end = 0: the wrist or ankle in the root frame."""
    return marker_pose(sizes, q).t


@dataclass(frozen=True)
class Motion:
    """One of Kolobe's minimum propulsive motions (section 2.4.4, Fig. 2.14), start -> end."""

    name: str
    limb: str  # "arm" | "leg"
    start: JointAngles
    end: JointAngles
    dissertation_mm: float  # Table 2.3


def _leg(hip_thigh_deg: float, knee_bend_deg: float | None = None) -> JointAngles:
    """A hip-thigh angle (trunk to thigh; 90 = thigh straight down) and the knee's bend from
    straight; no bend given = the lower leg held horizontal (its absolute angle at -90 deg)."""
    theta1 = hip_thigh_deg - 90.0
    return JointAngles(theta1=theta1, theta4=-90.0 - theta1 if knee_bend_deg is None else knee_bend_deg)


# Section 2.4.4. Unconstrained leg: hip-thigh 85 -> 150 deg with the lower leg kept horizontal
# (theta1 + theta4 fixed). Constrained leg (the robot's support under
# the torso): hip-thigh 110 -> 150 deg, knee-thigh angle fixed at 150 deg (30 deg bend). Forward
# arm: the shoulder angle +10 -> -10 deg with the elbow at 175 deg (5 deg bend). Sideways arm:
# +20 -> -20 deg of abduction; Table 2.3's 147.1 mm is the straight arm (215 mm) swung 40 deg.
MOTIONS: tuple[Motion, ...] = (
    Motion("ankle (unconstrained)", "leg", _leg(85.0), _leg(150.0), 108.5),
    Motion("ankle (constrained)", "leg", _leg(110.0, 30.0), _leg(150.0, 30.0), 134.8),
    Motion("wrist (forward propulsion)", "arm", JointAngles(theta1=10.0, theta4=5.0), JointAngles(theta1=-10.0, theta4=5.0), 74.6),
    Motion("wrist (sideways propulsion)", "arm", JointAngles(theta2=20.0), JointAngles(theta2=-20.0), 147.1),
)


def displacement_mm(motion: Motion, age_group: str = "3-5") -> float:
    """Straight-line distance the wrist or ankle travels in `motion` for `age_group`'s limb lengths."""
    sizes = limb_sizes(age_group, motion.limb)
    return float(np.linalg.norm(end_point(sizes, motion.end) - end_point(sizes, motion.start)))


def smallest_motion_mm(age_group: str = "3-5") -> tuple[Motion, float]:
    """The smallest of Table 2.3's motions (74.6 mm, the forward wrist motion, for 3-5 months)."""
    return min(((m, displacement_mm(m, age_group)) for m in MOTIONS), key=lambda x: x[1])


@dataclass(frozen=True)
class JointSample:
    t_s: float
    angles: JointAngles


def read_joint_csv(path: str | Path) -> list[JointSample]:
    """Joint-angle samples: columns t_s, theta1_deg, theta4_deg, optional theta2/3/5_deg (degrees)."""
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            # '#' lines before the header say where the numbers come from
            reader = csv.DictReader(line for line in fh if not line.lstrip().startswith("#"))
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in JOINT_COLUMNS if c not in header]
            if missing:
                raise ModelInputError(f"{p}: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
                                      f"(needs {', '.join(JOINT_COLUMNS)}; optional {', '.join(OPTIONAL_COLUMNS)})")
            samples = []
            for line, row in enumerate(reader, start=2):
                row = {k.strip(): v for k, v in row.items() if k is not None}
                try:
                    vals = {c: float(row[c]) for c in JOINT_COLUMNS}
                    opt = {c: float(row[c]) for c in OPTIONAL_COLUMNS if row.get(c) not in (None, "")}
                except (TypeError, ValueError):
                    raise ModelInputError(f"{p}:{line}: not a number in {dict(row)}") from None
                samples.append(JointSample(vals["t_s"], JointAngles(
                    vals["theta1_deg"], opt.get("theta2_deg", 0.0), opt.get("theta3_deg", 0.0),
                    vals["theta4_deg"], opt.get("theta5_deg", 0.0))))
    except OSError as e:
        raise ModelInputError(f"{p}: {e.strerror}") from None
    if len(samples) < 2:
        raise ModelInputError(f"{p}: needs at least two samples")
    if any(b.t_s <= a.t_s for a, b in zip(samples, samples[1:])):
        raise ModelInputError(f"{p}: t_s must increase from row to row")
    return samples
