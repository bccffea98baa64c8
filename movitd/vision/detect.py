"""Find the configured markers in a grayscale frame and locate their corners to a fraction of a pixel.

ArUco finds and identifies the quads; the corners are then re-measured from the marker's four
edges. Each edge of a MoViT face is a clean step from the 1q black border to the 1q white border,
so its position along a perpendicular profile can be read off the profile's area (unbiased under
any symmetric blur: defocus, and motion blur centred on mid-exposure). Straight lines are fitted
to those edge points in *undistorted* pixel coordinates and intersected. ArUco's own corner
refinements look at the corner's neighbourhood only and shrink small markers (see
bench/bench_corners.py); a shrunk 30 px marker reads several percent too far away.

Corners come out in two forms: `ideal` (undistorted, for PnP with the pinhole matrix and no
distortion) and `image` (in the distorted frame, for reporting).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import CameraCalibration


REFINE_MAX_MOVE_Q = 1.0 / 3.0  # grid cells a refined corner may move from the (grown) ArUco corner
MARKER_PLATEAU_MIN_Q_PX = 4.0  # grid cell size from which a marker's edges share one dark/bright level


@dataclass(frozen=True)
class Detection:
    id: int
    image: np.ndarray  # (4, 2) corners in the frame, ArUco order (TL, TR, BR, BL of the black square)
    ideal: np.ndarray  # (4, 2) the same corners with lens distortion removed (pixels of `camera_matrix`)
    sigma_px: float | None = None  # corner noise, 1 sigma per coordinate, from this marker's edge-fit residuals


@dataclass(frozen=True)
class DetectorOptions:
    refine: str = "edges"  # "edges" (ours) | "subpix" | "contour" | "none" (ArUco's own)
    samples_per_edge: int = 12
    profile_halfwidth_q: float = 0.35  # profile reaches this far into black and white borders, in q
    passes: int = 1
    aruco_defaults: bool = False  # the prototype's detector: OpenCV defaults, no refinement at all


class MarkerDetector:
    """ArUco detection restricted to configured ids, with edge-based corner refinement."""

    def __init__(self, dictionary: str, ids: set[int] | frozenset[int], calibration: CameraCalibration,
                 options: DetectorOptions = DetectorOptions()):
        self.ids = frozenset(ids)
        self.options = options
        params = cv2.aruco.DetectorParameters()
        if not options.aruco_defaults:
            params.cornerRefinementMethod = {
                "edges": cv2.aruco.CORNER_REFINE_NONE,
                "none": cv2.aruco.CORNER_REFINE_NONE,
                "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
                "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
            }[options.refine]
            params.cornerRefinementWinSize = 3
            # two adaptive-threshold windows (5 and 25 px) instead of ArUco's three (3, 13, 23), and
            # a threshold offset of 10 grey levels instead of 7: the white border gives every face
            # a strong, clean step, so this finds nearly as many markers (3 fewer of 1200) in
            # 0.47x the time (bench/bench_detector.py)
            params.adaptiveThreshWinSizeMin = 5
            params.adaptiveThreshWinSizeMax = 25
            params.adaptiveThreshWinSizeStep = 20
            params.adaptiveThreshConstant = 10
            # the white MoViT border is 1q, so a quad next to an image edge is still usable
            params.minDistanceToBorder = 2
        aruco_dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
        self._aruco = cv2.aruco.ArucoDetector(aruco_dict, params)
        self._cells = aruco_dict.markerSize + 2  # grid cells across the black square (6 for MoViT)
        self._k = calibration.camera_matrix
        self._dist = calibration.dist_coeffs
        self._undistort_needed = bool(np.any(self._dist != 0))
        m, p = options.samples_per_edge, 17
        self._t = np.linspace(0.15, 0.85, m)  # along each edge, clear of the corners
        self._s = np.linspace(-1.0, 1.0, p)  # across each edge, in units of the half-width

    def detect(self, gray: np.ndarray) -> list[Detection]:
        corners, ids, _ = self._aruco.detectMarkers(gray)
        if ids is None:
            return []
        keep = [i for i, marker_id in enumerate(ids.ravel()) if int(marker_id) in self.ids]
        if not keep:
            return []
        quads = np.array([corners[i].reshape(4, 2) for i in keep], dtype=np.float64)
        marker_ids = [int(ids.ravel()[i]) for i in keep]
        if self.options.refine == "edges" and not self.options.aruco_defaults:
            image_pts, ideal_pts = self._refine_edges(gray, quads)
        else:
            image_pts, ideal_pts = quads, self._undistort(quads)
        return [Detection(marker_ids[i], image_pts[i], ideal_pts[i]) for i in range(len(marker_ids))]

    # -- corner refinement from edges ---------------------------------------------------------

    def _undistort(self, pts: np.ndarray) -> np.ndarray:
        if not self._undistort_needed:
            return pts.copy()
        shape = pts.shape
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), self._k, self._dist, None, None, self._k,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6))
        return out.reshape(shape)

    def _distort(self, ideal: np.ndarray) -> np.ndarray:
        if not self._undistort_needed:
            return ideal.copy()
        shape = ideal.shape
        pts = ideal.reshape(-1, 2)
        k = self._k
        norm = np.column_stack([(pts[:, 0] - k[0, 2]) / k[0, 0], (pts[:, 1] - k[1, 2]) / k[1, 1],
                                np.ones(len(pts))])
        img, _ = cv2.projectPoints(norm, np.zeros(3), np.zeros(3), k, self._dist)
        return img.reshape(shape)

    def _refine_edges(self, gray: np.ndarray, quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # ArUco's quads trace the centres of the dark boundary pixels, half a pixel inside the true
        # edge: start from the quad grown by that much, so one pass is usually enough
        side = np.linalg.norm(quads - np.roll(quads, -1, axis=1), axis=2).mean(axis=1)
        centre = quads.mean(axis=1, keepdims=True)
        grown = centre + (quads - centre) * ((side + 1.0) / side)[:, None, None]
        image_pts = grown
        ideal_pts = self._undistort(image_pts)
        for _ in range(self.options.passes):
            new_ideal = self._edge_pass(gray, image_pts, ideal_pts)
            image_pts = self._distort(new_ideal)
            ideal_pts = new_ideal
        # a corner that moved more than REFINE_MAX_MOVE_Q grid cells is not a refinement: keep ArUco's
        q = side / self._cells
        moved = np.linalg.norm(image_pts - grown, axis=2) > REFINE_MAX_MOVE_Q * q[:, None]
        if np.any(moved):
            bad = np.any(moved, axis=1)
            image_pts[bad] = quads[bad]
            ideal_pts[bad] = self._undistort(quads[bad])
        return image_pts, ideal_pts

    def _edge_pass(self, gray: np.ndarray, image_pts: np.ndarray, ideal_pts: np.ndarray) -> np.ndarray:
        n = len(image_pts)
        a = image_pts  # (n, 4, 2): edge k runs from corner k to corner k+1
        b = np.roll(image_pts, -1, axis=1)
        edge = b - a
        length = np.linalg.norm(edge, axis=2, keepdims=True)
        d = edge / length
        centre = image_pts.mean(axis=1, keepdims=True)
        normal = np.stack([d[..., 1], -d[..., 0]], axis=-1)
        mid = (a + b) / 2.0
        flip = np.sum((mid - centre) * normal, axis=2, keepdims=True) < 0
        normal = np.where(flip, -normal, normal)  # outward: toward the white border
        # the border cells across edge k are as wide as the neighbouring edges are long / cells
        q = (np.roll(length, 1, axis=1) + np.roll(length, -1, axis=1)) / (2.0 * self._cells)
        half = np.clip(self.options.profile_halfwidth_q * q, 1.5, 12.0)  # (n, 4, 1) px
        # sample points: (n, 4, m, p, 2)
        t = self._t[None, None, :, None, None]
        s = self._s[None, None, None, :, None]
        base = a[:, :, None, None, :] + edge[:, :, None, None, :] * t
        pts = base + normal[:, :, None, None, :] * (s * half[:, :, None, None, :])
        m, p = len(self._t), len(self._s)
        mx = np.ascontiguousarray(pts[..., 0].reshape(n * 4 * m, p), dtype=np.float32)
        my = np.ascontiguousarray(pts[..., 1].reshape(n * 4 * m, p), dtype=np.float32)
        prof = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        # dark and bright plateaus from the profile's ends, edge position from the area between them
        k = max(2, p // 6)
        dark = prof[:, :k].mean(axis=1)
        bright = prof[:, -k:].mean(axis=1)
        # Where grid cells are big enough for the profile ends to sit on the plateaus, take the
        # whole marker's median levels: a white code cell or a dark sleeve next to one profile then
        # cannot shift its edge. On tiny markers the ends lie in the blur, and each profile's own
        # (equally compressed) ends are the better reference.
        q_min = q[:, :, 0].min(axis=1)
        big = np.repeat(q_min >= MARKER_PLATEAU_MIN_Q_PX, 4 * m)
        if np.any(big):
            dark = np.where(big, np.repeat(np.median(dark.reshape(n, -1), axis=1), 4 * m), dark)
            bright = np.where(big, np.repeat(np.median(bright.reshape(n, -1), axis=1), 4 * m), bright)
        contrast = bright - dark
        frac = (prof - dark[:, None]) / np.where(contrast > 1e-6, contrast, 1.0)[:, None]
        frac = np.clip(frac, 0.0, 1.0)
        ds = self._s[1] - self._s[0]
        area = (frac.sum(axis=1) - 0.5 * (frac[:, 0] + frac[:, -1])) * ds  # trapezoid, in s units
        offset = 1.0 - area  # edge position in s units: area = 1 - e for a step at e
        hw = np.broadcast_to(half[:, :, None, 0], (n, 4, m)).reshape(-1)
        base_flat = base[:, :, :, 0, :].reshape(-1, 2)
        nrm = np.broadcast_to(normal[:, :, None, :], (n, 4, m, 2)).reshape(-1, 2)
        edge_pts = base_flat + nrm * (offset * hw)[:, None]
        # plausible samples: real contrast, a monotone-ish step inside the window
        good = (contrast > 20.0) & (np.abs(offset) < 0.8)
        ideal_edge = self._undistort(edge_pts.reshape(-1, 1, 2)).reshape(n, 4, m, 2)
        good = good.reshape(n, 4, m)
        return _intersect_edges(ideal_edge, good, ideal_pts)


def _fit_lines(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines through weighted points: (..., m, 2) -> centroid, direction."""
    w = weights[..., None]
    wsum = np.maximum(w.sum(axis=-2), 1e-9)
    c = (points * w).sum(axis=-2) / wsum
    x = (points - c[..., None, :]) * np.sqrt(w)
    cov = np.einsum("...mi,...mj->...ij", x, x)
    _, vecs = np.linalg.eigh(cov)
    return c, vecs[..., :, 1]


def _intersect_edges(edge_pts: np.ndarray, good: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Corner k = intersection of edge k-1 (into it) and edge k (out of it)."""
    w = good.astype(np.float64)
    c, d = _fit_lines(edge_pts, w)
    # one round of outlier rejection: drop points more than 3x the median distance off their line
    nrm = np.stack([-d[..., 1], d[..., 0]], axis=-1)
    r = np.abs(np.einsum("...mi,...i->...m", edge_pts - c[..., None, :], nrm))
    med = np.median(np.where(good, r, np.nan), axis=-1, keepdims=True)
    med = np.nan_to_num(med, nan=0.0)
    w = w * (r <= np.maximum(3.0 * med, 0.05))
    c, d = _fit_lines(edge_pts, w)
    enough = w.sum(axis=-1) >= 4  # (n, 4)
    c_prev, d_prev = np.roll(c, 1, axis=1), np.roll(d, 1, axis=1)
    # solve c_prev + u d_prev = c + v d
    det = d_prev[..., 0] * (-d[..., 1]) - d_prev[..., 1] * (-d[..., 0])
    rhs = c - c_prev
    u = (rhs[..., 0] * (-d[..., 1]) - rhs[..., 1] * (-d[..., 0])) / np.where(np.abs(det) > 1e-9, det, 1.0)
    corners = c_prev + u[..., None] * d_prev
    ok = enough & np.roll(enough, 1, axis=1) & (np.abs(det) > 0.1)
    return np.where(ok[..., None], corners, fallback)
