"""Sub-pixel edges of a marker's black square, and the lines and corners they give.

Every corner movitd reports comes from here: profiles across each of a quad's four edges are
sampled in one call (the compiled kernel, vision/kernels/, or one cv2.remap without it), the edge's place on each profile is read off the area between its dark and
bright plateaus (unbiased under any symmetric blur), lines are fitted to those edge points in
undistorted pixels and intersected.

It runs for every face of every frame, so it is written for the per-call overhead of numpy on a
Cortex-A53 rather than for arithmetic: each step is one array expression over all faces of the
frame, and the lens model is read from lookup tables (`LensMap`) instead of being iterated.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..calibration import undistort_points

try:  # the same arithmetic compiled (setup.py builds it when a C compiler is there)
    from . import _kernels as compiled
except ImportError:  # pragma: no cover - exercised where the extension is not built
    compiled = None


class _NoKernel(Exception):
    """Stands for the kernel's InputError where it is not built (then nothing raises it)."""


# what the kernel raises for an argument its arithmetic cannot take (a ValueError naming it): the
# tracker drops that frame and counts it (pipeline.Tracker.process)
KernelInputError = compiled.InputError if compiled is not None else _NoKernel

MARKER_PLATEAU_MIN_Q_PX = 4.0  # grid cell size from which a marker's levels come from all its profiles (not each its own)
MIN_CONTRAST = 20.0  # grey levels between a profile's plateaus for its edge to count
MAX_OFFSET = 0.8  # an edge further out on its profile (in half-widths) is not measured by it
SIGMA_FLOOR_PX = 0.01
LENS_STEP_PX = 2  # lookup-table spacing of LensMap

NEXT = np.array([1, 2, 3, 0])  # x[:, NEXT] is np.roll(x, -1, axis=1) for 4 corners or edges, at a tenth of the cost
PREV = np.array([3, 0, 1, 2])


class LensMap:
    """Undistortion and distortion of pixel coordinates by table lookup (one call).

    cv2.undistortPoints iterates per point (~36 us for a pass's 336 edge points here, and it ran on
    every pass). The tables hold the *displacement* between distorted and ideal pixels every
    LENS_STEP_PX, which changes by < 0.1 px per px, so the bilinear interpolation (the kernel's exact,
    or cv2.remap's on its 1/32-cell grid without it) leaves < 0.002 px (tests/test_edges.py checks
    against OpenCV).
    """

    def __init__(self, camera_matrix: np.ndarray, dist_coeffs: np.ndarray, image_size: tuple[int, int],
                 step: int = LENS_STEP_PX):
        self.k = np.asarray(camera_matrix, np.float64)
        self.kc = self.k.take(FOCAL_CENTRE)  # fx, fy, cx, cy: the kernel's intrinsics
        self.dist = np.asarray(dist_coeffs, np.float64).ravel()
        self.identity = not bool(np.any(self.dist != 0))
        self.step = step
        self.pad = 0.0
        # the kernel's lens argument: (to_ideal, to_image, pad, step), tables None for no lens
        self.tables: tuple = (None, None, self.pad, float(step))
        if self.identity:
            return
        w, h = image_size
        # a margin for ideal points outside the frame (barrel lenses) and for edge profiles that reach past it
        border = np.array([[x, y] for x in (0.0, w / 2, w - 1.0) for y in (0.0, h / 2, h - 1.0)])
        shift = np.abs(self._undistort_exact(border) - border).max()
        self.pad = float(np.ceil((shift + 16.0) / step) * step)
        xs = np.arange(-self.pad, w + self.pad + step, step)
        ys = np.arange(-self.pad, h + self.pad + step, step)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        shape = (len(ys), len(xs), 2)
        self.to_ideal = (self._undistort_exact(grid) - grid).reshape(shape).astype(np.float32)
        self.to_image = (self._distort_exact(grid) - grid).reshape(shape).astype(np.float32)
        self.tables = (self.to_ideal, self.to_image, self.pad, float(step))

    def _undistort_exact(self, pts: np.ndarray) -> np.ndarray:
        out = undistort_points(pts.reshape(-1, 1, 2), self.k, self.dist,
                               (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
        return out.reshape(-1, 2)

    def _distort_exact(self, pts: np.ndarray) -> np.ndarray:
        k = self.k
        norm = np.column_stack([(pts[:, 0] - k[0, 2]) / k[0, 0], (pts[:, 1] - k[1, 2]) / k[1, 1], np.ones(len(pts))])
        img, _ = cv2.projectPoints(norm, np.zeros(3), np.zeros(3), k, self.dist)
        return img.reshape(-1, 2)

    def _lookup(self, table: np.ndarray, pts: np.ndarray) -> np.ndarray:
        if compiled is not None:
            out = np.array(pts, dtype=np.float64, order="C")
            compiled.lookup(table, self.pad, float(self.step), out)
            return out
        at = ((pts.reshape(-1, 1, 2) + self.pad) * (1.0 / self.step)).astype(np.float32)
        return pts + cv2.remap(table, at, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(pts.shape)

    def undistort(self, pts: np.ndarray) -> np.ndarray:
        """Distorted frame pixels (..., 2) -> ideal pixels (pinhole with the same camera matrix)."""
        return pts.copy() if self.identity else self._lookup(self.to_ideal, pts)

    def distort(self, pts: np.ndarray) -> np.ndarray:
        """Ideal pixels (..., 2) -> distorted frame pixels."""
        return pts.copy() if self.identity else self._lookup(self.to_image, pts)


LEVELS = (MARKER_PLATEAU_MIN_Q_PX, MIN_CONTRAST, MAX_OFFSET)  # the kernel's (plateau_min_q, min_contrast, max_offset)

PLANE_REJECT = 3.0  # plane_levels: robust sigmas (1.4826 x the median absolute residual)
PLANE_MIN_LIMIT = 0.5  # grey levels


def bilinear(gray: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The frame at (x, y) by bilinear interpolation in float64, the pixel indices clamped to the frame
    (cv2.BORDER_REPLICATE): the kernel's sample(), NaN where x or y is NaN."""
    h, w = gray.shape
    x, y = np.clip(x, -1.0, w), np.clip(y, -1.0, h)
    x0, y0 = np.floor(x), np.floor(y)
    ax, ay = x - x0, y - y0
    with np.errstate(invalid="ignore"):  # a NaN place: any index, and NaN weights make the value NaN
        xi, yi = np.nan_to_num(x0).astype(np.intp), np.nan_to_num(y0).astype(np.intp)
    # the four taps as offsets into the rows (a camera's Y plane may pad them): one gather each
    rows = np.lib.stride_tricks.as_strided(gray, ((h - 1) * gray.strides[0] + w,), (1,)) if gray.strides[1] == 1 \
        else np.ascontiguousarray(gray).reshape(-1)
    stride = gray.strides[0] if gray.strides[1] == 1 else w
    xa, ya = np.clip(xi, 0, w - 1), np.clip(yi, 0, h - 1)
    i00 = ya * stride + xa
    i01 = i00 + (xi + 1 < w) * (xi >= 0)
    i10 = i00 + stride * ((yi + 1 < h) * (yi >= 0))
    i11 = i10 + (i01 - i00)
    g00, g01 = rows.take(i00).astype(np.float64), rows.take(i01).astype(np.float64)
    g10, g11 = rows.take(i10).astype(np.float64), rows.take(i11).astype(np.float64)
    top = g00 + ax * (g01 - g00)
    return top + ay * (g10 + ax * (g11 - g10) - top)


def plane_levels(levels: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """levels (2, k, N) at positions x, y (k, N) -> a plane through each row, robustly: twice the values
    within PLANE_REJECT robust sigmas (1.4826 x the median absolute residual) of the last estimate
    (first the row's median, then the plane) are fitted by least squares (as the kernel's
    plane_levels; a rejection limit taken once, about the median, cost the real video's reference 601
    three frames). A dark stripe along one edge stands out of the median and is left out; light
    falling off across the marker is followed. A row with a NaN, or whose values kept pin no plane
    down, is left as it is."""
    f = np.stack([np.ones_like(x), x, y], axis=-1)[None]  # (1, k, N, 3)
    n = levels.shape[-1]
    fine = np.isfinite(levels).all(axis=-1)
    values = np.nan_to_num(levels)
    coef = np.zeros(levels.shape[:2] + (3,))
    coef[..., 0] = np.partition(values, n // 2, axis=-1)[..., n // 2]
    for _ in range(2):
        r = np.abs(values - (f @ coef[..., None])[..., 0])
        mad = np.partition(r, n // 2, axis=-1)[..., n // 2]
        keep = r <= np.maximum(PLANE_REJECT * 1.4826 * mad, PLANE_MIN_LIMIT)[..., None]
        fw = f * keep[..., None]
        a = fw.transpose(0, 1, 3, 2) @ f  # (2, k, 3, 3)
        b = (fw * values[..., None]).sum(axis=2)
        fine &= np.abs(np.linalg.det(a)) > 1e-12
        a[~fine] = np.eye(3)
        coef = np.linalg.solve(a, b[..., None])[..., 0]
    return np.where(fine[..., None], (f @ coef[..., None])[..., 0], levels)


class EdgeProfiles:
    """Sampling pattern of the edge profiles: `along` each edge (0..1, clear of the corners) and
    `across` it (-1..1 half-widths, black border to white border)."""

    def __init__(self, along: np.ndarray, across: np.ndarray, cells: int):
        self.along = np.asarray(along, np.float64)
        self.across = np.asarray(across, np.float64)
        self.cells = cells
        self.pattern = (self.along, self.across, cells)  # the kernel's profiles argument
        p = len(self.across)
        k = max(2, p // 6)
        # one matmul gives both plateaus of every profile: the mean of its first and last k samples
        self._ends = np.zeros((p, 2), np.float32)
        self._ends[:k, 0] = 1.0 / k
        self._ends[-k:, 1] = 1.0 / k
        # trapezoid weights, in half-width units
        ds = float(self.across[1] - self.across[0])
        self._trapezoid = np.full(p, ds, np.float32)
        self._across32 = self.across.astype(np.float32)
        self._trapezoid[[0, -1]] = 0.5 * ds

    def measure(self, gray: np.ndarray, image_pts: np.ndarray, halfwidth_q: float, max_half_px: float,
                lens: LensMap, plane: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Edge points (n, 4, m, 2) in ideal pixels along the edges of quads (n, 4, 2 frame pixels), and
        which are usable (n, 4, m). Edge k runs from corner k to corner k+1; the quads may wind either way."""
        if compiled is not None:
            return self._measure_compiled(gray, image_pts, halfwidth_q, max_half_px, lens, plane)
        with np.errstate(divide="ignore", invalid="ignore"):  # a degenerate quad reads as no edge
            return self._measure_numpy(gray, image_pts, halfwidth_q, max_half_px, lens, plane)

    def _measure_numpy(self, gray: np.ndarray, image_pts: np.ndarray, halfwidth_q: float, max_half_px: float,
                       lens: LensMap, plane: bool = True) -> tuple[np.ndarray, np.ndarray]:
        n, m = len(image_pts), len(self.along)
        ax, ay = image_pts[..., 0], image_pts[..., 1]  # x and y apart: numpy's inner loops then run along m and p
        ex, ey = ax[:, NEXT] - ax, ay[:, NEXT] - ay  # (n, 4)
        length = np.sqrt(ex * ex + ey * ey)
        # outward (toward the white border): e turned by -90 degrees, flipped for the other winding
        d1x, d1y, d2x, d2y = ax[:, 2] - ax[:, 0], ay[:, 2] - ay[:, 0], ax[:, 3] - ax[:, 1], ay[:, 3] - ay[:, 1]
        turn = np.where(d1x * d2y - d1y * d2x < 0, -1.0, 1.0)[:, None] / length
        nx, ny = ey * turn, -ex * turn
        # the border cells across edge k are as wide as the neighbouring edges are long / cells
        q = (length[:, PREV] + length[:, NEXT]) * (0.5 / self.cells)
        half = np.clip(halfwidth_q * q, 1.5, max_half_px)  # (n, 4) px
        fx = ax[..., None] + ex[..., None] * self.along  # (n, 4, m): the profiles' feet on the edge
        fy = ay[..., None] + ey[..., None] * self.along
        if plane:
            # the pass that measures the corners samples exactly, as the kernel does: cv2.remap's 1/32 px
            # weights and float32 places left a profile's ends a grey level or two off, and where the
            # levels' plane then kept other ends than the kernel's, edges came out up to 0.12 px apart
            # (tests/test_kernel_agreement.py; bilinear costs ~4x remap's call, so only here)
            mx = fx[..., None] + (nx * half)[:, :, None, None] * self.across
            my = fy[..., None] + (ny * half)[:, :, None, None] * self.across
            prof = bilinear(gray, mx.reshape(n * 4 * m, -1), my.reshape(n * 4 * m, -1))
        else:
            mx = fx.astype(np.float32)[..., None] + (nx * half).astype(np.float32)[:, :, None, None] * self._across32
            my = fy.astype(np.float32)[..., None] + (ny * half).astype(np.float32)[:, :, None, None] * self._across32
            prof = cv2.remap(gray, mx.reshape(n * 4 * m, -1), my.reshape(n * 4 * m, -1), cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        ends = (prof @ self._ends).T  # (2, n*4*m): dark, bright
        broken = ~np.isfinite(nx * half) | ~np.isfinite(ny * half)  # (n, 4): an edge of no length has no profiles
        if broken.any():  # (remap reads something at a NaN place; the kernel reads NaN there)
            ends = ends.reshape(2, n, 4, m).copy()
            ends[:, broken] = np.nan
            ends = ends.reshape(2, -1)
        # Where grid cells are big enough for the profile ends to sit on the plateaus, the marker's
        # levels are a plane over it (dark and bright apart) fitted robustly to every profile's ends
        # (plane_levels): a white code cell or a dark sleeve next to a few profiles then cannot shift
        # their edges, and light falling off across a big marker no longer does (one
        # median level for the whole marker left the bench scene's 183 px reference 0.66-0.84 px off
        # at its worst corner, the plane 0.10-0.18, as under even light). On tiny markers the ends lie
        # in the blur, and each profile's own (equally compressed) ends are the better reference.
        # (`plane` False: one median level for the whole marker, cheaper, for passes that only bring
        # the corners near.)
        big = q.min(axis=1) >= MARKER_PLATEAU_MIN_Q_PX
        if big.any() and not plane:
            per_face = ends.reshape(2, n, 4 * m)
            k = 2 * m  # the upper median: one partition
            level = np.partition(per_face, k, axis=-1)[..., k:k + 1]
            ends = np.where(big[:, None], level, per_face).reshape(2, -1)
        elif big.any():
            per_face = ends.reshape(2, n, 4 * m)
            centre_x, centre_y = ax.mean(axis=1, keepdims=True), ay.mean(axis=1, keepdims=True)
            scale = 4.0 / (length.sum(axis=1, keepdims=True) + 1e-9)
            feet_x = ((fx.reshape(n, -1) - centre_x) * scale)[big]
            feet_y = ((fy.reshape(n, -1) - centre_y) * scale)[big]
            per_face[:, big] = plane_levels(per_face[:, big], feet_x, feet_y)
            ends = per_face.reshape(2, -1)
        dark, contrast = ends[0], ends[1] - ends[0]
        frac = (prof - dark[:, None]) * (1.0 / np.where(contrast > 1e-6, contrast, 1.0))[:, None]
        offset = 1.0 - np.clip(frac, 0.0, 1.0) @ self._trapezoid  # edge position in half-widths: area = 1 - e
        shift = offset.reshape(n, 4, m) * half[..., None]
        pts = np.stack([fx + nx[..., None] * shift, fy + ny[..., None] * shift], axis=-1)
        good = (contrast > MIN_CONTRAST) & (np.abs(offset) < MAX_OFFSET)
        return lens.undistort(pts), good.reshape(n, 4, m)

    def _measure_compiled(self, gray: np.ndarray, image_pts: np.ndarray, halfwidth_q: float, max_half_px: float,
                          lens: LensMap, plane: bool = True) -> tuple[np.ndarray, np.ndarray]:
        n, m = len(image_pts), len(self.along)
        pts = np.empty((n, 4, m, 2))
        good = np.empty((n, 4, m), np.bool_)
        gray = rows_contiguous(gray)
        # the lens table is applied to each edge point inside the same call
        compiled.measure(gray, np.ascontiguousarray(image_pts, np.float64), self.pattern,
                         (float(halfwidth_q), float(max_half_px)), LEVELS, lens.tables, pts, good, bool(plane))
        return pts, good

    def corners_pass(self, gray: np.ndarray, image_pts: np.ndarray, fallback: np.ndarray, halfwidth_q: float,
                     max_half_px: float, lens: LensMap, plane: bool = True) -> tuple["EdgeFit", np.ndarray, np.ndarray]:
        """One refinement pass: the edges measured from quads `image_pts` (frame pixels), their lines,
        and the corners where they cross, ideal and in the frame (`fallback`, ideal, where an edge pair
        does not cross). One kernel call where it is built."""
        if compiled is None:
            pts, good = self.measure(gray, image_pts, halfwidth_q, max_half_px, lens, plane)
            fit = EdgeFit(pts, good)
            ideal = fit.corners(fallback)
            return fit, ideal, lens.distort(ideal)
        n, m = len(image_pts), len(self.along)
        pts, good = np.empty((n, 4, m, 2)), np.empty((n, 4, m), np.bool_)
        c, d, w, r = np.empty((n, 4, 2)), np.empty((n, 4, 2)), np.empty((n, 4, m)), np.empty((n, 4, m))
        ideal, image = np.empty((n, 4, 2)), np.empty((n, 4, 2))
        gray = rows_contiguous(gray)
        compiled.refine_pass(gray, np.ascontiguousarray(image_pts, np.float64), np.ascontiguousarray(fallback, np.float64),
                             self.pattern, (float(halfwidth_q), float(max_half_px)), LEVELS, lens.tables,
                             (pts, good, c, d, w, r, ideal, image), bool(plane))
        return EdgeFit.of(pts, c, d, w, r), ideal, image


def track_passes(gray: np.ndarray, quads: np.ndarray, coarse: "EdgeProfiles", coarse_hq: float, coarse_max_px: float,
                 fine: "EdgeProfiles", fine_hq: float, fine_max_px: float, passes: int, lens: LensMap,
                 corner_gain: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MarkerDetector.track's edge passes in one kernel call (where it is built): a coarse pass from the
    predicted `quads`, `passes` fine ones, and per face its checks' figures. Returns the corners in the
    frame and ideal (n, 4, 2) and, per face (n, 6): the fewest points an edge kept after the coarse pass
    and after the last, the largest edge RMS (EdgeFit.edge_rms_px), the corners' largest move over the
    fine passes, the coarse quad's mean side, the corner noise (EdgeFit.corner_sigma_px). One call
    instead of three refine_pass calls and the numpy between them (~100 us a frame of ~20 small
    array reductions on the bench scene)."""
    n = len(quads)
    image, ideal, stats = np.empty((n, 4, 2)), np.empty((n, 4, 2)), np.empty((n, 6))
    compiled.track_passes(rows_contiguous(gray), np.ascontiguousarray(quads, np.float64), coarse.pattern,
                          (float(coarse_hq), float(coarse_max_px)), fine.pattern, (float(fine_hq), float(fine_max_px)),
                          int(passes), LEVELS, lens.tables, (float(corner_gain), SIGMA_FLOOR_PX), (image, ideal, stats))
    return image, ideal, stats


FOCAL_CENTRE = [0, 4, 2, 5]  # fx, fy, cx, cy in a flattened camera matrix: the kernel's intrinsics


def quad_sides(quads: np.ndarray) -> np.ndarray:
    """Side lengths (n, 4) of quads (n, 4, 2), side k from corner k to corner k + 1 (one kernel call
    where numpy takes ~8 on these small stacks)."""
    if compiled is not None:
        out = np.empty(quads.shape[:2])
        compiled.sides(np.ascontiguousarray(quads, np.float64), out)
        return out
    return np.sqrt(((quads - quads[:, NEXT]) ** 2).sum(axis=2))


def quad_bounds(quads: np.ndarray) -> tuple[list[list[float]], list[list[float]]]:
    """Per quad (n, 4, 2): its corners' least and greatest x and y, in plain floats (past_border_px's,
    windows'): the ufuncs' own reduce, without the Python wrapper of ndarray.min and .max."""
    return np.minimum.reduce(quads, axis=1).tolist(), np.maximum.reduce(quads, axis=1).tolist()


def past_border_px(lo: list[list[float]], hi: list[list[float]], size: tuple[int, int]) -> list[float]:
    """Per quad, from its corners' least (lo) and greatest (hi) x and y in plain floats: how far its
    farthest corner lies past the frame's border, px (negative: that far inside). One test of the
    frame's edge for the re-find, the windows and the faces the border cuts."""
    w, h = size[0] - 1.0, size[1] - 1.0
    return [max(-a[0], -a[1], b[0] - w, b[1] - h) for a, b in zip(lo, hi)]


def rows_contiguous(gray: np.ndarray) -> np.ndarray:
    """The frame as the kernel reads it: rows of adjacent pixels (a padded Y plane's row stride is
    kept; only a frame whose pixels are not adjacent, a channel view, is copied)."""
    return gray if gray.strides[1] == 1 else np.ascontiguousarray(gray)


def median(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """np.median along `axis`, without its wrapper's cost (~35 us a call on these small stacks)."""
    m = x.shape[axis]
    k = m // 2
    if m % 2:
        return np.take(np.partition(x, k, axis=axis), k, axis=axis)
    part = np.partition(x, (k - 1, k), axis=axis)
    return 0.5 * (np.take(part, k - 1, axis=axis) + np.take(part, k, axis=axis))


def fit_lines(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total-least-squares lines through weighted points: (..., m, 2) -> centroid (..., 2), direction (..., 2)."""
    wsum = np.maximum(weights.sum(axis=-1), 1e-9)[..., None]
    c = np.einsum("...mi,...m->...i", points, weights) / wsum
    d = points - c[..., None, :]
    wd = d * weights[..., None]
    # the 2x2 scatter's entries from one contraction: sxx, sxy / syx, syy
    s = np.einsum("...mi,...mj->...ij", wd, d)
    # its major axis in closed form (numpy's eigh costs ~20x more per call on these small stacks);
    # the sign of a direction does not matter to any caller
    theta = 0.5 * np.arctan2(2.0 * s[..., 0, 1], s[..., 0, 0] - s[..., 1, 1])
    return c, np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def intersect(c_prev: np.ndarray, d_prev: np.ndarray, c: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intersection of line (c_prev, d_prev) with line (c, d), and whether they are far from parallel."""
    det = d[..., 0] * d_prev[..., 1] - d_prev[..., 0] * d[..., 1]
    rhs = c - c_prev
    u = (d[..., 0] * rhs[..., 1] - rhs[..., 0] * d[..., 1]) / np.where(np.abs(det) > 1e-9, det, 1.0)
    return c_prev + u[..., None] * d_prev, np.abs(det) > 0.1


class EdgeFit:
    """Straight lines through the edge points of n markers' four edges, with one round of outlier rejection.

    Corner k is the intersection of edge k-1 (into it) and edge k (out of it). The residuals of
    the kept points give the corner noise (Detection.sigma_px). Both fits come from the weighted
    moments of the points (one batched matmul each), taken about each edge's first point so
    that the squares stay small.
    """

    def __init__(self, edge_pts: np.ndarray, good: np.ndarray):
        self.pts = edge_pts
        n, _, m, _ = edge_pts.shape
        if compiled is not None:
            self.c, self.d = np.empty((n, 4, 2)), np.empty((n, 4, 2))
            self.w, self.r = np.empty((n, 4, m)), np.empty((n, 4, m))
            compiled.fit(np.ascontiguousarray(edge_pts, np.float64), np.ascontiguousarray(good, np.bool_),
                         self.c, self.d, self.w, self.r)
            return
        self._origin = edge_pts[:, :, 0, :]
        rel = edge_pts - self._origin[:, :, None, :]
        x, y = rel[..., 0], rel[..., 1]
        self._x, self._y = x, y
        self._design = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], axis=-1).reshape(n * 4, m, 6)
        w = good.astype(np.float64)
        c, d = self._fit(w)
        # drop points more than 3x the median distance off their line
        r = self._distance(c, d)
        # (an edge with an unusable point keeps only points within 0.05 px: np.median of the
        # NaN-marked distances was NaN there, and this keeps that; 21 of 3936 edges on a bench run)
        med = np.where(good.all(axis=-1), median(r), 0.0)[..., None]
        self.w = w * (r <= np.maximum(3.0 * med, 0.05))
        c, d = self._fit(self.w)
        self.r = self._distance(c, d)
        self.c, self.d = c + self._origin, d

    @classmethod
    def of(cls, pts: np.ndarray, c: np.ndarray, d: np.ndarray, w: np.ndarray, r: np.ndarray) -> "EdgeFit":
        """A fit the kernel made (EdgeProfiles.corners_pass)."""
        fit = cls.__new__(cls)
        fit.pts, fit.c, fit.d, fit.w, fit.r = pts, c, d, w, r
        return fit

    def _fit(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centroids (n, 4, 2, relative to each edge's origin) and directions of the weighted TLS lines."""
        mom = (w.reshape(-1, 1, w.shape[-1]) @ self._design).reshape(w.shape[0], 4, 6)
        s0 = np.maximum(mom[..., 0], 1e-9)
        c = mom[..., 1:3] / s0[..., None]
        cx, cy = c[..., 0], c[..., 1]
        sxx = mom[..., 3] - s0 * cx * cx
        sxy = mom[..., 4] - s0 * cx * cy
        syy = mom[..., 5] - s0 * cy * cy
        # the scatter's major axis in closed form; the sign of a direction does not matter to any caller
        theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        return c, np.stack([np.cos(theta), np.sin(theta)], axis=-1)

    def _distance(self, c: np.ndarray, d: np.ndarray) -> np.ndarray:
        return np.abs((self._y - c[..., 1:2]) * d[..., 0:1] - (self._x - c[..., 0:1]) * d[..., 1:2])

    def corners(self, fallback: np.ndarray) -> np.ndarray:
        if compiled is not None:
            out = np.empty(fallback.shape)
            compiled.corners(self.c, self.d, self.w, np.ascontiguousarray(fallback, np.float64), out)
            return out
        enough = self.w.sum(axis=-1) >= 4  # (n, 4)
        corners, apart = intersect(self.c[:, PREV], self.d[:, PREV], self.c, self.d)
        ok = enough & enough[:, PREV] & apart
        return np.where(ok[..., None], corners, fallback)

    def corner_sigma_px(self, gain: float) -> np.ndarray:
        """Per marker: 1-sigma corner noise per coordinate, from the scatter of the edge points about their lines."""
        kept = self.w.sum(axis=(1, 2))
        dof = np.maximum(kept - 8.0, 1.0)  # 4 lines, 2 parameters each
        scatter = np.sqrt((self.w * self.r ** 2).sum(axis=(1, 2)) / dof)
        per_edge = np.maximum(kept / 4.0, 2.0)
        return np.maximum(scatter * np.sqrt(gain / per_edge), SIGMA_FLOOR_PX)

    def edge_rms_px(self) -> np.ndarray:
        """(n, 4) RMS distance of each edge's kept points from its line."""
        return np.sqrt((self.w * self.r ** 2).sum(axis=-1) / np.maximum(self.w.sum(axis=-1), 1.0))

    def mended_corners(self, i: int, refined: np.ndarray) -> list[np.ndarray]:
        """Marker i's corners with corner k re-measured, for each k, from the halves of its two edges away from it."""
        m = self.pts.shape[2]
        near_start = np.arange(m) < m // 2
        out = []
        for k in range(4):
            j = (k - 1) % 4  # edge j runs into corner k, edge k out of it
            wj = self.w[i, j] * near_start
            wk = self.w[i, k] * ~near_start
            if wj.sum() < 3 or wk.sum() < 3:
                continue
            cj, dj = fit_lines(self.pts[i, j], wj)
            ck, dk = fit_lines(self.pts[i, k], wk)
            corner, apart = intersect(cj, dj, ck, dk)
            if not apart:
                continue
            c = refined.copy()
            c[k] = corner
            out.append(c)
        return out
