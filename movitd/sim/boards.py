"""Printed ArUco boards seen by a hand-held camera: recall material unlike the robot's own markers.

Real recordings made elsewhere hold plain ArUco markers in layouts movitd's kit never uses:
boards whose markers touch at their corners (markers on a chessboard's black squares), tight
grids, oblique views and small faces at 640x480. These frames are rendered with known corners so
that a test can ask, frame by frame, whether the tracker finds every marker OpenCV's default
detector finds. The board lies in its own plane (z = 0, mm); the camera looks at it obliquely and
shakes a little from frame to frame, as a hand holds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..vision.geometry import Pose

LAYOUTS = ("chessboard", "tight", "spaced")
# the flat board is drawn at this many pixels a millimetre, then warped into the frame
SHEET_PX_PER_MM = 4.0


@dataclass(frozen=True)
class Board:
    """Markers of `dictionary` laid out on a sheet: ids, and each marker's outline on it (mm, black square)."""

    dictionary: str
    ids: tuple[int, ...]
    corners_mm: np.ndarray  # (n, 4, 2) TL, TR, BR, BL of each black square, y down the sheet
    size_mm: tuple[float, float]  # the sheet
    marker_mm: float

    @classmethod
    def make(cls, dictionary: str, layout: str, rows: int, cols: int, marker_mm: float, first_id: int = 0) -> "Board":
        """`chessboard`: markers on alternate squares, touching at their corners; `tight`: a grid with
        a tenth of a marker between them; `spaced`: half a marker."""
        if layout not in LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}: one of {', '.join(LAYOUTS)}")
        gap = {"chessboard": 0.0, "tight": 0.1, "spaced": 0.5}[layout] * marker_mm
        margin = marker_mm
        outlines, step = [], marker_mm + gap
        for r in range(rows):
            for c in range(cols):
                if layout == "chessboard" and (r + c) % 2:
                    continue
                x0, y0 = margin + c * step, margin + r * step
                outlines.append([[x0, y0], [x0 + marker_mm, y0], [x0 + marker_mm, y0 + marker_mm], [x0, y0 + marker_mm]])
        n = len(outlines)
        size = (2 * margin + cols * step - gap, 2 * margin + rows * step - gap)
        return cls(dictionary, tuple(range(first_id, first_id + n)), np.array(outlines, float), size, marker_mm)

    def sheet(self) -> np.ndarray:
        """The printed sheet, 8-bit grey, SHEET_PX_PER_MM pixels a millimetre."""
        k = SHEET_PX_PER_MM
        w, h = int(round(self.size_mm[0] * k)), int(round(self.size_mm[1] * k))
        out = np.full((h, w), 235, np.uint8)
        aruco = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        px = int(round(self.marker_mm * k))
        for marker_id, quad in zip(self.ids, self.corners_mm):
            img = cv2.aruco.generateImageMarker(aruco, marker_id, px)
            x0, y0 = int(round(quad[0, 0] * k)), int(round(quad[0, 1] * k))
            out[y0:y0 + px, x0:x0 + px] = np.where(img > 127, 235, 25).astype(np.uint8)
        return out

    def centre_id(self) -> int:
        """The marker nearest the sheet's middle (a recording's reference)."""
        mid = np.array(self.size_mm) / 2
        d = [float(np.linalg.norm(q.mean(axis=0) - mid)) for q in self.corners_mm]
        return self.ids[int(np.argmin(d))]


def view(distance_mm: float, tilt_deg: float, turn_deg: float = 0.0) -> Pose:
    """A camera pose looking at the board's middle from `distance_mm`, tilted about the board's x axis
    by `tilt_deg` and turned about its normal by `turn_deg` (board -> camera)."""
    a, b = math.radians(tilt_deg), math.radians(turn_deg)
    rz = np.array([[math.cos(b), -math.sin(b), 0.0], [math.sin(b), math.cos(b), 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    return Pose(rx @ rz, np.array([0.0, 0.0, distance_mm]))


def render(board: Board, sheet: np.ndarray, pose: Pose, camera_matrix: np.ndarray, size: tuple[int, int],
           rng: np.random.Generator, noise: float = 3.0, blur_px: float = 0.7) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """The board at `pose` (its middle at the pose's origin) through a pinhole camera on a mottled
    background, with sensor noise: the 8-bit frame and each marker's true corners (px) in it."""
    w, h = size
    centre = np.array(board.size_mm) / 2
    k = SHEET_PX_PER_MM

    def project(mm: np.ndarray) -> np.ndarray:
        # the board's frame: x right and y down the sheet, z away from the camera facing it
        pts = np.column_stack([mm[:, 0] - centre[0], mm[:, 1] - centre[1], np.zeros(len(mm))])
        cam = pts @ pose.R.T + pose.t
        uv = cam @ camera_matrix.T
        return uv[:, :2] / uv[:, 2:3]

    sheet_corners = np.array([[0, 0], [board.size_mm[0], 0], [board.size_mm[0], board.size_mm[1]], [0, board.size_mm[1]]])
    dst = project(sheet_corners).astype(np.float32)
    src = (sheet_corners * k - 0.5).astype(np.float32)
    H = cv2.getPerspectiveTransform(src, dst)
    # the sheet's pixels are finer than the frame's: blurred to the frame's scale before the warp
    scale = float(np.sqrt(abs(np.linalg.det(H[:2, :2])))) or 1.0
    src_img = cv2.GaussianBlur(sheet, (0, 0), max(0.5 / scale, 0.3))
    background = cv2.GaussianBlur(rng.uniform(40, 200, (h // 8 + 1, w // 8 + 1)).astype(np.float32), (0, 0), 1.5)
    frame = cv2.resize(background, (w, h), interpolation=cv2.INTER_CUBIC)
    warped = cv2.warpPerspective(src_img.astype(np.float32), H, (w, h), flags=cv2.INTER_LINEAR, borderValue=-1.0)
    frame = np.where(warped >= 0, warped, frame)
    if blur_px > 0:
        frame = cv2.GaussianBlur(frame, (0, 0), blur_px)
    frame = frame + rng.normal(0.0, noise, frame.shape)
    corners = {i: project(q) for i, q in zip(board.ids, board.corners_mm)}
    return np.clip(frame, 0, 255).astype(np.uint8), corners


def shaky(base: Pose, frames: int, rng: np.random.Generator, shake_deg: float = 0.6,
          shake_mm: float = 3.0) -> list[Pose]:
    """A hand-held camera's poses: `base` with a small random walk of turn and offset each frame."""
    out, R, t = [], base.R.copy(), base.t.copy()
    for _ in range(frames):
        out.append(Pose(R.copy(), t.copy()))
        dr = cv2.Rodrigues(rng.normal(0.0, math.radians(shake_deg), 3))[0]
        R, t = dr @ R, t + rng.normal(0.0, shake_mm, 3)
    return out
