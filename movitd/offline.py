"""`movitd track INPUT`: the live pipeline over a recording, as fast as the CPU allows.

Researchers reprocess sessions with it, and it is how the pipeline is measured: the same Tracker
as `movitd run`, one NDJSON record per frame, and a summary at the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path
from typing import IO, Callable, Iterator

from . import calibration as calib
from . import config as config_mod
from .camera.base import CameraError, EndOfStream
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

    def expect(self, total: int | None) -> None:
        self.total = total

    def text(self) -> str:
        t = self.tally
        rows = [f"frames: {t.frames}", f"reference seen: {t.percent(t.reference):.1f}%"]
        rows += [f"{name}: tracked {t.percent(c):.1f}%" for name, c in t.tracked.items()]
        rows += [f"median reprojection error: {t.median_reproj_px:.3f} px",
                 f"time: {1e3 * self.seconds / max(t.frames, 1):.2f} ms/frame"]
        return "\n".join(rows)


def track(cfg: Config, source: Path, with_markers: bool = False,
          on_open: Callable[[int | None], None] = lambda frames: None) -> Iterator[FrameRecord]:
    """One record per frame of a video file or image folder, in order; `on_open` learns the length."""
    cam_cfg = dataclasses.replace(cfg.camera, backend="images", path=source, loop=False)
    exposure_us = cfg.camera.exposure_us or 0
    camera = ImageFolderCamera(cam_cfg, exposure_us, realtime=False)
    camera.open()
    try:
        on_open(camera.frame_count)
        frame = camera.read()
        size = (frame.image.shape[1], frame.image.shape[0])
        cal = calib.for_camera(cfg.camera.calibration, size)  # the recording's own size
        tracker = Tracker(marker_set(cfg.markers), cfg.markers.dictionary, cal,
                          TrackerOptions(with_markers=with_markers))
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


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="a video file or a folder of images (sorted by name)")
    parser.add_argument("--config", required=True, help="config file (markers, calibration)")
    parser.add_argument("--output", "-o", type=Path, help="write NDJSON here instead of stdout")
    parser.add_argument("--markers", action="store_true", help="include raw per-marker poses")


def _progress(stream: IO[str], n: int, total: int | None, t0: float) -> None:
    rate = n / max(time.perf_counter() - t0, 1e-9)
    if total:
        width = 30
        done = int(width * n / total)
        stream.write(f"\r[{'#' * done}{'.' * (width - done)}] {n}/{total} {rate:.1f} fps")
    else:
        stream.write(f"\r{n} frames {rate:.1f} fps")
    stream.flush()


def main(args: argparse.Namespace) -> int:
    try:
        cfg = config_mod.load(args.config)
    except config_mod.ConfigError as e:
        log.error("%s", e)
        return 2
    if not args.input.exists():
        log.error("%s: no such file or folder", args.input)
        return 2
    out = open(args.output, "w", encoding="utf-8") if args.output else sys.stdout
    show_progress = sys.stderr.isatty()
    summary = Summary()
    t0 = time.perf_counter()
    try:
        for record in track(cfg, args.input, with_markers=args.markers, on_open=summary.expect):
            out.write(json.dumps(record.to_dict(), separators=(",", ":")) + "\n")
            summary.tally.add(record)
            if show_progress and summary.tally.frames % 10 == 0:
                _progress(sys.stderr, summary.tally.frames, summary.total, t0)
    except (calib.CalibrationError, CameraError, OSError, ValueError) as e:
        log.error("%s", e)
        return 1
    finally:
        if out is not sys.stdout:
            out.close()
    summary.seconds = time.perf_counter() - t0
    if show_progress:
        sys.stderr.write("\n")
    print(summary.text(), file=sys.stderr)
    return 0
