"""`movitd calibrate-exposure [--config CFG] [--write] [--seconds N]`

The exposure is fixed by the motion-blur budget (exposure.py); what is left to tune is the
analogue gain. This command sets the budgeted exposure, then walks the gain over live frames
until the markers' white border is bright but not clipped and well above their black square,
measured on the markers themselves (on scene brightness while none is in view). Levels are on
the full 0..255 scale whatever range the camera's Y uses (a limited-range 16..235 Y is rescaled,
and its clipping is judged where it clips). It then
checks the detection rate for a few seconds at that setting, prints a short report, and with
--write stores camera.exposure_us and camera.gain in the config file (configedit.py).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from . import calibration, config
from .camera import make_camera
from .camera.base import Camera
from .exposure import max_speed_for, plan_exposure
from .vision.geometry import marker_set


WHITE_LOW, WHITE_HIGH, WHITE_TARGET = 170.0, 235.0, 205.0  # 8-bit full-range level of the white border
CLIPPED_LEVEL, CLIPPED_MAX = 250, 0.01  # at most 1 % of white samples at or above 250 (full range)
MIN_CONTRAST = 0.35  # (white - black) / 255 below this is poor
MAX_STEPS = 10
GAMMA_Y = 2.2  # Y is gamma-encoded: brightness ~ gain^(1/2.2)
SETTLE_FRAMES = 6  # controls reach the sensor a few frames after they are sent
MEASURE_FRAMES = 2


@dataclass
class Levels:
    """One measurement: 8-bit levels of the white border and black square (or of the scene)."""

    white: float
    black: float
    clipped: float  # fraction of white samples at or above CLIPPED_LEVEL
    on_markers: bool  # False: no marker in view, scene brightness instead
    markers: int = 0

    @property
    def contrast(self) -> float:
        return (self.white - self.black) / 255.0


def _rings(k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Sample points in the black square's own coordinates, [-1, 1] across the black square.

    The black square is 6q: a 1q black border around the 4q code, then 1q of white outside it.
    The middle of the black border is at |u| = 5/6, the middle of the white border at 7/6.
    """
    t = (np.arange(k) + 0.5) / k * 2 - 1

    def ring(r: float) -> np.ndarray:
        s = t * r
        side = np.full(k, r)
        return np.concatenate([np.c_[s, -side], np.c_[side, s], np.c_[-s, side], np.c_[-side, -s]])
    return ring(5 / 6), ring(7 / 6)


BLACK_RING, WHITE_RING = _rings()
_UNIT = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float32)  # ArUco corner order (image y down)


class LevelMeter:
    """Black/white levels on the configured markers, using the config's ArUco dictionary.

    `y_range` is the camera's (black, white) code values: (0, 255) for full-range Y, (16, 235)
    for the limited range of video colour spaces. Levels come out on the full 0..255 scale.
    """

    def __init__(self, cfg: config.Config, y_range: tuple[int, int] = (0, 255)):
        self.ids = set(marker_set(cfg.markers).owner())
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cfg.markers.dictionary))
        self.detector = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
        self.y_lo, y_hi = y_range
        self.y_scale = 255.0 / (y_hi - self.y_lo)
        self.clip_code = self.y_lo + CLIPPED_LEVEL / self.y_scale  # where CLIPPED_LEVEL falls in camera codes

    def _full(self, code: float) -> float:
        return (code - self.y_lo) * self.y_scale

    def detect(self, image: np.ndarray) -> list[np.ndarray]:
        corners, ids, _ = self.detector.detectMarkers(image)
        if ids is None:
            return []
        return [c.reshape(4, 2) for c, i in zip(corners, ids.ravel()) if int(i) in self.ids]

    def measure(self, image: np.ndarray) -> Levels:
        found = self.detect(image)
        h, w = image.shape
        whites, blacks = [], []
        for corners in found:
            H = cv2.getPerspectiveTransform(_UNIT, corners.astype(np.float32))
            for ring, out in ((WHITE_RING, whites), (BLACK_RING, blacks)):
                pts = cv2.perspectiveTransform(ring.reshape(-1, 1, 2).astype(np.float32), H).reshape(-1, 2)
                x, y = np.rint(pts[:, 0]).astype(int), np.rint(pts[:, 1]).astype(int)
                inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
                out.append(image[y[inside], x[inside]])
        if found and sum(len(x) for x in whites):
            white = np.concatenate(whites)
            black = np.concatenate(blacks)
            return Levels(self._full(np.median(white)), self._full(np.median(black)),
                          float(np.mean(white >= self.clip_code)), True, len(found))
        sample = image[::4, ::4]
        return Levels(self._full(np.percentile(sample, 99)), self._full(np.percentile(sample, 1)),
                      float(np.mean(sample >= self.clip_code)), False)


@dataclass
class Result:
    exposure_us: int  # as the sensor applied it
    gain: float
    levels: Levels
    digital_gain: float  # what the ISP added on the last frame measured (Pi: exposure/gain rounding)
    detection_rate: float
    frames: int
    warnings: list[str]


def _frames(camera: Camera, n: int):
    for _ in range(n):
        frame = camera.read()
        try:
            yield frame
        finally:
            frame.release()


def _measure_at(camera: Camera, meter: LevelMeter, exposure_us: int,
                gain: float) -> tuple[Levels, int, float, float]:
    """Set the gain, wait for the sensor to apply it (read back), average a few frames."""
    camera.set_exposure(exposure_us, gain)
    seen: list[Levels] = []
    skipped = 0
    applied = (exposure_us, gain, 1.0)
    for frame in _frames(camera, SETTLE_FRAMES + MEASURE_FRAMES):
        applied = (frame.exposure_us, frame.gain, frame.digital_gain)
        settled = abs(frame.gain - gain) <= max(0.04 * gain, 1 / 16)
        if not (settled or seen) and skipped < SETTLE_FRAMES:  # sources that cannot change gain go on after the wait
            skipped += 1
            continue
        seen.append(meter.measure(frame.image))
        if len(seen) == MEASURE_FRAMES:
            break
    on = [s for s in seen if s.on_markers] or seen
    levels = Levels(float(np.mean([s.white for s in on])), float(np.mean([s.black for s in on])),
                    float(np.mean([s.clipped for s in on])), on[0].on_markers,
                    int(round(np.mean([s.markers for s in on]))))
    return levels, applied[0], applied[1], applied[2]


def tune_gain(camera: Camera, meter: LevelMeter, exposure_us: int, start_gain: float,
              min_gain: float, max_gain: float) -> tuple[float, Levels, int, float, list[str]]:
    """Walk the gain until the white border sits in [WHITE_LOW, WHITE_HIGH] without clipping."""
    gain = min(max(start_gain, min_gain), max_gain)
    lo, hi = min_gain, max_gain  # bracket: too dark at lo, too bright at hi (once seen)
    dark_seen = bright_seen = False
    warnings: list[str] = []
    levels, applied_exposure, _, digital = _measure_at(camera, meter, exposure_us, gain)
    for _ in range(MAX_STEPS):
        too_bright = levels.white > WHITE_HIGH or levels.clipped > CLIPPED_MAX
        too_dark = levels.white < WHITE_LOW
        if not (too_bright or too_dark):
            break
        if too_dark:
            lo, dark_seen = gain, True
            if gain >= max_gain:
                what = "white border" if levels.on_markers else "scene (99th percentile)"
                warnings.append(
                    f"still too dark at the sensor's maximum gain {max_gain:.1f}: {what} at {levels.white:.0f}, "
                    f"want {WHITE_LOW:.0f}..{WHITE_HIGH:.0f}. Add light on the scene, use bigger markers or a "
                    f"lower motion.max_speed_mm_s so the exposure ({exposure_us / 1000:.2f} ms) can be longer")
                break
        else:
            hi, bright_seen = gain, True
            if gain <= min_gain:
                warnings.append(f"the white border clips at the minimum gain {min_gain:g}: the scene is brighter "
                                f"than needed; a shorter exposure (camera.exposure_us) would also cut blur")
                break
        if dark_seen and bright_seen:
            new = math.sqrt(lo * hi)
        else:
            # Y is gamma-encoded (about 1/2.2), so brightness moves roughly as gain^0.45.
            ratio = (WHITE_TARGET / max(levels.white, 1.0)) ** GAMMA_Y
            new = gain * min(max(ratio, 1 / 4), 4)
            if too_bright and levels.white >= CLIPPED_LEVEL:
                new = gain / 2  # clipped: the level says nothing about how far over it is
        gain = float(min(max(new, min_gain), max_gain))
        levels, applied_exposure, _, digital = _measure_at(camera, meter, exposure_us, gain)
    else:
        warnings.append(f"gain did not settle in {MAX_STEPS} steps (white {levels.white:.0f}); lighting may be changing")
    return gain, levels, applied_exposure, digital, warnings


def detection_rate(camera: Camera, meter: LevelMeter, n_frames: int) -> float:
    hits = total = 0
    for frame in _frames(camera, n_frames):
        total += 1
        hits += bool(meter.detect(frame.image))
    return hits / total if total else 0.0


def run(cfg: config.Config, seconds: float) -> tuple[Result, object]:
    budget_cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, exposure_us=None))
    markers = marker_set(cfg.markers)
    plan = plan_exposure(budget_cfg, markers)
    cal = (calibration.load(cfg.camera.calibration) if cfg.camera.calibration is not None
           else calibration.nominal_ov5647(cfg.camera.mode))
    camera = make_camera(cfg, cal, plan.exposure_us)
    camera.open()
    try:
        y_range = getattr(camera, "y_range", (0, 255))  # the Pi camera knows it once open
        meter = LevelMeter(cfg, y_range)
        gain, levels, applied_exposure, digital, warnings = tune_gain(
            camera, meter, plan.exposure_us, plan.gain, plan.limits.min_gain, plan.limits.max_gain)
        n = max(1, int(round(seconds * cfg.camera.fps)))
        rate = detection_rate(camera, meter, n)
    finally:
        camera.close()
    warnings = plan.warnings + warnings
    if not levels.on_markers:
        warnings.append("no configured marker was in view: the gain was set from scene brightness; "
                        "run again with the markers in front of the camera")
    elif levels.contrast < MIN_CONTRAST:
        warnings.append(f"marker contrast {levels.contrast:.2f} is low (want >= {MIN_CONTRAST}): "
                        f"more even light, matte print, or check focus")
    if y_range != (0, 255):
        warnings.append(f"the camera delivers limited-range Y ({y_range[0]}..{y_range[1]}); levels above are "
                        f"rescaled to 0..255, and detection sees less contrast than it could")
    return Result(applied_exposure, round(gain, 3), levels, digital, rate, n, warnings), plan


def report(cfg: config.Config, result: Result, plan) -> str:
    lv = result.levels
    lines = [
        f"exposure   {result.exposure_us} us applied (budget {plan.budget_us:.0f} us: gamma {plan.gamma:g} x "
        f"q {plan.q_min_mm:.2f} mm / {plan.max_speed_mm_s:g} mm/s)",
        f"gain       {result.gain:.2f} analogue x {result.digital_gain:.3f} digital (the ISP making up the "
        f"sensor's rounding of exposure and gain) = {result.gain * result.digital_gain:.2f}",
        (f"levels     white border {lv.white:.0f}, black square {lv.black:.0f}, contrast {lv.contrast:.2f}, "
         f"clipped {100 * lv.clipped:.1f} % ({lv.markers} markers)") if lv.on_markers else
        f"levels     scene 99th percentile {lv.white:.0f} (no marker in view)",
        f"detection  {100 * result.detection_rate:.0f} % of {result.frames} frames had a configured marker",
        "motion limit at this exposure (blur <= gamma x q):",
    ]
    for obj in marker_set(cfg.markers).objects:
        size = min(f.size for f in obj.faces)
        lines.append(f"  {obj.name:<14} {size:5.1f} mm squares: "
                     f"{max_speed_for(result.exposure_us, size / 6, plan.gamma):6.0f} mm/s")
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)
