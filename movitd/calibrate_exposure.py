"""`movitd calibrate-exposure [--config CFG] [--write] [--seconds N]`

The exposure is fixed by the motion-blur budget (exposure.py); what is left to tune is the
analogue gain. This command sets the budgeted exposure, then walks the gain over live frames
until the markers' white border sits within 3 % of WHITE_TARGET without clipping, measured on the
markers themselves (on scene brightness while none is in view). Each setting is measured only on
frames that show it: the Pi's sensor applies new controls 7-9 frames after they are sent, so each
step waits until the frame's own metadata reads back the exposure x gain asked (capped). The
walk measures through whatever tone curve the camera has (the Pi's gamma is far from linear):
once the target is bracketed it interpolates between measured points in log gain. Levels are on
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
TARGET_TOLERANCE = 0.03  # settled: the white border within 3 % of WHITE_TARGET
MAX_STEPS = 12
GAMMA_Y = 2.2  # Y is gamma-encoded: brightness ~ gain^(1/2.2), for the first guess only
SETTLE_CAP_FRAMES = 30  # a camera that never reads the setting back is measured after this many frames
READ_BACK_TOLERANCE = 0.005  # exposure x analogue x digital gain as asked, up to the ISP's rounding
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
class Step:
    """One gain tried: how many frames passed before one showed it, and what was measured on it."""

    gain: float
    waited_frames: int  # frames read after the setting was sent until one read it back (or the cap)
    read_back: bool  # False: no frame showed the setting within SETTLE_CAP_FRAMES; measured anyway
    exposure_us: int  # as applied, on the frames measured
    digital_gain: float
    levels: Levels


@dataclass
class Result:
    exposure_us: int  # as the sensor applied it
    gain: float
    levels: Levels
    digital_gain: float  # what the ISP added on the last frame measured (Pi: exposure/gain rounding)
    detection_rate: float
    frames: int
    warnings: list[str]
    steps: list[Step] = dataclasses.field(default_factory=list)


def _frames(camera: Camera, n: int):
    for _ in range(n):
        frame = camera.read()
        try:
            yield frame
        finally:
            frame.release()


def _shows(frame, exposure_us: int, gain: float) -> bool:
    """The frame was taken at the exposure x gain asked (the ISP's digital gain makes up the sensor's rounding)."""
    asked = exposure_us * gain
    return abs(frame.exposure_us * frame.gain * frame.digital_gain - asked) <= READ_BACK_TOLERANCE * asked


def _measure_at(camera: Camera, meter: LevelMeter, exposure_us: int, gain: float) -> Step:
    """Set the gain, wait until a frame reads it back (at most SETTLE_CAP_FRAMES), average a few frames."""
    camera.set_exposure(exposure_us, gain)
    seen: list[Levels] = []
    waited, read_back = 0, False
    applied = (exposure_us, 1.0)
    for frame in _frames(camera, SETTLE_CAP_FRAMES + MEASURE_FRAMES):
        if not seen:
            read_back = _shows(frame, exposure_us, gain)
            if not read_back and waited < SETTLE_CAP_FRAMES:
                waited += 1
                continue
        elif read_back and not _shows(frame, exposure_us, gain):
            continue  # (a source that changed again under us: not this setting)
        applied = (frame.exposure_us, frame.digital_gain)
        seen.append(meter.measure(frame.image))
        if len(seen) == MEASURE_FRAMES:
            break
    on = [s for s in seen if s.on_markers] or seen
    levels = Levels(float(np.mean([s.white for s in on])), float(np.mean([s.black for s in on])),
                    float(np.mean([s.clipped for s in on])), on[0].on_markers,
                    int(round(np.mean([s.markers for s in on]))))
    return Step(gain, waited, read_back, applied[0], applied[1], levels)


def _next_gain(steps: list[Step], min_gain: float, max_gain: float) -> float:
    """The next gain to try, from every step so far: interpolated in log gain once the target is bracketed."""
    def bright(s: Step) -> bool:
        return s.levels.white > WHITE_TARGET or s.levels.clipped > CLIPPED_MAX
    dark = [s for s in steps if not bright(s)]
    light = [s for s in steps if bright(s)]
    last = steps[-1]
    if dark and light:
        lo = max(dark, key=lambda s: s.gain)
        hi = min(light, key=lambda s: s.gain)
        a, b = math.log(lo.gain), math.log(hi.gain)
        if hi.levels.white >= CLIPPED_LEVEL or hi.levels.white <= lo.levels.white:
            return math.exp((a + b) / 2)  # clipped: its level says nothing about how far over it is
        f = (WHITE_TARGET - lo.levels.white) / (hi.levels.white - lo.levels.white)
        return math.exp(a + min(max(f, 0.1), 0.9) * (b - a))  # kept inside the bracket
    if bright(last) and last.levels.white >= CLIPPED_LEVEL:
        return max(last.gain / 2, min_gain)
    # one side only: Y is gamma-encoded (about 1/2.2), so brightness moves roughly as gain^0.45
    ratio = (WHITE_TARGET / max(last.levels.white, 1.0)) ** GAMMA_Y
    return float(min(max(last.gain * min(max(ratio, 1 / 4), 4), min_gain), max_gain))


def tune_gain(camera: Camera, meter: LevelMeter, exposure_us: int, start_gain: float,
              min_gain: float, max_gain: float) -> tuple[list[Step], list[str]]:
    """Walk the gain until the white border is within TARGET_TOLERANCE of WHITE_TARGET, unclipped."""
    gain = min(max(start_gain, min_gain), max_gain)
    warnings: list[str] = []
    steps = [_measure_at(camera, meter, exposure_us, gain)]
    for _ in range(MAX_STEPS):
        levels = steps[-1].levels
        too_bright = levels.clipped > CLIPPED_MAX or levels.white > WHITE_TARGET * (1 + TARGET_TOLERANCE)
        too_dark = levels.white < WHITE_TARGET * (1 - TARGET_TOLERANCE)
        if not (too_bright or too_dark):
            break
        if too_dark and gain >= max_gain:
            what = "white border" if levels.on_markers else "scene (99th percentile)"
            warnings.append(
                f"still too dark at the sensor's maximum gain {max_gain:.1f}: {what} at {levels.white:.0f}, "
                f"want {WHITE_LOW:.0f}..{WHITE_HIGH:.0f}. Add light on the scene, use bigger markers or a "
                f"lower motion.max_speed_mm_s so the exposure ({exposure_us / 1000:.2f} ms) can be longer")
            break
        if too_bright and gain <= min_gain:
            warnings.append(f"the white border clips at the minimum gain {min_gain:g}: the scene is brighter "
                            f"than needed; a shorter exposure (camera.exposure_us) would also cut blur")
            break
        gain = float(min(max(_next_gain(steps, min_gain, max_gain), min_gain), max_gain))
        steps.append(_measure_at(camera, meter, exposure_us, gain))
    else:
        warnings.append(f"gain did not settle in {MAX_STEPS} steps (white {steps[-1].levels.white:.0f}); "
                        f"lighting may be changing")
    if not all(s.read_back for s in steps):
        warnings.append(f"the camera never read back some settings within {SETTLE_CAP_FRAMES} frames: "
                        f"those were measured anyway (see the gain walk)")
    return steps, warnings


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
        steps, warnings = tune_gain(
            camera, meter, plan.exposure_us, plan.gain, plan.limits.min_gain, plan.limits.max_gain)
        last = steps[-1]
        gain, levels, applied_exposure, digital = last.gain, last.levels, last.exposure_us, last.digital_gain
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
    return Result(applied_exposure, round(gain, 3), levels, digital, rate, n, warnings, steps), plan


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
        "gain walk (frames waited until the camera's metadata read the setting back):",
    ]
    for step in result.steps:
        what = "white border" if step.levels.on_markers else "scene"
        late = "" if step.read_back else f" (never read back: measured anyway)"
        lines.append(f"  gain {step.gain:5.2f}: {what} {step.levels.white:5.1f} after {step.waited_frames} frames{late}")
    lines += ["motion limit at this exposure (blur <= gamma x q):"]
    for obj in marker_set(cfg.markers).objects:
        size = min(f.size for f in obj.faces)
        lines.append(f"  {obj.name:<14} {size:5.1f} mm squares: "
                     f"{max_speed_for(result.exposure_us, size / 6, plan.gamma):6.0f} mm/s")
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)
