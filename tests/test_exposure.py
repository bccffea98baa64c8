"""The exposure planner: eq 3.8, the sensor's limits, and warnings that say what to change."""

from __future__ import annotations

import pytest

from movitd import config
from movitd.exposure import ExposureLimits, exposure_budget_us, limits_for, max_speed_for, plan_exposure
from movitd.vision.geometry import marker_set

BASE = "markers:\n  reference: {id: 0, size_mm: 60}\n"


def plan(extra: str = "", limits: ExposureLimits | None = None):
    cfg = config.parse(BASE + extra)
    return plan_exposure(cfg, marker_set(cfg.markers), limits)


def test_dissertation_experiment_q_26_7_over_8_at_500_mm_s_gamma_1_is_6_67_ms():
    # The experiment's marker: 26.7 mm across 8 cells, so q = 26.7/8 mm; its black square is 6q.
    q = 26.7 / 8
    assert exposure_budget_us(q, 500.0, 1.0) == pytest.approx(6675, abs=1)
    p = plan(f"  bracelets: {{}}\n  singles: {{m: {{id: 30, size_mm: {6 * q}}}}}\n"
             "motion: {max_speed_mm_s: 500, blur_gamma: 1.0}\ncamera: {fps: 40}\n")
    assert p.q_min_mm == pytest.approx(q)
    assert p.exposure_us == 6675 and p.source == "budget" and p.warnings == []


def test_defaults_wrist_bracelet_32_mm_at_304_mm_s_gamma_half_is_4_78_ms():
    p = plan()
    # five faces on D = 32 mm: w = 32 tan 36 deg = 23.25 mm, black 0.75 w, q = black / 6 = 2.906 mm
    assert p.q_min_mm == pytest.approx(32 * 0.7265425 * 0.75 / 6, rel=1e-6)
    assert p.budget_us == pytest.approx(4780, abs=1)
    assert p.exposure_us == 4780
    assert p.gain == 2.0
    assert p.supported_speed_mm_s == pytest.approx(304, rel=1e-3)


def test_smallest_marker_sets_the_budget():
    p = plan("  singles: {tiny: {id: 30, size_mm: 6}}\n")
    assert p.q_min_mm == pytest.approx(1.0)
    assert p.exposure_us == round(0.5 * 1.0 / 304 * 1e6)


def test_budget_below_the_sensor_minimum_is_clipped_with_advice():
    p = plan("  singles: {tiny: {id: 30, size_mm: 0.3}}\nmotion: {max_speed_mm_s: 2000}\n")
    assert p.budget_us < p.limits.min_us
    assert p.exposure_us == round(p.limits.min_us)
    assert len(p.warnings) == 1
    assert "shorter than the sensor's minimum" in p.warnings[0]
    assert "bigger markers" in p.warnings[0] and "max_speed_mm_s" in p.warnings[0]


def test_budget_longer_than_the_frame_is_clipped_to_the_frame_period():
    p = plan("motion: {max_speed_mm_s: 20}\ncamera: {fps: 40}\n")
    assert p.budget_us > 25000
    assert p.exposure_us == round(p.limits.max_us) < 25000
    assert p.warnings == []


def test_explicit_exposure_wins_and_warns_when_it_blurs_beyond_the_budget():
    p = plan("camera: {exposure_us: 9000, gain: 1.5}\n")
    assert p.exposure_us == 9000 and p.gain == 1.5 and p.source == "config"
    assert "longer than the blur budget" in p.warnings[0]
    assert f"{max_speed_for(9000, p.q_min_mm, 0.5):.0f} mm/s" in p.warnings[0]


def test_explicit_exposure_within_budget_is_quiet():
    p = plan("camera: {exposure_us: 3000, gain: 4.0}\n")
    assert (p.exposure_us, p.gain, p.warnings) == (3000, 4.0, [])


def test_keeping_brightness_at_the_budget_beyond_max_gain_says_add_light():
    p = plan("camera: {exposure_us: 24000, gain: 40.0}\n")  # 24 ms x 40 needs gain 200 at 4.8 ms
    assert any("above the sensor's maximum" in w and "add light" in w for w in p.warnings)


def test_gain_outside_the_sensor_range_is_clipped_and_named():
    p = plan("camera: {gain: 100.0}\n")
    assert p.gain == p.limits.max_gain
    assert "camera.gain 100" in p.warnings[0] and "add light" in p.warnings[0]


def test_mode_limits_passed_in_are_used():
    p = plan(limits=ExposureLimits(min_us=5000, max_us=20000, max_gain=8.0))
    assert p.exposure_us == 5000 and "minimum 5000 us" in p.warnings[0]


def test_ov5647_limits_follow_mode_and_fps():
    cfg = config.parse(BASE + "camera: {backend: picamera2, mode: [1296, 972], fps: 40}\n")
    lim = limits_for(cfg.camera)
    assert lim.min_us == pytest.approx(4 * 23.216, abs=0.1)
    assert lim.max_us == pytest.approx(25000 - 4 * 23.216, abs=0.1)
    assert lim.max_gain == pytest.approx(63.94, abs=0.01)
    other = limits_for(config.parse(BASE + "camera: {backend: opencv, fps: 30}\n").camera)
    assert other.max_us == pytest.approx(1e6 / 30)


def test_max_speed_for_inverts_the_budget():
    assert max_speed_for(exposure_budget_us(3.0, 250.0, 0.5), 3.0, 0.5) == pytest.approx(250.0)
