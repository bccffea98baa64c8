"""`movitd markers`: print the kit — bracelet nets, the reference, singles, the ChArUco board.

    movitd markers --config CFG --out DIR [--paper a4|letter] [--format svg,pdf,png] [--board SPEC]
    movitd markers --board SPEC -o board.pdf|board.svg|board.png
    movitd markers --id N --size-mm S -o face.pdf|.svg|.png

SVG and PDF are vector at true size in mm, whatever the printer's resolution; PNG sizes depend
on --dpi and are rounded to whole pixels per code cell (the tool says what that changes).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from .. import config
from ..calibrate_camera import BoardSpecError, parse_board
from ..printing import MM_PER_INCH, board_image, bracelet_strip, marker_face
from ..printing import layout
from ..printing.vector import PAPERS_MM, write
from ..vision.geometry import bracelet_model

FORMATS = ("svg", "pdf", "png")
# a board that fits both A4 and US Letter inside the sheet frame (calibrate-camera --board the same)
DEFAULT_BOARD = "charuco:5x7:30:15:DICT_6X6_250"


def _formats(text: str) -> tuple[str, ...]:
    out = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise argparse.ArgumentTypeError(f"formats are {', '.join(FORMATS)} (comma-separated), got {text!r}")
    return out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="every bracelet net, the reference and the singles of this config, "
                                         "and a calibration board")
    parser.add_argument("--board", help=f"a ChArUco board, charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT "
                                        f"(with --config default {DEFAULT_BOARD})")
    parser.add_argument("--id", type=int, help="a single marker face with this id")
    parser.add_argument("--size-mm", type=float, default=40.0, help="--id: black square side")
    parser.add_argument("--dictionary", default="DICT_4X4_50", help="--id: ArUco dictionary")
    parser.add_argument("--paper", choices=sorted(PAPERS_MM), default="a4", help="sheet size (default a4)")
    parser.add_argument("--format", type=_formats, help="svg,pdf,png (default svg,pdf with --config; "
                                                        "else from the output file's suffix)")
    parser.add_argument("--dpi", type=float, default=600.0, help="PNG only")
    parser.add_argument("--output", "--out", "-o", type=Path, required=True,
                        help="a folder with --config, else a .svg, .pdf or .png file")


def _write_png(path: Path, image: np.ndarray, dpi: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")
    h, w = image.shape[:2]
    print(f"wrote {path}: {w}x{h} px = {w / dpi * MM_PER_INCH:.1f} x {h / dpi * MM_PER_INCH:.1f} mm at {dpi:g} dpi")


def _said(paths: list[Path], paper: str) -> None:
    w, h = PAPERS_MM[paper]
    for p in paths:
        print(f"wrote {p} ({paper.upper()} {w:g} x {h:g} mm, vector at true size)")


def _config_pngs(m: config.MarkersConfig, out: Path, dpi: float) -> None:
    for name, obj in [("reference", m.reference), *m.singles.items()]:
        if getattr(obj, "ids", None):
            print(f"  {name}: a reference body prints as SVG/PDF only (its net); skipped in PNG")
            continue
        face, printed = marker_face(m.dictionary, obj.id, obj.size_mm, dpi)
        _write_png(out / f"{name}-id{obj.id}.png", face, dpi)
        print(f"  black square {printed:.2f} mm (config {obj.size_mm:g})")
        if abs(printed - obj.size_mm) > 0.001 * obj.size_mm:
            print(f"  set its size_mm: {printed:.2f} in the config (or measure the print and set that)")
    for name, b in m.bracelets.items():
        # the faces lie on the polygon round the band's outside: D + 2t (geometry.bracelet_model)
        strip, w_mm, printed = bracelet_strip(m.dictionary, b.ids, b.diameter_mm + 2.0 * b.thickness_mm,
                                              b.face_size_mm, dpi)
        _write_png(out / f"bracelet-{name}.png", strip, dpi)
        print(f"  {len(b.ids)} faces {w_mm:.2f} mm wide for a {b.diameter_mm:g} mm limb, black squares {printed:.2f} mm")
        model = bracelet_model(name, b.ids, b.diameter_mm, b.face_size_mm, b.thickness_mm).faces[0].size
        if abs(printed - model) > 0.001 * model:
            # a 0.5 % larger square reads 0.5 % nearer: tell the tracker what was printed
            print(f"  the tracker assumes {model:.2f} mm: set markers.bracelets.{name}.face_size_mm: "
                  f"{printed:.2f} (or measure the print and set that)")


def _reference_items(m: config.MarkersConfig) -> list[layout.Item]:
    ref = m.reference
    if getattr(ref, "ids", None):
        from ..vision.geometry import reference_net  # the reference body's net (config markers.reference.ids)
        return [layout.reference_net_item(m.dictionary, reference_net(ref))]
    return [layout.flat_marker_item("reference", m.dictionary, ref.id, ref.size_mm,
                                    "; flat on the lower back, top edge toward the head")]


def _config_sheets(m: config.MarkersConfig, board: str, paper: str) -> dict[str, list]:
    _, _, width, _ = layout.content_box(paper)
    nets = [it for name, b in m.bracelets.items()
            for it in layout.bracelet_items(name, m.dictionary, b.ids, b.diameter_mm + 2.0 * b.thickness_mm,
                                              b.face_size_mm, width)]
    flats = _reference_items(m) + [layout.flat_marker_item(name, m.dictionary, s.id, s.size_mm)
                                   for name, s in m.singles.items()]
    for it in nets + flats:
        if it.note:
            print(f"  {it.note}")
    sheets = {"bracelets": layout.pack(nets, "bracelets", "movitd bracelets: cut, fold, glue round the limb", paper)
              if nets else [],
              "markers": layout.pack(flats, "markers", "movitd reference and single markers", paper)}
    sheets["board"] = _board_sheets(board, paper)
    return sheets


def _board_sheets(text: str, paper: str) -> list:
    spec = parse_board(text)
    item = layout.board_item(spec)
    try:
        return layout.pack([item], "board", "movitd calibration board", paper)
    except layout.LayoutError as e:
        best = layout.largest_board_square_mm(spec.cols, spec.rows, paper)
        raise layout.LayoutError(f"{e}: a {spec.cols}x{spec.rows} board fits with squares up to {best:g} mm "
                                 f"(e.g. charuco:{spec.cols}x{spec.rows}:{best:g}:{best / 2:g}:{spec.dictionary})") from None


def _single_file_formats(args: argparse.Namespace) -> tuple[str, ...]:
    if args.format:
        return args.format
    suffix = args.output.suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        raise BoardSpecError(f"{args.output}: say --format, or end the file name in .svg, .pdf or .png")
    return (suffix,)


def _single_file(args: argparse.Namespace) -> None:
    formats = _single_file_formats(args)
    out = args.output
    if args.id is not None and not hasattr(cv2.aruco, args.dictionary):
        raise BoardSpecError(f"{args.dictionary!r} is not a cv2.aruco dictionary")
    if "png" in formats:
        png = out.with_suffix(".png")
        if args.board:
            _write_png(png, board_image(args.board, args.dpi), args.dpi)
        else:
            face, printed = marker_face(args.dictionary, args.id, args.size_mm, args.dpi)
            _write_png(png, face, args.dpi)
            print(f"  black square {printed:.2f} mm (asked {args.size_mm:g})")
    vec = tuple(f for f in formats if f != "png")
    if vec:
        if args.board:
            sheets = _board_sheets(args.board, args.paper)
        else:
            item = layout.flat_marker_item(f"marker {args.id}", args.dictionary, args.id, args.size_mm)
            sheets = layout.pack([item], "marker", "movitd marker", args.paper)
        _said(write(sheets, out.parent, out.stem, vec), args.paper)


def main(args: argparse.Namespace) -> int:
    chosen = [o for o, v in (("--config", args.config), ("--id", args.id)) if v is not None]
    try:
        if len(chosen) > 1:
            raise BoardSpecError("give --config or --id, not both")
        if not chosen and not args.board:
            raise BoardSpecError("say what to print: --config CFG, --board SPEC or --id N")
        if args.config is None:
            _single_file(args)
            return 0
        cfg = config.load(args.config)
        formats = args.format or ("svg", "pdf")
        if "png" in formats:
            _config_pngs(cfg.markers, args.output, args.dpi)
            if args.board:
                _write_png(args.output / "board.png", board_image(args.board, args.dpi), args.dpi)
        vec = tuple(f for f in formats if f != "png")
        if vec:
            for stem, sheets in _config_sheets(cfg.markers, args.board or DEFAULT_BOARD, args.paper).items():
                if sheets:
                    _said(write(sheets, args.output, stem, vec), args.paper)
            print(f"  board: movitd calibrate-camera ... --board {args.board or DEFAULT_BOARD}")
            print("  print at 100 % (actual size); check the 100 mm scale bar with a ruler before cutting")
    except (BoardSpecError, layout.LayoutError, config.ConfigError, OSError, cv2.error) as e:
        print(f"movitd markers: {e}", file=sys.stderr)
        return 2
    return 0
