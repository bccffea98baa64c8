"""`movitd calibrate-camera`: intrinsic calibration from ChArUco photos."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .. import calibration
from .args import output_file, positive_int
from ..calibrate_camera import ADVISED_VIEWS, MIN_CORNERS, BoardSpecError, TooFewViews, ViewResult, calibrate, parse_board


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", type=Path, help="photos of the board from different angles")
    parser.add_argument("--board", required=True, help="charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT[:legacy]")
    parser.add_argument("--output", "-o", required=True, type=output_file, help="calibration file to write (YAML)")
    parser.add_argument("--min-corners", type=positive_int, default=MIN_CORNERS)


def main(args: argparse.Namespace) -> int:
    try:
        spec = parse_board(args.board)
    except BoardSpecError as e:
        print(f"movitd calibrate-camera: {e}", file=sys.stderr)
        return 2
    missing = [p for p in args.images if not p.is_file()]
    if missing:
        print(f"movitd calibrate-camera: not found: {', '.join(map(str, missing))}", file=sys.stderr)
        return 2
    try:
        cal, views = calibrate(args.images, spec, args.min_corners)
    except TooFewViews as e:
        _print_views(e.views)
        print(f"movitd calibrate-camera: {e}", file=sys.stderr)
        return 1
    _print_views(views)
    calibration.save(cal, args.output)
    k = cal.camera_matrix
    print(f"{sum(v.used for v in views)} views, {cal.size[0]}x{cal.size[1]}, RMS {cal.rms_px:.3f} px")
    print(f"fx {k[0, 0]:.1f}  fy {k[1, 1]:.1f}  cx {k[0, 2]:.1f}  cy {k[1, 2]:.1f}  "
          f"dist {np.array2string(cal.dist_coeffs.ravel(), precision=4)}")
    print(f"wrote {args.output}")
    used = sum(v.used for v in views)
    if used < ADVISED_VIEWS:
        print(f"movitd calibrate-camera: warning: only {used} views; hw/README.md asks for {ADVISED_VIEWS}-20 "
              f"(the board near every corner and edge of the frame, tilted up to ~45 degrees): with fewer the "
              f"lens is fitted to a part of the field and the RMS looks better than the calibration is",
              file=sys.stderr)
    return 0


def _print_views(views: list[ViewResult]) -> None:
    for v in views:
        if v.used:
            print(f"used     {v.path}: {v.corners} corners")
        else:
            print(f"rejected {v.path}: {v.reason}", file=sys.stderr)
