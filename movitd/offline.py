"""The live pipeline over a recording (`movitd track`, commands/track.py), as fast as the CPU allows.

Researchers reprocess sessions with it, and it is how the pipeline is measured: the same Tracker
as `movitd run`, one NDJSON record per frame, and a summary at the end.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Callable, Iterator

from . import calibration as calib
from .camera import row_time_s
from .camera.base import EndOfStream
from .camera.images import ImageFolderCamera
from .config import Config
from .pipeline import Tracker, TrackerOptions
from .records import FrameRecord, Tally
from .vision.geometry import marker_set

log = logging.getLogger(__name__)


@dataclasses.dataclass
class Summary:
    tally: Tally = dataclasses.field(default_factory=Tally)
    seconds: float = 0.0
    total: int | None = None  # frames in the source, when it says
    calibration: str = ""  # what the frames were measured with

    def expect(self, total: int | None) -> None:
        self.total = total

    def text(self) -> str:
        t = self.tally
        rows = [f"frames: {t.frames}"] + ([f"calibration: {self.calibration}"] if self.calibration else []) + \
            [f"reference seen: {t.percent(t.reference):.1f}%"]
        rows += [f"{name}: tracked {t.percent(c):.1f}%" for name, c in t.tracked.items()]
        rows += [f"median reprojection error: {t.median_reproj_px:.3f} px",
                 f"time: {1e3 * self.seconds / max(t.frames, 1):.2f} ms/frame"]
        return "\n".join(rows)


def record_dict(record: FrameRecord, cfg: Config) -> dict:
    """A record as `movitd track` writes it: exposure and gain only when the config states the
    recording's (camera.exposure_us set); unknown values are left out, never written as 0 or 1.0."""
    d = record.to_dict()
    if cfg.camera.exposure_us is None:
        d.pop("exposure_us", None)
        d.pop("gain", None)
    return d


def track(cfg: Config, source: Path, with_markers: bool = False,
          on_open: Callable[[int | None], None] = lambda frames: None,
          on_calibration: Callable[[calib.CameraCalibration], None] = lambda cal: None) -> Iterator[FrameRecord]:
    """One record per frame of a video file or image folder, in order; `on_open` learns the length,
    `on_calibration` the intrinsics the frames are measured with (the file's, or the nominal OV5647's)."""
    cam_cfg = dataclasses.replace(cfg.camera, backend="images", path=source, loop=False)
    camera = ImageFolderCamera(cam_cfg, cfg.camera.exposure_us or 0, realtime=False)
    if cfg.camera.exposure_us is not None:  # the config describes the camera that made the recording
        camera.set_exposure(cfg.camera.exposure_us, cfg.camera.gain)
    camera.open()
    try:
        on_open(camera.frame_count)
        frame = camera.read()
        size = (frame.image.shape[1], frame.image.shape[0])
        cal = calib.for_camera(cfg.camera.calibration, size)  # the recording's own size
        on_calibration(cal)
        tracker = Tracker(marker_set(cfg.markers), cfg.markers.dictionary, cal,
                          # the rolling shutter of the camera the config describes, which made the recording
                          TrackerOptions(with_markers=with_markers, blur_gamma=cfg.motion.blur_gamma,
                                         row_time_s=row_time_s(cfg) if cfg.camera.mode == size else None))
        while True:
            try:
                yield tracker.process(frame)
            finally:
                frame.release()
            frame = camera.read()
    except EndOfStream:
        return
    finally:
        camera.close()
