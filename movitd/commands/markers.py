"""`movitd markers`: print marker faces, bracelet strips and calibration boards."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from .. import config
from ..calibrate_camera import BoardSpecError
from ..printing import MM_PER_INCH, board_image, bracelet_strip, marker_face
from ..vision.geometry import bracelet_model


def configure(parser: argparse.ArgumentParser) -> None:
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--board", help="a ChArUco board, charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT")
    what.add_argument("--config", help="every marker and bracelet strip of this config, one PNG each")
    what.add_argument("--id", type=int, help="a single marker face with this id")
    parser.add_argument("--size-mm", type=float, default=40.0, help="--id: black square side")
    parser.add_argument("--dictionary", default="DICT_4X4_50", help="--id: ArUco dictionary")
    parser.add_argument("--dpi", type=float, default=600.0)
    parser.add_argument("--output", "-o", type=Path, required=True, help="PNG file (a folder with --config)")


def _write(path: Path, image: np.ndarray, dpi: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")
    h, w = image.shape[:2]
    print(f"wrote {path}: {w}x{h} px = {w / dpi * MM_PER_INCH:.1f} x {h / dpi * MM_PER_INCH:.1f} mm at {dpi:g} dpi")


def main(args: argparse.Namespace) -> int:
    try:
        if args.board:
            _write(args.output, board_image(args.board, args.dpi), args.dpi)
        elif args.id is not None:
            if not hasattr(cv2.aruco, args.dictionary):
                raise BoardSpecError(f"{args.dictionary!r} is not a cv2.aruco dictionary")
            face, printed = marker_face(args.dictionary, args.id, args.size_mm, args.dpi)
            _write(args.output, face, args.dpi)
            print(f"  black square {printed:.2f} mm (asked {args.size_mm:g})")
        else:
            cfg = config.load(args.config)
            m = cfg.markers
            for name, obj in [("reference", m.reference), *m.singles.items()]:
                face, printed = marker_face(m.dictionary, obj.id, obj.size_mm, args.dpi)
                _write(args.output / f"{name}-id{obj.id}.png", face, args.dpi)
                print(f"  black square {printed:.2f} mm (config {obj.size_mm:g})")
                if abs(printed - obj.size_mm) > 0.001 * obj.size_mm:
                    print(f"  set its size_mm: {printed:.2f} in the config (or measure the print and set that)")
            for name, b in m.bracelets.items():
                strip, w_mm, printed = bracelet_strip(m.dictionary, b.ids, b.diameter_mm, b.face_size_mm, args.dpi)
                _write(args.output / f"bracelet-{name}.png", strip, args.dpi)
                print(f"  {len(b.ids)} faces {w_mm:.2f} mm wide for a {b.diameter_mm:g} mm limb, "
                      f"black squares {printed:.2f} mm")
                model = bracelet_model(name, b.ids, b.diameter_mm, b.face_size_mm).faces[0].size
                if abs(printed - model) > 0.001 * model:
                    # a 0.5 % larger square reads 0.5 % nearer: tell the tracker what was printed
                    print(f"  the tracker assumes {model:.2f} mm: set markers.bracelets.{name}.face_size_mm: "
                          f"{printed:.2f} (or measure the print and set that)")
    except (BoardSpecError, config.ConfigError, OSError, cv2.error) as e:
        print(f"movitd markers: {e}", file=sys.stderr)
        return 2
    return 0
