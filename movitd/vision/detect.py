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

import copy
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import CameraCalibration
from .edges import (NEXT, EdgeFit, EdgeProfiles, LensMap, compiled, median, past_border_px, quad_bounds,
                    quad_sides, rows_contiguous, track_passes)


REFINE_MAX_MOVE_Q = 1.0 / 3.0  # grid cells a refined corner may move from the (grown) ArUco corner
# A marker's four corners must be a perspective view of a square: the IPPE fit through them leaves
# < 0.25 px on good markers (~0.1 px typical); a corner 6 px off on a 100 px marker leaves > 1 px.
FIT_LIMIT_MIN_PX = 0.5
FIT_LIMIT_REL = 0.006  # of the marker's side
FIT_REJECT_FACTOR = 2.0  # no alternative fits within this many limits: drop the marker
EDGE_SCATTER_PX = 0.5  # an edge's points scatter this much (RMS) about its line: check its corners
EDGE_MISS_PX = 3.0  # edge_support_px's distance for a profile that found no edge
PREDICTED_HALFWIDTH_Q = 0.6  # track(): profiles reach this far into the borders (q), catching ±0.5q
# track() leaves smaller faces to the windows, where their edge profiles lie in the blur. From
# corners predicted on a line this had to be 30 px (at 20, 640x480 read 5.0 mm mean against 4.2); from
# the parabola (planner._predicted_corners) 20 px reads better than 30 did (640x480 bench scene:
# 4.8 / 2.4 mm against 5.0 / 2.7) and the cost there falls from 2.6 to 1.5-1.9 ms a frame
TRACK_MIN_SIDE_PX = 20.0
# A face turned further than ~65 degrees from the camera (its shortest side under 0.4 of its
# longest) is not re-found, and a bracelet seen on other faces too is not fitted over it: its short
# edges' profiles lie in the blur, its corners came out 1-1.4 px off at 73-81 degrees, and the
# bracelet fitted over it moved ~8 mm as it turned away (a speed spike, tests/test_motion.py)
MIN_FORESHORTENING = 0.4
# ... but track() re-finds it down to 0.2 (~78 degrees), for the record: the default detector reads
# such faces, and a window's ArUco for each cost several times the batch's share
TRACK_MIN_FORESHORTENING = 0.2
BORDER_PX = 1.0  # a quad this near the frame's border is a face the border cuts (cut_by_border)
# the threshold offset (grey levels) on a frame decimated by 2 or 3: its box filter halves the noise,
# and at the usual 10 its texture still made many contours; at 15 the acquisition's tiles of the
# bench scenes cost 0.66x as much (101 against 152 us a call) and found the same markers, while on
# windows any offset above 10 lost faces (bench/bench_thresholds.py). Not for the whole-frame search
# that starts tracking: on the dim-fast-small scene it found fewer faces at 15 (tracked 95.2 % instead of 97.5)
DECIMATED_THRESHOLD_OFFSET = 15
# the fine passes may move a re-found face's corners this far (grid cells) from where the coarse pass
# put them: an oblique face's coarse corners are off by up to half a cell, and its code is checked anyway
TRACK_MAX_MOVE_Q = 0.5
# track()'s passes of the usual width after its wide one: a second moved the reference's corners from
# 0.05 to 0.01 px of the truth, but the poses read the same within the benches' noise, and it cost
# an eighth of a tracked frame
TRACK_FINE_PASSES = 1
COARSE_SAMPLES_PER_EDGE = 6  # track()'s first, wide pass only brings the corners near: half the profiles
COARSE_PROFILE_SAMPLES = 13
CODE_MIN_CONTRAST = 25.0  # grey levels between the code's white and black cells
CODE_MAX_WRONG_CELLS = 1  # of 36 (the border and the 4x4 code)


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



def _detector_parameters(options: DetectorOptions) -> cv2.aruco.DetectorParameters:
    params = cv2.aruco.DetectorParameters()
    if options.aruco_defaults:
        return params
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
    params.minDistanceToBorder = 0
    return params


class MarkerDetector:
    """ArUco detection restricted to configured ids, with edge-based corner refinement."""

    def __init__(self, dictionary: str, ids: set[int] | frozenset[int], calibration: CameraCalibration,
                 options: DetectorOptions = DetectorOptions(), square_checked: set[int] | frozenset[int] = frozenset()):
        self.ids = frozenset(ids)
        # faces every position hangs on (the reference's): a face re-found from a prediction or a
        # search's quad must also be a perspective view of a square (square_fits_px)
        self.square_checked = frozenset(square_checked)
        self.options = options
        self._params = _detector_parameters(options)
        self._scratch = _detector_parameters(options)  # per-window limits are set on this copy
        aruco_dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
        self._aruco = cv2.aruco.ArucoDetector(aruco_dict, self._params)
        self._cells = aruco_dict.markerSize + 2  # grid cells across the black square (6 for MoViT)
        # every configured id's cells as printed, by id, and past them one row no id matches: where
        # code_matches looks up an id the dictionary lacks (no cells, never matched)
        top = max(1, min(max(self.ids, default=0) + 1, len(aruco_dict.bytesList)))
        self._expect = np.zeros((top + 1, (aruco_dict.markerSize + 2) ** 2), bool)
        self._known = np.zeros(top + 1, bool)
        for i in self.ids:
            if 0 <= i < top:
                self._expect[i], self._known[i] = _expected_cells(aruco_dict, i), True
        self._code_key: tuple[int, ...] | None = None  # code_matches' last ids, and their cells (known, expect, bytes)
        self._code_cells: tuple[np.ndarray, np.ndarray, np.ndarray] = (np.zeros(0, bool),) * 3
        c = self._cells
        u = (np.arange(c) + 0.5) / c
        # 4 samples per cell, a quarter cell either side of its centre, on the unit square
        off = np.array([[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]]) / c
        centres = np.stack(np.meshgrid(u, u), axis=-1).reshape(-1, 2)  # row-major: (x, y)
        cu, cv = (centres[:, None, :] + off[None]).reshape(-1, 2).T
        # bilinear weights of the corners (TL, TR, BR, BL) at every sample
        self._cell_weights = np.ascontiguousarray(np.stack([(1 - cu) * (1 - cv), cu * (1 - cv), cu * cv, (1 - cu) * cv],
                                                           axis=1))
        self._k = calibration.camera_matrix
        self._dist = calibration.dist_coeffs
        self.lens = LensMap(self._k, self._dist, calibration.size)
        self._kc = self.lens.kc  # the kernel's intrinsics
        m, p = options.samples_per_edge, 17
        along = np.linspace(0.15, 0.85, m)  # along each edge, clear of the corners
        # across each edge, in units of the half-width
        self._fine = EdgeProfiles(along, np.linspace(-1.0, 1.0, p), self._cells)
        self._coarse = EdgeProfiles(np.linspace(0.15, 0.85, COARSE_SAMPLES_PER_EDGE),
                                    np.linspace(-1.0, 1.0, COARSE_PROFILE_SAMPLES), self._cells)
        # a line fitted to points spread over t has its offset at the corner (t = 0 or 1) known
        # this many times worse (in variance) than at the points' centroid
        self._corner_gain = float(1.0 + 0.25 / np.var(along))

    def detect(self, gray: np.ndarray) -> list[Detection]:
        """Every configured marker in the whole frame (the full search: slow on cluttered frames)."""
        quads, marker_ids = self.quads(gray)
        return self.refine(gray, quads, marker_ids)

    def for_thread(self) -> "MarkerDetector":
        """A detector for another thread: its own ArUco detector and parameters (quads() sets them
        per call), everything else shared and read-only."""
        other = copy.copy(self)
        other._params = _detector_parameters(self.options)
        other._scratch = _detector_parameters(self.options)
        other._aruco = cv2.aruco.ArucoDetector(self._aruco.getDictionary(), other._params)
        return other

    def quads(self, image: np.ndarray, perimeter_px: tuple[float, float] | None = None,
              thresholds: str = "tuned") -> tuple[np.ndarray, list[int]]:
        """ArUco's quads (n, 4, 2) and ids of the configured markers in `image` (a frame or a window).

        `perimeter_px` (min, max) limits the candidates to markers of the expected size: in a search
        window most contours are texture, and the perimeter limits drop them before the costly
        steps. `thresholds`: "tuned" (two adaptive-threshold passes, 5 and 25 px), "window" (the
        25 px pass alone: in search windows, whose faces are scaled to ~40 px, it finds 857 of the
        861 faces the two passes find at 0.56x the cost, bench/bench_speed.py), "stock" (ArUco's
        own three passes and offset, for a second look at a window that should hold a marker),
        "decimated" (the 25 px pass with a threshold offset of DECIMATED_THRESHOLD_OFFSET: for a
        box-filtered image, whose noise is halved, so that its texture makes fewer contours).
        """
        tuned = perimeter_px is not None or thresholds != "tuned"
        if tuned:
            self._aruco.setDetectorParameters(self._params_for(image.shape, perimeter_px, thresholds))
        try:
            corners, ids, _ = self._aruco.detectMarkers(image)
        finally:
            if tuned:
                self._aruco.setDetectorParameters(self._params)
        if ids is None:
            return _NO_QUADS, []
        flat = ids.ravel()
        keep = [i for i in range(len(flat)) if int(flat[i]) in self.ids]
        if not keep:
            return _NO_QUADS, []
        return (np.array([corners[i].reshape(4, 2) for i in keep], dtype=np.float64),
                [int(flat[i]) for i in keep])

    def _params_for(self, shape: tuple[int, ...], perimeter_px: tuple[float, float] | None,
                    thresholds: str) -> cv2.aruco.DetectorParameters:
        p, base = self._scratch, (_STOCK if thresholds == "stock" else self._params)
        side = float(max(shape[0], shape[1]))
        if perimeter_px is not None:
            p.minMarkerPerimeterRate = max(perimeter_px[0] / side, 1e-3)
            p.maxMarkerPerimeterRate = max(perimeter_px[1] / side, p.minMarkerPerimeterRate * 1.01)
        else:
            p.minMarkerPerimeterRate = base.minMarkerPerimeterRate
            p.maxMarkerPerimeterRate = base.maxMarkerPerimeterRate
        p.adaptiveThreshWinSizeMin = base.adaptiveThreshWinSizeMin
        p.adaptiveThreshWinSizeMax = base.adaptiveThreshWinSizeMax
        p.adaptiveThreshWinSizeStep = base.adaptiveThreshWinSizeStep
        p.adaptiveThreshConstant = base.adaptiveThreshConstant
        if thresholds in ("window", "decimated"):
            p.adaptiveThreshWinSizeMin = base.adaptiveThreshWinSizeMax
        if thresholds == "decimated":
            p.adaptiveThreshConstant = DECIMATED_THRESHOLD_OFFSET
        return p

    def refine(self, gray: np.ndarray, quads: np.ndarray, marker_ids: list[int],
               found_at: np.ndarray | None = None, checked: bool = True) -> list[Detection]:
        """Detections from ArUco quads in full-frame pixels: corners re-measured on `gray` at full resolution.

        `found_at` is, per quad, how many full-resolution pixels one pixel of the image ArUco
        ran on spans (1 for the frame itself, 2 for a frame decimated by 2): quads a search found
        in a window or tile. Those are first re-found as a tracked face is (track(): one batch, the
        edges' own checks and the code, no square fit per quad; 66 of 89 on the bench scene, at
        about a third of the cost), and only the ones it does not confirm go through the full corner
        checks and their mend; without `checked`, those are kept as ArUco read them.
        """
        if not marker_ids:
            return []
        if self.options.refine == "edges" and not self.options.aruco_defaults:
            if found_at is None:
                return self._refine_edges(gray, quads, marker_ids, None)
            confirmed = self.track(gray, _grown(quads, found_at), marker_ids)
            have = {d.id for d in confirmed}
            rest = [i for i, marker_id in enumerate(marker_ids) if marker_id not in have]
            if rest:
                rest_ids = [marker_ids[i] for i in rest]
                confirmed += (self._refine_edges(gray, quads[rest], rest_ids, found_at[rest]) if checked
                              else self.as_read(quads[rest], rest_ids))
            return confirmed
        return self.as_read(quads, marker_ids)

    def as_read(self, quads: np.ndarray, marker_ids: list[int]) -> list[Detection]:
        """Detections of ArUco's quads (n, 4, 2 frame pixels) as it read them, unrefined."""
        ideal = self._undistort(quads)
        return [Detection(marker_id, quads[i], ideal[i]) for i, marker_id in enumerate(marker_ids)]

    @property
    def cells(self) -> int:
        """Grid cells across a face's black square (6 for MoViT's 4x4 code)."""
        return self._cells

    def cut_by_border(self, gray: np.ndarray, quads: np.ndarray) -> list[bool]:
        """Per quad: does it touch the frame's border? ArUco takes such a face (minDistanceToBorder 0),
        but a profile reaching past the border measures nothing there."""
        past = past_border_px(*quad_bounds(quads), gray.shape[1::-1])
        return [p > -BORDER_PX for p in past]

    def track(self, gray: np.ndarray, predicted: np.ndarray, marker_ids: list[int]) -> list[Detection]:
        """Markers re-found from their predicted corners (n, 4, 2 image pixels) without ArUco, all in one batch.

        A wide edge pass (profiles reaching PREDICTED_HALFWIDTH_Q into each border, so a corner
        predicted within ~q/2 is caught) brings the corners in, TRACK_FINE_PASSES of the usual width
        measure them, and the id is confirmed by reading the code cells under the new corners
        (one call for every face). Each step is one vectorized pass over all faces: per face
        calls are what made a re-find cost as much as a window's ArUco call. A face whose edges
        are not straight, whose corners moved more than TRACK_MAX_MOVE_Q cells in the fine
        passes or whose code does not read back is not returned: the caller searches its window,
        where the full corner checks run. Faces in `square_checked` (the reference's, which every
        position hangs on) must also be a perspective view of a square (square_fits_px), or they too
        are left to their window.
        """
        if not marker_ids:
            return []
        # faces predicted too small (far, or turned nearly edge-on) are left to the windows before
        # any profile is spent on them
        # (a dozen faces: plain floats cost less than numpy's calls)
        keep = [i for i, s in enumerate(quad_sides(predicted).tolist())
                if s[0] + s[1] + s[2] + s[3] >= 4 * TRACK_MIN_SIDE_PX and min(s) >= TRACK_MIN_FORESHORTENING * max(s)]
        if len(keep) < len(marker_ids):
            if not keep:
                return []
            predicted, marker_ids = predicted[keep], [marker_ids[i] for i in keep]
        # a wide coarse pass, then TRACK_FINE_PASSES of the usual width: the area under a profile is
        # exact for an edge near its middle, and the wide pass leaves it up to ~q/10 off
        if compiled is not None:
            hq = self.options.profile_halfwidth_q
            image, ideal, st = track_passes(gray, predicted, self._coarse, PREDICTED_HALFWIDTH_Q,
                                            self._max_half_px(PREDICTED_HALFWIDTH_Q), self._fine, hq,
                                            self._max_half_px(hq), TRACK_FINE_PASSES, self.lens, self._corner_gain)
            rows = st.tolist()
        else:
            fit, ideal0, image0 = self._pass(gray, predicted, self._undistort(predicted), PREDICTED_HALFWIDTH_Q,
                                             coarse=True, plane=False)
            coarse_kept = fit.w.sum(axis=-1).min(axis=-1)
            ideal, image = ideal0, image0
            for k in range(TRACK_FINE_PASSES):  # the levels' plane (edges.plane_levels) for the pass that measures them
                fit, ideal, image = self._pass(gray, image, ideal, plane=k == TRACK_FINE_PASSES - 1)
            side = _mean_side(image0)
            move = np.sqrt(((image - image0) ** 2).sum(axis=2)).max(axis=1)
            kept, edge_rms = fit.w.sum(axis=-1).min(axis=-1), fit.edge_rms_px().max(axis=1)
            sigma = fit.corner_sigma_px(self._corner_gain)
            rows = np.stack([coarse_kept, kept, edge_rms, move, side, sigma], axis=1).tolist()
        # per face (coarse_kept, kept, edge_rms, move, side, sigma), checked in plain floats: for a dozen
        # faces, or the one a search found, cheaper than numpy's calls (a track() of one face 59 against
        # 87 us, of five 154 against 190)
        move_q = TRACK_MAX_MOVE_Q / self._cells
        ok = [r[0] >= 3 and r[1] >= 4 and r[2] <= EDGE_SCATTER_PX and r[3] <= move_q * r[4] and r[4] >= TRACK_MIN_SIDE_PX
              for r in rows]
        if not any(ok):
            return []
        good = [i for i, (o, c) in enumerate(zip(ok, self.code_matches(gray, image, marker_ids).tolist())) if o and c]
        checked = [i for i in good if marker_ids[i] in self.square_checked]
        if checked:
            fits = self.square_fits_px(ideal[checked]).tolist()
            dropped = {i for i, err in zip(checked, fits) if not err <= max(FIT_LIMIT_MIN_PX, FIT_LIMIT_REL * rows[i][4])}
            good = [i for i in good if i not in dropped]
        sigmas = [r[5] for r in rows]
        return [Detection(marker_ids[i], image[i], ideal[i], sigmas[i]) for i in good]

    def code_matches(self, gray: np.ndarray, quads: np.ndarray, marker_ids: list[int]) -> np.ndarray:
        """Per quad: do the cells under it read as marker `id` in this orientation (black border, code bits)?

        All quads at once: the cell samples in one remap.
        """
        n = len(marker_ids)
        if n == 0:
            return np.zeros(0, np.bool_)
        key = tuple(marker_ids)
        if key != self._code_key:
            # the same faces as the last call, most frames: their expected cells are gathered once
            none = len(self._known) - 1  # the row no id matches
            rows = [i if 0 <= i < none else none for i in key]  # (plain ints: one face or a few)
            expect = self._expect[rows]  # (n, 36) True = white
            self._code_key, self._code_cells = key, (self._known[rows], expect, expect.view(np.uint8))
        known, expect, expect_u8 = self._code_cells
        if compiled is not None:
            out = np.zeros(n, np.bool_)
            compiled.code(rows_contiguous(gray), np.ascontiguousarray(quads, np.float64), self._cell_weights,
                          expect_u8, CODE_MIN_CONTRAST, CODE_MAX_WRONG_CELLS, out)
            out &= known
            return out
        # the cells' samples by bilinear interpolation between the corners (one matmul for every
        # face): on a face turned 60 degrees at 40 px the perspective moves them < 0.5 px of a 7 px cell
        pts = (self._cell_weights @ np.asarray(quads, np.float64)).astype(np.float32)  # (n, 144, 2)
        vals = cv2.remap(gray, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        cells = vals.reshape(n, -1, 4).astype(np.float32) @ _QUARTERS  # (n, 36)
        nw = expect.sum(axis=1)
        nb = expect.shape[1] - nw
        white = np.where(expect, cells, 0.0).sum(axis=1) / np.maximum(nw, 1)
        black = np.where(expect, 0.0, cells).sum(axis=1) / np.maximum(nb, 1)
        mid = 0.5 * (white + black)
        wrong = (expect & (cells < mid[:, None])).sum(axis=1) + (~expect & (cells > mid[:, None])).sum(axis=1)
        return known & (nw > 0) & (white - black >= CODE_MIN_CONTRAST) & (wrong <= CODE_MAX_WRONG_CELLS)

    # -- corner refinement from edges ---------------------------------------------------------

    def _undistort(self, pts: np.ndarray) -> np.ndarray:
        return self.lens.undistort(pts)

    def _distort(self, ideal: np.ndarray) -> np.ndarray:
        return self.lens.distort(ideal)

    def _refine_edges(self, gray: np.ndarray, quads: np.ndarray, marker_ids: list[int],
                      found_at: np.ndarray | None) -> list[Detection]:
        side = _mean_side(quads)
        grown = _grown(quads, 1.0 if found_at is None else found_at, side)
        grown_ideal = self._undistort(grown)
        image_pts, ideal_pts = grown, grown_ideal
        # quads found on a decimated image start a few pixels off: one more pass brings them in
        passes = self.options.passes + (1 if found_at is not None and np.any(found_at > 1.5) else 0)
        for _ in range(passes):
            fit, ideal_pts, image_pts = self._pass(gray, image_pts, ideal_pts)
        sigma = fit.corner_sigma_px(self._corner_gain)
        # Corner checks. A refined corner that moved more than REFINE_MAX_MOVE_Q grid cells, an edge
        # whose points scatter about their line, or a quad that is no perspective view of a square
        # (its own 4-point fit leaves more than fit_limit) has a bad corner: a dark stripe along the
        # white border pulls one edge, or ArUco's polygon cut a corner. Then the alternatives compete
        # on how well the image's edges lie along their sides (see _mend).
        q = side / self._cells
        moved = np.any(np.linalg.norm(image_pts - grown, axis=2) > REFINE_MAX_MOVE_Q * q[:, None], axis=1)
        scattered = fit.edge_rms_px().max(axis=1) > EDGE_SCATTER_PX
        limit = np.maximum(FIT_LIMIT_MIN_PX, FIT_LIMIT_REL * side)
        errs = self.square_fits_px(ideal_pts).tolist()
        out = []
        for i, marker_id in enumerate(marker_ids):
            ideal, s, image, err = ideal_pts[i], float(sigma[i]), image_pts[i], errs[i]
            if moved[i] or scattered[i] or err > limit[i]:
                if self.cut_by_border(gray, quads[i:i + 1])[0]:
                    # a face the border cuts: its mend (1-2 ms a face) found nothing better for the wrists
                    # leaving the bench scene's frame. (On the real video, not mending them lost its
                    # reference in 2 of 870 frames; dropping every such face, checks passed or not, in 10)
                    continue
                # a refinement that moved but fits a square and has straight edges only has ArUco's
                # corners to compete with; the full set of alternatives is for a corner in doubt
                only_aruco = not scattered[i] and err <= limit[i]
                choice = self._mend(gray, fit, i, ideal, grown_ideal[i], float(limit[i]), err, only_aruco)
                if choice is None:
                    continue  # no consistent set of corners: a missing marker beats a wrong one
                if choice[0] is not ideal:
                    ideal, image = choice[0], self._distort(choice[0])
            out.append(Detection(marker_id, image, ideal, s))
        return out

    def square_fits_px(self, quads: np.ndarray) -> np.ndarray:
        """Per quad (n, 4, 2 undistorted corners): the RMS residual of the best perspective view of a
        square through them, IPPE's own error, in one kernel call where it is built (0.2 us a quad
        against cv2's 24 us, the same numbers: tests/test_corner_checks.py).

        Weak against one bad corner (a pose change absorbs most of it: 7 px off on a 105 px marker
        leaves 0.44 px), strong against two.
        """
        if compiled is not None and self._k[0, 1] == 0.0:
            err = np.empty((len(quads), 2))
            compiled.ippe_square(np.ascontiguousarray(quads, np.float64), self._kc, 1.0,
                                 np.empty((len(quads), 2, 3, 3)), np.empty((len(quads), 2, 3)), err)
            fits = err[:, 0]
            if all(map(math.isfinite, fits.tolist())):  # (a face or two: ndarray.all's wrapper costs more)
                return fits
            bad = np.flatnonzero(~np.isfinite(fits))
            fits[bad] = [self._square_fit_cv2(quads[i]) for i in bad]  # (a degenerate square: cv2 says why)
            return fits
        return np.array([self._square_fit_cv2(q) for q in quads])

    def _square_fit_cv2(self, ideal: np.ndarray) -> float:
        try:
            _, _, _, errs = cv2.solvePnPGeneric(_UNIT_SQUARE, ideal, self._k, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        except cv2.error:
            return float("inf")
        return float(np.nanmin(errs)) if errs is not None and len(errs) and np.isfinite(errs).any() else float("inf")

    def edge_support_px(self, gray: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """How far, per candidate quad (k, 4, 2 undistorted), the image's edges lie from its sides (median, px).

        A quad with one corner off has two sides that leave the marker's edges towards that corner;
        the median ignores the few profiles a stripe or a neighbour spoils.
        """
        edge_pts, good = self._edge_pass(gray, self._distort(candidates))
        a = candidates[:, :, None, :]
        d = candidates[:, NEXT] - candidates
        d = d / np.linalg.norm(d, axis=2, keepdims=True)
        nrm = np.stack([-d[..., 1], d[..., 0]], axis=-1)[:, :, None, :]
        dist = np.abs(np.sum((edge_pts - a) * nrm, axis=-1))  # (k, 4, m)
        # profiles with no edge in reach count as far off (the window's half-width)
        dist = np.where(good, dist, EDGE_MISS_PX)
        # (np.median imports numpy.ma on its first call: a stall in the tracking loop at the first mend)
        return median(dist.reshape(len(candidates), -1), axis=1)

    def _mend(self, gray: np.ndarray, fit: "EdgeFit", i: int, refined: np.ndarray, aruco: np.ndarray,
              limit: float, refined_err: float, only_aruco: bool) -> tuple[np.ndarray, float] | None:
        """The alternative corner set that best fits both the image's edges and a square, or None when none is a square's view."""
        cands = [refined, aruco]
        if not only_aruco:
            cands += fit.mended_corners(i, refined)
            for k in range(4):  # refined corners with one of ArUco's, and the reverse
                c = refined.copy()
                c[k] = aruco[k]
                cands.append(c)
                c = aruco.copy()
                c[k] = refined[k]
                cands.append(c)
        # both judges in pixels: the edges' support alone follows a stripe that biased the edges
        # themselves, the square's fit alone barely sees one bad corner (square_fits_px)
        fits = np.concatenate([[refined_err], self.square_fits_px(np.array(cands[1:]))])
        best = int(np.argmin(self.edge_support_px(gray, np.array(cands)) + fits))
        if fits[best] > FIT_REJECT_FACTOR * limit:
            return None
        return cands[best], float(fits[best])

    def _pass(self, gray: np.ndarray, image_pts: np.ndarray, fallback: np.ndarray, halfwidth_q: float | None = None,
              coarse: bool = False, plane: bool = True) -> tuple[EdgeFit, np.ndarray, np.ndarray]:
        """One refinement pass from quads `image_pts`: the fit, and the new corners ideal and in the frame
        (`fallback`, ideal, where two edges do not cross)."""
        hq = self.options.profile_halfwidth_q if halfwidth_q is None else halfwidth_q
        profiles = self._coarse if coarse else self._fine
        return profiles.corners_pass(gray, image_pts, fallback, hq, self._max_half_px(hq), self.lens, plane)

    def _edge_pass(self, gray: np.ndarray, image_pts: np.ndarray,
                   halfwidth_q: float | None = None, coarse: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Edge points (n, 4, m, 2) in undistorted pixels along each quad edge, and which are usable.

        `coarse`: half the profiles, each with fewer samples (COARSE_*), for a first approach only."""
        hq = self.options.profile_halfwidth_q if halfwidth_q is None else halfwidth_q
        profiles = self._coarse if coarse else self._fine
        return profiles.measure(gray, image_pts, hq, self._max_half_px(hq), self.lens)

    def _max_half_px(self, halfwidth_q: float) -> float:
        """The longest a profile's half-width may be (px): 12 px at the usual width, wider passes in proportion."""
        return 12.0 * halfwidth_q / self.options.profile_halfwidth_q


def _grown(quads: np.ndarray, found_at: float | np.ndarray, side: np.ndarray | None = None) -> np.ndarray:
    """ArUco's quads trace the centres of the dark boundary pixels, half a pixel (of the image it ran
    on) inside the true edge: the quads grown by that much, from where one refinement pass is
    usually enough."""
    if side is None:
        side = _mean_side(quads)
    centre = np.add.reduce(quads, axis=1, keepdims=True) * 0.25  # (ndarray.mean's wrapper costs more)
    return centre + (quads - centre) * ((side + found_at) / side)[:, None, None]


def _mean_side(quads: np.ndarray) -> np.ndarray:
    """Each quad's mean side (px): the ufunc's own reduce, a quarter of it exactly the mean (a frame
    asks this for every face a search found; ndarray.mean and np.linalg.norm each run a Python
    wrapper first)."""
    return np.add.reduce(quad_sides(quads), axis=1) * 0.25


def foreshortening(quads: np.ndarray) -> np.ndarray:
    """Per quad (n, 4, 2): its shortest side over its longest (1 for a face seen head-on)."""
    sides = quad_sides(quads)
    return sides.min(axis=1) / np.maximum(sides.max(axis=1), 1e-9)


def _expected_cells(dictionary: cv2.aruco.Dictionary, marker_id: int) -> np.ndarray:
    """The 6x6 cells of marker `id` as printed, row-major from its top-left: True = white."""
    bits = cv2.aruco.Dictionary.getBitsFromByteList(dictionary.bytesList[marker_id:marker_id + 1],
                                                      dictionary.markerSize)
    cells = np.zeros((dictionary.markerSize + 2,) * 2, bool)
    cells[1:-1, 1:-1] = bits.astype(bool)
    return cells.ravel()


_UNIT_SQUARE = np.array([[-0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.5, -0.5, 0.0], [-0.5, -0.5, 0.0]])
_NO_QUADS = np.zeros((0, 4, 2))
_QUARTERS = np.full(4, 0.25, np.float32)
_STOCK = cv2.aruco.DetectorParameters()  # OpenCV's defaults
