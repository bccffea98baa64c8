"""Exposure from the speed budget (dissertation eq 3.8): short enough that a limb moving at the
budgeted speed smears a marker by at most γ grid cells, bright enough through analogue gain.

t_exp = γ · q_min / v_max, q_min = the smallest marker's black square / 6. The budget is then
clipped to what the sensor can do at the configured mode and frame rate, and every clip that
costs tracking quality comes back as a warning saying what to change.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .camera import modes
from .config import CameraConfig, Config
from .vision.geometry import MarkerSet


@dataclass(frozen=True)
class ExposureLimits:
    """What the sensor accepts at the configured mode and fps."""

    min_us: float
    max_us: float  # at most the frame period
    max_gain: float
    min_gain: float = 1.0


@dataclass
class ExposurePlan:
    exposure_us: int  # the value to program
    budget_us: float  # eq 3.8, before clipping
    gain: float  # analogue gain to program
    q_min_mm: float
    max_speed_mm_s: float  # the budgeted speed
    gamma: float
    limits: ExposureLimits
    source: str  # "budget" or "config" (camera.exposure_us set explicitly)
    warnings: list[str] = field(default_factory=list)

    @property
    def supported_speed_mm_s(self) -> float:
        """The fastest motion the chosen exposure keeps within γ·q of blur."""
        return max_speed_for(self.exposure_us, self.q_min_mm, self.gamma)


def exposure_budget_us(q_mm: float, max_speed_mm_s: float, gamma: float) -> float:
    """Eq 3.8 in microseconds."""
    return gamma * q_mm / max_speed_mm_s * 1e6


def max_speed_for(exposure_us: float, q_mm: float, gamma: float) -> float:
    """Eq 3.8 solved for speed: mm/s a marker of grid pitch q may move during `exposure_us`."""
    return gamma * q_mm / (exposure_us * 1e-6)


def limits_for(cam: CameraConfig) -> ExposureLimits:
    """The OV5647's limits for the Pi camera and the simulated one; the frame period otherwise."""
    period = 1e6 / cam.fps
    if cam.backend in ("picamera2", "synthetic"):
        mode = modes.find_mode(cam.mode)
        if mode is not None:
            lo, hi = mode.exposure_range_us(min(cam.fps, mode.max_fps))
            return ExposureLimits(lo, min(hi, period), modes.GAIN_MAX, modes.GAIN_MIN)
    return ExposureLimits(1.0, period, modes.GAIN_MAX, 1.0)


def gain_for_brightness(brightness_us: float, exposure_us: float, limits: ExposureLimits) -> tuple[float, str | None]:
    """The gain that keeps exposure x gain at `brightness_us`, clipped, with a warning if clipped high."""
    needed = brightness_us / exposure_us
    if needed > limits.max_gain:
        return limits.max_gain, (
            f"at {exposure_us / 1000:.2f} ms the image needs analogue gain {needed:.1f}, above the "
            f"sensor's maximum {limits.max_gain:.1f}: add light on the scene, use bigger markers "
            f"or a lower motion.max_speed_mm_s so the exposure can be longer")
    return max(needed, limits.min_gain), None


def plan_exposure(cfg: Config, markers: MarkerSet, mode_limits: ExposureLimits | None = None) -> ExposurePlan:
    """Exposure and gain for this config: camera.exposure_us if set, else the speed budget."""
    limits = mode_limits if mode_limits is not None else limits_for(cfg.camera)
    q = markers.q_min_mm
    v, gamma = cfg.motion.max_speed_mm_s, cfg.motion.blur_gamma
    budget = exposure_budget_us(q, v, gamma)
    warnings: list[str] = []
    gain = cfg.camera.gain
    if cfg.camera.exposure_us is not None:
        wanted, source = float(cfg.camera.exposure_us), "config"
        if wanted > budget * 1.001:
            warnings.append(
                f"camera.exposure_us {cfg.camera.exposure_us} is longer than the blur budget "
                f"{budget:.0f} us (q = {q:.2f} mm, {v:g} mm/s, gamma {gamma:g}): it keeps blur within "
                f"gamma*q only up to {max_speed_for(wanted, q, gamma):.0f} mm/s; re-run "
                f"`movitd calibrate-exposure --write` or remove camera.exposure_us")
            # What gain the budget would need to keep this brightness, so the user knows if it can.
            _, warn = gain_for_brightness(wanted * gain, budget, limits)
            if warn:
                warnings.append("at the budget " + warn)
    else:
        wanted, source = budget, "budget"
    exposure = wanted
    if exposure < limits.min_us:
        exposure = limits.min_us
        warnings.append(
            f"exposure {wanted:.0f} us is shorter than the sensor's minimum {limits.min_us:.0f} us; "
            f"using {limits.min_us:.0f} us, which allows {max_speed_for(exposure, q, gamma):.0f} mm/s: "
            f"use bigger markers or accept a lower motion.max_speed_mm_s")
    elif exposure > limits.max_us:
        exposure = limits.max_us
        if source == "config":
            warnings.append(
                f"camera.exposure_us {cfg.camera.exposure_us} does not fit the frame period at "
                f"{cfg.camera.fps:g} fps; using {limits.max_us:.0f} us")
    if not limits.min_gain <= gain <= limits.max_gain:
        clipped = min(max(gain, limits.min_gain), limits.max_gain)
        warnings.append(f"camera.gain {gain:g} is outside the sensor's {limits.min_gain:g}..{limits.max_gain:g}; "
                        f"using {clipped:g}" + ("; add light instead" if gain > limits.max_gain else ""))
        gain = clipped
    return ExposurePlan(int(round(exposure)), budget, gain, q, v, gamma, limits, source, warnings)
