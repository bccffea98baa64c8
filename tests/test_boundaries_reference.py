"""The reference tracker's gates, each just inside and just outside: the reprojection limit (its
floor and its ratio to the recent typical RMS), the hold's turn and shift (mm at the measured speed),
the covariance's growth with the hold's age (squared), and the turn gate's measured rate."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from movitd.vision.detect import Detection
from movitd.vision.geometry import Pose, single_model
from movitd.vision.reference import ReferenceOptions, ReferenceTracker, angle_deg

from test_reference import FRAME_NS, K, detections, tilted

MODEL = single_model("reference", "reference", 0, 60.0)  # about 170 px at 450 mm
BASE = tilted(30, 0.0, 450)  # 30° off head-on: no ambiguity


def cornered(d_px: float, pose: Pose = BASE) -> list[Detection]:
    """The face with corner 2 pushed d_px along x: the fit's RMS is 0.143 d_px (measured)."""
    img = detections(MODEL, pose)[0].ideal.copy()
    img[2] += [d_px, 0.0]
    return [Detection(0, img, img)]


def test_a_fit_just_under_the_floor_is_taken_and_just_over_is_rejected():
    tracker = ReferenceTracker(MODEL, K)
    for i in range(4):
        tracker.update(detections(MODEL, BASE), i * FRAME_NS)  # clean: the recent RMS is ~0
    est = tracker.update(cornered(2.0), 4 * FRAME_NS)
    assert not est.held and 0.5 < est.reproj_px < ReferenceOptions().max_reproj_px
    est = tracker.update(cornered(3.0), 5 * FRAME_NS)
    assert est.held and est.reproj_px == pytest.approx(0.572, abs=0.01)  # the earlier pose, held


def test_with_soft_frames_the_limit_is_the_ratio_times_their_typical_rms():
    tracker = ReferenceTracker(MODEL, K)
    for i in range(6):
        est = tracker.update(cornered(2.5), i * FRAME_NS)  # RMS ~0.72: soft video
        assert not est.held
    typical = est.reproj_px
    est = tracker.update(cornered(6.0), 6 * FRAME_NS)  # above the 0.8 px floor, below 3x typical
    assert not est.held and ReferenceOptions().max_reproj_px < est.reproj_px < 3.0 * typical
    est = tracker.update(cornered(8.5), 7 * FRAME_NS)  # above 3x typical
    assert est.held


def moving(speed_mm_s: float, frames: int = 8) -> ReferenceTracker:
    tracker = ReferenceTracker(MODEL, K)
    for i in range(frames):
        pose = Pose(BASE.R, BASE.t + np.array([speed_mm_s * i * FRAME_NS * 1e-9, 0.0, 0.0]))
        assert not tracker.update(detections(MODEL, pose), i * FRAME_NS).held
    return tracker


def held_ages(tracker: ReferenceTracker, start: int = 8) -> list[float]:
    ages = []
    for i in range(start, start + 40):
        est = tracker.update([], i * FRAME_NS)
        if est is None:
            break
        ages.append(est.age_ms)
    return ages


def test_a_moving_reference_is_held_while_it_would_have_moved_less_than_hold_shift_mm():
    # 38 mm/s: 5 mm in 132 ms, so frames up to 125 ms old are held and 150 ms is not
    assert held_ages(moving(38.0)) == pytest.approx([25.0, 50.0, 75.0, 100.0, 125.0])
    # 42 mm/s: 5 mm in 119 ms
    assert held_ages(moving(42.0)) == pytest.approx([25.0, 50.0, 75.0, 100.0])


def test_a_still_reference_is_held_for_hold_ms_whatever_hold_shift_mm_says():
    tracker = ReferenceTracker(MODEL, K, ReferenceOptions(hold_shift_mm=0.001))
    for i in range(8):
        tracker.update(detections(MODEL, BASE), i * FRAME_NS)
    assert held_ages(tracker) == pytest.approx([25.0 * k for k in range(1, 11)])


def test_the_held_covariance_grows_with_the_square_of_the_age():
    """A turn at a tenth of the gate's rate (18°/s) and 20 mm/s, both as 1 sigma: variance ∝ age²."""
    tracker = moving(0.0)
    last = tracker.last
    for k in range(1, 6):
        est = tracker.update([], (7 + k) * FRAME_NS)
        s = est.age_ms * 1e-3
        grow = np.diag(est.cov - last.cov)
        assert grow[3:] == pytest.approx([(20.0 * s) ** 2] * 3, rel=1e-9)
        assert grow[:3] == pytest.approx([(math.radians(18.0) * s) ** 2] * 3, rel=1e-9)
        assert np.allclose(est.cov - last.cov, np.diag(grow), rtol=0.0, atol=1e-12)  # nothing but the diagonal


def test_the_turn_gate_allows_the_measured_rate_beyond_max_rate():
    """Turning at 150°/s, then at 330°/s: 8.25° a frame is more than max_rate's 4.5° and the slack,
    and within them plus the measured 150°/s (a hand-held camera turns so)."""
    tracker = ReferenceTracker(MODEL, K)
    angle = 0.0
    for i in range(40):
        R = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(angle)]))[0] @ BASE.R
        est = tracker.update(detections(MODEL, Pose(R, BASE.t)), i * FRAME_NS)
        assert not est.held, i
        assert angle_deg(est.pose.R, R) < 0.2
        angle += (150.0 if i < 12 else 330.0) * FRAME_NS * 1e-9


def test_a_still_reference_rejects_a_jump_beyond_the_gate_and_takes_one_within_it():
    for jump_deg, held in ((5.0, False), (9.0, True)):  # gate: 3° + 180°/s x 25 ms + the noise
        tracker = ReferenceTracker(MODEL, K)
        for i in range(4):
            tracker.update(detections(MODEL, BASE), i * FRAME_NS)
        R = cv2.Rodrigues(np.array([0.0, math.radians(jump_deg), 0.0]))[0] @ BASE.R
        assert tracker.update(detections(MODEL, Pose(R, BASE.t)), 4 * FRAME_NS).held is held


def test_after_a_gap_longer_than_the_hold_a_clear_pose_is_a_new_start():
    tracker = ReferenceTracker(MODEL, K)
    for i in range(4):
        tracker.update(detections(MODEL, BASE), i * FRAME_NS)
    R = cv2.Rodrigues(np.array([0.0, math.radians(40.0), 0.0]))[0] @ BASE.R
    est = tracker.update(detections(MODEL, Pose(R, BASE.t)), 4 * FRAME_NS + 260_000_000)  # 285 ms later
    assert est is not None and not est.held and angle_deg(est.pose.R, R) < 0.01


def test_the_covariance_scales_with_the_square_of_the_fits_corner_noise():
    trace = [float(np.trace(ReferenceTracker(MODEL, K).update(cornered(d), 0).cov)) for d in (1.0, 2.0)]
    assert trace[1] / trace[0] == pytest.approx(4.0, rel=0.25)  # twice the residual, four times the variance


def test_a_camera_model_floor_above_the_noise_floor_raises_the_reported_covariance_to_its_square():
    from movitd.vision.uncertainty import DEFAULT_SIGMA_PX

    plain = ReferenceTracker(MODEL, K).update(detections(MODEL, BASE), 0).cov
    floored = ReferenceTracker(MODEL, K, ReferenceOptions(floor_px=2 * DEFAULT_SIGMA_PX)).update(
        detections(MODEL, BASE), 0).cov
    assert np.allclose(floored, 4.0 * plain, rtol=1e-6, atol=0.0)
    same = ReferenceTracker(MODEL, K, ReferenceOptions(floor_px=DEFAULT_SIGMA_PX)).update(detections(MODEL, BASE), 0).cov
    assert np.array_equal(same, plain)


def test_a_tent_down_to_one_face_is_a_flat_marker_again_and_stays_tracked():
    """Its one hypothesis splits in two when the ambiguity comes back."""
    from movitd.vision.geometry import tent_model

    model = tent_model("reference", (0, 21), 40.0, 110.0)
    tracker = ReferenceTracker(model, K)
    truth = tilted(10, 0.0, 450)
    for i in range(10):
        est = tracker.update(detections(model, truth), i * FRAME_NS)
        assert est is not None and est.faces == (0, 21)
    for i in range(10, 40):
        est = tracker.update(detections(model, truth, skip=(21,)), i * FRAME_NS)
        assert est is not None and not est.held and est.faces == (0,)
        assert angle_deg(est.pose.R, truth.R) < 0.5
