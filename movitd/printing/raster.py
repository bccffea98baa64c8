"""Print-ready PNGs of the calibration board, marker faces and bracelet strips (`movitd markers --format png`).

Sizes are exact at the given DPI only if every code cell is a whole number of pixels, so cells
are rounded to whole pixels and the size that will actually print is reported next to the
configured one. Print at 100 % ("actual size"), then measure the black square with a ruler.

MoViT faces: the black square (the config's size, 6q for a 4x4 code: 1q black border + 4q code)
inside a 1q white border, the quiet zone the detector needs. A bracelet strip puts its faces side
by side, each w = D·tan(π/n) wide, with fold lines between them.
"""

from __future__ import annotations


import cv2
import numpy as np

from ..calibrate_camera import parse_board
from ..vision.geometry import face_width

MM_PER_INCH = 25.4
FOLD_GRAY = 160


def px(mm: float, dpi: float) -> float:
    return mm / MM_PER_INCH * dpi


def marker_face(dictionary: str, marker_id: int, black_mm: float, dpi: float) -> tuple[np.ndarray, float]:
    """One face: black square with a one-cell white border; returns (image, printed black-square mm)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    cells = d.markerSize + 2  # code + its black border
    cell_px = max(1, round(px(black_mm, dpi) / cells))
    black = cv2.aruco.generateImageMarker(d, marker_id, cells * cell_px, borderBits=1)
    face = cv2.copyMakeBorder(black, cell_px, cell_px, cell_px, cell_px, cv2.BORDER_CONSTANT, value=255)
    return face, cells * cell_px / dpi * MM_PER_INCH


def bracelet_strip(dictionary: str, ids: tuple[int, ...], diameter_mm: float, face_mm: float | None,
                   dpi: float) -> tuple[np.ndarray, float, float]:
    """The faces of one bracelet side by side; returns (image, face width mm, printed black mm)."""
    w_mm = face_width(diameter_mm, len(ids))
    black_mm = face_mm if face_mm is not None else 0.75 * w_mm
    w_px = round(px(w_mm, dpi))
    strip = np.full((w_px, w_px * len(ids)), 255, np.uint8)
    printed = black_mm
    for k, marker_id in enumerate(ids):
        face, printed = marker_face(dictionary, marker_id, black_mm, dpi)
        if face.shape[0] > w_px:  # the white border may overlap the neighbour's; the black may not
            cut = (face.shape[0] - w_px + 1) // 2
            face = face[cut:cut + w_px, cut:cut + w_px]
        y0 = (w_px - face.shape[0]) // 2
        x0 = k * w_px + (w_px - face.shape[1]) // 2
        strip[y0:y0 + face.shape[0], x0:x0 + face.shape[1]] = face
        if k:
            strip[:, k * w_px] = FOLD_GRAY
    cv2.rectangle(strip, (0, 0), (strip.shape[1] - 1, strip.shape[0] - 1), FOLD_GRAY, 1)
    return strip, w_mm, printed


def board_image(spec_text: str, dpi: float, margin_mm: float = 10.0) -> np.ndarray:
    """The board with squares of exactly SQUARE_MM (whole pixels), inside a white margin."""
    spec = parse_board(spec_text)
    square_px = round(px(spec.square_mm, dpi))
    margin = round(px(margin_mm, dpi))
    size = (spec.cols * square_px + 2 * margin, spec.rows * square_px + 2 * margin)
    return spec.board().generateImage(size, marginSize=margin, borderBits=1)
