"""The simulated camera: a crawling infant rendered live, for running movitd without a Pi camera.

Behaves like the sensor it stands in for: frames at `camera.fps` (paced in real time unless
`camera.synthetic.realtime` is false), stamped mid-exposure on CLOCK_MONOTONIC, exposure and
gain clamped to what an OV5647 accepts and reported as applied. Every frame carries the scene's
true poses (`Frame.truth`, a movitd.sim.SceneTruth) so tests and benches can score the pipeline.
"""

from __future__ import annotations

import math
import time

from ..calibration import CameraCalibration
from ..config import Config
from ..exposure import limits_for
from ..sim.render import Renderer
from .base import CameraError, Frame

class SyntheticCamera:
    """A `Camera` (camera/base.py) whose sensor looks at movitd.sim's scene."""

    def __init__(self, cfg: Config, calibration: CameraCalibration, exposure_us: int):
        self.cfg = cfg
        size = tuple(cfg.camera.mode)
        self.calibration = calibration if tuple(calibration.size) == size else calibration.scaled(size)
        self.fps = cfg.camera.fps
        self.realtime = cfg.camera.synthetic.realtime
        self._period_ns = int(round(1e9 / self.fps))
        self._limits = limits_for(cfg.camera)
        self._exposure_us, self._gain = self._clamp(exposure_us, cfg.camera.gain)
        self._renderer: Renderer | None = None
        self._t_open_ns = 0
        self._seq = 0
        self._index = -1  # sensor frame index of the last frame delivered
        sc = cfg.camera.synthetic
        self.description = (f"synthetic {size[0]}x{size[1]} @ {self.fps:g} fps "
                            f"(seed {sc.seed}, {sc.age_group} months, {'real time' if self.realtime else 'as fast as read'})")

    def _clamp(self, exposure_us: int, gain: float) -> tuple[int, float]:
        """The simulated sensor obeys the OV5647's limits, the very ones the exposure planner uses."""
        lim = self._limits
        exposure = int(min(max(int(round(exposure_us)), math.ceil(lim.min_us)), int(lim.max_us)))
        return exposure, float(min(max(gain, lim.min_gain), lim.max_gain))

    def open(self) -> None:
        if self._renderer is None:
            self._renderer = Renderer(self.cfg, self.calibration)
        self._t_open_ns = time.monotonic_ns()
        self._seq = 0
        self._index = -1

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None:
            raise CameraError("synthetic camera read before open()")
        return self._renderer

    def read(self) -> Frame:
        renderer = self.renderer
        exposure_us, gain = self._exposure_us, self._gain
        index = self._index + 1
        if self.realtime:
            # the sensor free-runs: a reader that falls behind gets the latest frame, not a backlog
            now = time.monotonic_ns()
            latest = (now - self._t_open_ns - exposure_us * 500) // self._period_ns  # last one fully exposed
            index = max(index, int(latest))
            ready_ns = self._t_open_ns + index * self._period_ns + exposure_us * 500  # its exposure ends
            delay = (ready_ns - now) / 1e9
            if delay > 0:
                time.sleep(delay)
        t_capture_ns = self._t_open_ns + index * self._period_ns
        t_s = index * self._period_ns / 1e9
        image, truth = renderer.render(t_s, exposure_us, gain, t_ns=t_capture_ns)
        self._index = index
        frame = Frame(image=image, seq=self._seq, t_capture_ns=t_capture_ns, exposure_us=exposure_us,
                      gain=gain, truth=truth)
        self._seq += 1
        return frame

    def set_exposure(self, exposure_us: int, gain: float) -> None:
        """Applies from the next frame, clamped to the sensor's range (Frame reports what was used)."""
        self._exposure_us, self._gain = self._clamp(exposure_us, gain)

    def close(self) -> None:
        self._renderer = None
