"""The flip test's memory ends after a gap of FORGET_S (1 s): the evidence gathered for one of a flat
reference's two poses must not choose, after a gap, between the two poses of a reference that now
lies the other way."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from movitd.vision.geometry import Pose, single_model
from movitd.vision.reference import FORGET_S, ReferenceTracker, angle_deg

from test_reference import FACING, FRAME_NS, K, detections

SMALL = single_model("reference", "reference", 0, 20.0)  # 37 px at 700 mm: the planar ambiguity at its worst


def tilted(tilt_deg: float, t_s: float) -> Pose:
    a = math.radians(tilt_deg)
    R = cv2.Rodrigues(np.array([a * math.cos(0.5 * t_s), a * math.sin(0.5 * t_s), 0.0]))[0] @ FACING
    return Pose(R, np.array([20.0, -10.0, 700.0]))


def wrong_after_gap(gap_s: float, seed: int) -> int:
    """Frames reported in the wrong pose in the second after a gap, once 2 s of history lean the other way."""
    rng = np.random.default_rng(seed)
    tracker = ReferenceTracker(SMALL, K)
    for i in range(80):
        tracker.update(detections(SMALL, tilted(15, i / 40), 0.3, rng), i * FRAME_NS)
    mirror = tilted(-15, 2.0)  # nearly the other solution of the last pose seen
    t0 = 79 * FRAME_NS + int(gap_s * 1e9)
    wrong = 0
    for j in range(40):
        est = tracker.update(detections(SMALL, mirror, 0.3, rng), t0 + j * FRAME_NS)
        wrong += est is not None and angle_deg(est.pose.R, mirror.R) > 15
    return wrong


def test_forget_s_is_a_second():
    assert FORGET_S == 1.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_after_a_gap_just_over_forget_s_the_old_evidence_chooses_nothing(seed):
    assert wrong_after_gap(FORGET_S + 0.01, seed) == 0


def test_after_a_gap_just_under_forget_s_the_evidence_still_counts():
    """(What the test above guards against: measured 2-14 wrong frames of 40 without the forgetting.)"""
    assert sum(wrong_after_gap(FORGET_S - 0.01, seed) for seed in (0, 1, 2)) >= 3
