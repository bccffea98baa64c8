"""How far a face seen for the first time moved by the next frame, measured by matching its appearance.

The re-find (MarkerDetector.track) starts from predicted corners and catches a face only within
about half a grid cell of them. A face seen in one frame has no image velocity, and when its
object has none either (just found again: a limb coming back into view, or the first frames), its
prediction is where it was. A limb coming back in moves 1-2 cells a frame on the bench scene
(bench/bench_speed.py), so every such face needed a window search, 0.3-0.8 ms with ArUco and the
full corner checks. Matching the face's last appearance (cv2.matchTemplate, decimated to keep 2 px
a cell, ~50 us a face) finds where it went, and the re-find starts from there.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .search import decimated, power_of_two

MATCH_REACH_CELLS = 2.5  # how far a face is looked for around where it was (the re-find catches half a cell more)
MATCH_MIN_SCORE = 0.6  # normalized correlation below this: no match, the face keeps its last corners
MATCH_CELL_PX = 2.0  # matched at the coarsest power-of-two decimation that keeps a code cell this wide


class Appearances:
    """The last appearance of the faces seen for the first time, for one frame."""

    def __init__(self, cells: int):
        self.cells = cells  # grid cells across a face's black square
        # marker id -> (t, x0, y0, d, its pixels decimated by d, how far to look for it in pixels)
        self._seen: dict[int, tuple[int, int, int, int, np.ndarray, int]] = {}

    def clear(self) -> None:
        self._seen.clear()

    def remember(self, gray: np.ndarray, t: int, faces: list[tuple[int, np.ndarray]]) -> None:
        """The pixels of each (marker id, corners (4, 2)) face at t; faces remembered before are forgotten."""
        self._seen = {}
        h, w = gray.shape[:2]
        for marker_id, corners in faces:
            c = corners.tolist()  # (four corners: plain floats cost less than numpy's calls)
            side = max(math.hypot(c[k][0] - c[k - 1][0], c[k][1] - c[k - 1][1]) for k in range(4))
            d = power_of_two(side / (self.cells * MATCH_CELL_PX))
            # on multiples of d, so that the template and the search region share a grid
            x0, y0 = max(int(min(p[0] for p in c)) // d * d, 0), max(int(min(p[1] for p in c)) // d * d, 0)
            x1, y1 = min(int(max(p[0] for p in c)) + 2, w), min(int(max(p[1] for p in c)) + 2, h)
            if x1 - x0 >= 4 * d and y1 - y0 >= 4 * d:
                reach = int(MATCH_REACH_CELLS * side / self.cells) // d * d + d
                template = decimated(gray[y0:y1, x0:x1], d)
                if d == 1:  # a view of the frame, whose camera buffer is refilled once released: keep a copy
                    template = template.copy()
                self._seen[marker_id] = (t, x0, y0, d, template, reach)

    def moved(self, gray: np.ndarray, t_last: int, marker_id: int, corners: np.ndarray) -> np.ndarray | None:
        """The face's corners (4, 2) at t_last moved to where its appearance is in `gray`, or None
        (not remembered at t_last, or nothing there like it)."""
        seen = self._seen.get(marker_id)
        if seen is None or seen[0] != t_last:
            return None
        _, x0, y0, d, template, reach = seen
        h, w = gray.shape[:2]
        th, tw = template.shape
        rx0, ry0 = max(x0 - reach, 0), max(y0 - reach, 0)
        rx1, ry1 = min(x0 + tw * d + reach, w), min(y0 + th * d + reach, h)
        if (rx1 - rx0) // d < tw or (ry1 - ry0) // d < th:
            return None
        score = cv2.matchTemplate(decimated(gray[ry0:ry1, rx0:rx1], d), template, cv2.TM_CCOEFF_NORMED)
        _, best, _, (bx, by) = cv2.minMaxLoc(score)
        if not best >= MATCH_MIN_SCORE:
            return None
        return corners + np.array([bx * d + rx0 - x0, by * d + ry0 - y0], np.float64)
