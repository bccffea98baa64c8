"""More of the reference tracker's gates at their edges: a pose judged against the accepted one up to
hold_ms old (exactly 250 ms included) and a new start beyond; a tentative start confirmed up to hold_ms
later; the turn rate measured over RATE_WINDOW_S (0.15 s) alone; the consistency gate's noise from the
rotation's variance; the flip test's memory with its time constant; a skewed camera's fits (cv2's
path); the view that moved as a whole; the options' defaults; and _psd_part, exactly."""

from __future__ import annotations

import math
import types

import cv2
import numpy as np
import pytest

from movitd.vision.detect import Detection
from movitd.vision.geometry import Pose, single_model
from movitd.vision.reference import (RATE_WINDOW_S, ReferenceOptions, ReferenceTracker, _Fit, _psd_part, angle_deg,
                                     view_moved)
from movitd.vision.uncertainty import DEFAULT_SIGMA_PX

from test_boundaries_reference import BASE, MODEL, held_ages
from test_reference import FRAME_NS, K, detections, tilted

HOLD_NS = 250_000_000


def turned(deg: float, pose: Pose = BASE, axis: int = 1) -> Pose:
    """Turned about the camera's y axis (or `axis`): about z, in the image plane, its view angle stays."""
    v = np.zeros(3)
    v[axis] = math.radians(deg)
    return Pose(cv2.Rodrigues(v)[0] @ pose.R, pose.t)


def still(tracker: ReferenceTracker, frames: int = 4) -> int:
    for i in range(frames):
        assert not tracker.update(detections(MODEL, BASE), i * FRAME_NS).held
    return (frames - 1) * FRAME_NS  # when the last was accepted


@pytest.mark.parametrize("after_ns, judged", [(HOLD_NS, True), (HOLD_NS + 1, False)])
def test_a_pose_is_judged_against_the_accepted_one_up_to_hold_ms_and_is_a_new_start_beyond(after_ns, judged):
    """A clear pose turned 70° in the image plane (no ambiguity): exactly 250 ms after the last accepted
    pose it is judged against it, fails the gate (3° + 180°/s x 0.25 s + the noise) and the old pose is
    held; a nanosecond later it is a new start."""
    tracker = ReferenceTracker(MODEL, K)
    t = still(tracker)
    jumped = turned(70.0, axis=2)
    est = tracker.update(detections(MODEL, jumped), t + after_ns)
    assert est.held is judged
    assert angle_deg(est.pose.R, (BASE if judged else jumped).R) < 0.05


SMALL = single_model("reference", "reference", 0, 20.0)  # 37 px at 700 mm: ambiguous nearly head-on


@pytest.mark.parametrize("after_ns, confirmed", [(HOLD_NS, True), (HOLD_NS + 1, False)])
def test_an_ambiguous_start_is_confirmed_by_a_consistent_pose_up_to_hold_ms_later(after_ns, confirmed):
    tracker = ReferenceTracker(SMALL, K)
    pose = tilted(5, 0.0, 700)
    assert tracker.update(detections(SMALL, pose), 0) is None  # ambiguous: waits for the next frame
    est = tracker.update(detections(SMALL, pose), after_ns)
    assert (est is not None) is confirmed
    if confirmed:
        assert not est.held and angle_deg(est.pose.R, pose.R) < 0.5


def test_the_turn_rate_and_speed_are_measured_over_the_last_0_15_s_alone():
    """10 frames at 100 mm/s, then 7 still (175 ms, over RATE_WINDOW_S): the speed measured is 0, so
    a miss is held for the whole hold_ms (over a longer span, 5 mm at its speed would end it sooner)."""
    assert RATE_WINDOW_S == 0.15
    tracker = ReferenceTracker(MODEL, K)
    x = 0.0
    for i in range(17):
        if i < 10:
            x += 100.0 * FRAME_NS * 1e-9
        assert not tracker.update(detections(MODEL, Pose(BASE.R, BASE.t + [x, 0.0, 0.0])), i * FRAME_NS).held
    assert held_ages(tracker, 17) == pytest.approx([25.0 * k for k in range(1, 11)])


def test_the_consistency_gate_allows_three_sigma_of_the_rotations_own_noise():
    """gate = gate_min_deg (3) + rate x dt + 3 sigma, sigma the turn's from the covariance's rotation
    block (its trace): with sigma 2/3° on one axis alone, the gate is 5°."""
    tracker = ReferenceTracker(MODEL, K)
    sigma = math.radians(2.0 / 3.0) / math.sqrt(2.0)
    cov = np.zeros((6, 6))
    cov[1, 1] = sigma ** 2
    for deg, inside in ((4.98, True), (5.02, False)):
        fit = types.SimpleNamespace(pose=turned(deg))
        assert tracker._consistent(fit, BASE, cov, 0) is inside
        assert tracker._consistent(fit, BASE, np.zeros((6, 6)), 0) is (deg < 3.0)  # no noise: 3° alone


def test_the_flip_tests_evidence_fades_with_its_time_constant():
    tracker = ReferenceTracker(MODEL, K, ReferenceOptions(evidence_s=2.0))
    a, b = (_Fit(p, ssr, 4, (0,), 0.0, np.eye(6)) for p, ssr in ((BASE, 4.0), (turned(20.0), 0.0)))
    tracker._flip_test([a, b], 0.0, 1.0)
    assert [h.score for h in tracker._hyp] == pytest.approx([4.0, 0.0])
    quiet = [_Fit(BASE, 0.0, 4, (0,), 0.0, np.eye(6)), _Fit(turned(20.0), 0.0, 4, (0,), 0.0, np.eye(6))]
    tracker._flip_test(quiet, 2.0, 1.0)  # one time constant later, nothing new
    assert [h.score for h in tracker._hyp] == pytest.approx([4.0 * math.exp(-1.0), 0.0])


SKEWED = K.copy()
SKEWED[0, 1] = 30.0  # the kernel reads fx, fy, cx, cy only: cv2's path


def test_through_a_skewed_camera_the_pose_and_its_error_are_cv2s():
    """A corner 2 px off: RMS 0.57 px, under the 0.8 px limit, so taken (a lone face's worst RMS is its RMS)."""
    tracker = ReferenceTracker(MODEL, SKEWED)
    f = MODEL.faces[0]
    uv = cv2.projectPoints(f.corners, cv2.Rodrigues(BASE.R)[0], BASE.t, SKEWED, None)[0].reshape(-1, 2)
    assert angle_deg(tracker.update([Detection(0, uv, uv)], 0).pose.R, BASE.R) < 0.01
    bent = uv.copy()
    bent[2] += [2.0, 0.0]
    est = tracker.update([Detection(0, bent, bent)], FRAME_NS)
    assert not est.held and 0.5 < est.reproj_px < ReferenceOptions().max_reproj_px


@pytest.mark.parametrize("off, together", [(0.45, True), (0.55, False), (1.0, False)])
def test_the_view_moved_when_everything_moved_by_nearly_the_same_vector(off, together):
    """Three objects moved 20 mm along x, one of them also `off` x 20 mm across: within half the common
    shift of it, the view moved; beyond, the objects moved on their own."""
    before = {"a": (0.0, 0.0, 500.0), "b": (100.0, 0.0, 500.0), "c": (0.0, 100.0, 500.0)}
    after = {"a": (20.0, 0.0, 500.0), "b": (120.0, 0.0, 500.0), "c": (20.0, 100.0 + 20.0 * off * 1.5, 500.0)}
    assert view_moved(before, after, 5.0) is together


def test_the_reference_options_are_the_measured_defaults():
    assert ReferenceOptions() == ReferenceOptions(
        hold_ms=250.0, hold_turn_deg=2.0, hold_shift_mm=5.0, max_reproj_px=0.8, reproj_ratio=3.0,
        max_rate_deg_s=180.0, gate_min_deg=3.0, evidence_s=1.0, sigma_px=DEFAULT_SIGMA_PX, max_view_deg=75.0,
        smooth=True, turn_accel_deg_s2=400.0, accel_mm_s2=2000.0, floor_px=None)


def psd_by_eigen(m: np.ndarray) -> np.ndarray:
    lam, vec = np.linalg.eigh(0.5 * (m + m.T))
    return (vec * np.clip(lam, 0.0, None)) @ vec.T


def test_psd_part_is_none_exactly_for_a_negative_semidefinite_matrix():
    rng = np.random.default_rng(29)
    singular = [-np.diag([1.0, 1.0, 0.0]), -np.diag([2.0, 0.0, 0.0]), np.zeros((3, 3)),
                -np.outer([1.0, 2.0, 0.0], [1.0, 2.0, 0.0])]  # negative semi-definite, determinant 0
    for m in singular:
        assert _psd_part(m) is None
    # 2x2 minors of -m all >= 0 and its determinant < 0: not negative semi-definite
    m = -np.array([[1.0, 0.9, 0.9], [0.9, 1.0, -0.9], [0.9, -0.9, 1.0]])
    assert np.allclose(_psd_part(m), psd_by_eigen(m)) and np.linalg.eigvalsh(m).max() > 0
    for _ in range(300):
        a = rng.normal(size=(3, 3))
        m = -(a @ a.T) + rng.uniform(-0.5, 0.3) * np.eye(3)
        if rng.random() < 0.3:
            m[0, 1] = m[1, 0] = 0.0  # zeros where the shortcut divides if it is wrong
            m[1, 2] = m[2, 1] = 0.0
        got = _psd_part(m)
        if np.linalg.eigvalsh(m).max() <= 0.0:
            assert got is None
        else:
            assert got is not None and np.allclose(got, psd_by_eigen(m), atol=1e-12)


def test_a_body_of_two_faces_drops_the_one_whose_corners_are_off_and_fits_the_other():
    """A tent of two faces, one with a corner 10 px off (over max_reproj_px on its own): the joint fit
    leaves it out and refits on the other face alone."""
    from movitd.vision.geometry import tent_model

    model = tent_model("reference", (0, 21), 40.0, 110.0)
    truth = tilted(10, 0.0, 450)
    dets = detections(model, truth)
    assert [d.id for d in dets] == [0, 21]
    bad = dets[1].ideal.copy()
    bad[2] += [10.0, 0.0]
    fit = ReferenceTracker(model, K)._fit(truth, [dets[0], Detection(21, bad, bad)])
    assert fit.faces == (0,) and fit.rms < 1e-6 and angle_deg(fit.pose.R, truth.R) < 1e-4
