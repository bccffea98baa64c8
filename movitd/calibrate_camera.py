"""`movitd calibrate-camera IMAGES... --board charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT --output camera.yml`

Intrinsics from photos of a ChArUco board: OpenCV's CharucoDetector finds the chessboard
corners, the board maps them to 3-D points, cv2.calibrateCamera fits the lens. Views with too few
corners are named and left out. The result is written with calibration.save (FileStorage YAML
with image size and RMS reprojection error) and read back by calibration.load.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2

from . import calibration
from .camera.images import UnreadableFrame, read_gray

MIN_CORNERS = 6  # fewer and the view's homography is barely determined
ADVISED_VIEWS = 10  # hw/README.md asks for 10-20 views; fewer fit the lens to too little of the field
# what a photo of the wrong board is searched for, to say which dictionary it shows
OTHER_DICTIONARIES = ("DICT_4X4_50", "DICT_5X5_100", "DICT_6X6_250", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                      "DICT_APRILTAG_36h11")


class BoardSpecError(ValueError):
    pass


class TooFewViews(ValueError):
    """Not enough usable photos; `views` says what was wrong with each."""

    def __init__(self, message: str, views: list):
        super().__init__(message)
        self.views = views


@dataclass(frozen=True)
class BoardSpec:
    cols: int  # squares across
    rows: int  # squares down
    square_mm: float
    marker_mm: float
    dictionary: str
    legacy: bool = False  # OpenCV < 4.6 layout (only differs for an even number of rows)

    def board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_mm, d)
        b.setLegacyPattern(self.legacy)
        return b

    def __str__(self) -> str:
        return (f"charuco:{self.cols}x{self.rows}:{self.square_mm:g}:{self.marker_mm:g}:{self.dictionary}"
                + (":legacy" if self.legacy else ""))


def parse_board(text: str) -> BoardSpec:
    """`charuco:5x7:40:20:DICT_6X6_250[:legacy]`."""
    parts = text.split(":")
    usage = "expected charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT[:legacy], e.g. charuco:5x7:40:20:DICT_6X6_250"
    if len(parts) not in (5, 6) or parts[0] != "charuco" or (len(parts) == 6 and parts[5] != "legacy"):
        raise BoardSpecError(f"board {text!r}: {usage}")
    try:
        cols, rows = (int(x) for x in parts[1].lower().split("x"))
        square, marker = float(parts[2]), float(parts[3])
    except ValueError:
        raise BoardSpecError(f"board {text!r}: {usage}") from None
    if cols < 2 or rows < 2 or square <= 0 or not 0 < marker < square:
        raise BoardSpecError(f"board {text!r}: needs at least 2x2 squares and 0 < marker < square")
    if not (parts[4].startswith("DICT_") and hasattr(cv2.aruco, parts[4])):
        raise BoardSpecError(f"board {text!r}: {parts[4]!r} is not a cv2.aruco dictionary")
    return BoardSpec(cols, rows, square, marker, parts[4], len(parts) == 6)


@dataclass
class ViewResult:
    path: Path
    corners: int
    used: bool
    reason: str = ""


def calibrate(paths: list[Path], spec: BoardSpec, min_corners: int = MIN_CORNERS
              ) -> tuple[calibration.CameraCalibration, list[ViewResult]]:
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    object_points, image_points, views = [], [], []
    size: tuple[int, int] | None = None
    for path in paths:
        try:
            gray = read_gray(path)
        except UnreadableFrame as e:  # says which: truncated JPEG, not an image, unreadable file
            views.append(ViewResult(path, 0, False, str(e).removeprefix(f"{path}: ")))
            continue
        view_size = (gray.shape[1], gray.shape[0])
        if size is not None and view_size != size:
            views.append(ViewResult(path, 0, False, f"is {view_size[0]}x{view_size[1]}, the others {size[0]}x{size[1]}"))
            continue
        corners, ids, _, _ = detector.detectBoard(gray)
        n = 0 if ids is None else len(ids)
        if n < min_corners:
            why = f"only {n} board corners found (need {min_corners})"
            if n == 0:
                why += _why_no_corners(gray, spec)
            views.append(ViewResult(path, n, False, why))
            continue
        obj, img = board.matchImagePoints(corners, ids)
        size = view_size
        object_points.append(obj)
        image_points.append(img)
        views.append(ViewResult(path, n, True))
    if len(object_points) < 3 or size is None:
        raise TooFewViews(f"need at least 3 usable views, have {len(object_points)}", views)
    rms, k, dist, _, _ = cv2.calibrateCamera(object_points, image_points, size, None, None)
    cal = calibration.CameraCalibration(k, dist.reshape(1, -1), size, float(rms), f"calibrate-camera {spec}")
    return cal, views


def _why_no_corners(gray, spec: BoardSpec) -> str:
    """A board with no corner found: markers of another dictionary, or none at all, said as such."""
    own = _marker_count(gray, spec.dictionary)
    if own:
        return (f": {own} {spec.dictionary} markers seen but no chessboard corner between them "
                f"(COLSxROWS {spec.cols}x{spec.rows} or the legacy layout wrong?)")
    for name in OTHER_DICTIONARIES:
        if name != spec.dictionary:
            n = _marker_count(gray, name)
            if n >= 2:
                return f": no {spec.dictionary} marker, but {n} {name} markers: is the board {name}?"
    return f": no {spec.dictionary} marker in the image (board out of view, blurred or too dark?)"


def _marker_count(gray, dictionary: str) -> int:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    _, ids, _ = cv2.aruco.ArucoDetector(d).detectMarkers(gray)
    return 0 if ids is None else len(ids)
