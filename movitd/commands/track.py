"""`movitd track INPUT`: reprocess a recording, one NDJSON record per frame, summary at the end."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import IO

from .. import calibration as calib
from .. import config as config_mod
from ..camera.base import CameraError
from ..offline import Summary, record_dict, track
from .args import output_file

log = logging.getLogger("movitd.track")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", type=Path, help="a video file or a folder of images (sorted by name)")
    parser.add_argument("--config", required=True, help="config file (markers, calibration)")
    parser.add_argument("--output", "-o", type=output_file, help="write NDJSON here instead of stdout")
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


def _calibration(summary: Summary, cal: calib.CameraCalibration) -> None:
    """Said before the first record: a missing calibration must not pass unseen (positions then rest on the nominal lens)."""
    summary.calibration = str(cal.source)
    if summary.calibration.startswith("nominal"):
        log.warning("no camera.calibration in the config: measuring with the %s (datasheet lens, no distortion); "
                    "positions are only as good as that guess", cal.source)
    else:
        log.info("calibration: %s", cal.source)


def main(args: argparse.Namespace) -> int:
    try:
        cfg = config_mod.load(args.config, live_camera=False)  # frames come from INPUT, not the camera
    except config_mod.ConfigError as e:
        log.error("%s", e)
        return 2
    if not args.input.exists():
        log.error("%s: no such file or folder", args.input)
        return 2
    try:
        out = open(args.output, "w", encoding="utf-8") if args.output else sys.stdout
    except OSError as e:
        log.error("cannot write %s: %s", args.output, e.strerror or e)
        return 2
    show_progress = sys.stderr.isatty()
    summary = Summary()
    t0 = time.perf_counter()
    try:
        for record in track(cfg, args.input, with_markers=args.markers, on_open=summary.expect,
                            on_calibration=lambda cal: _calibration(summary, cal)):
            out.write(json.dumps(record_dict(record, cfg), separators=(",", ":")) + "\n")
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
