"""What lies around the infant: the robot's support, its frame, toys and the room's light.

A real floor is not a flat grey. The adaptive threshold of an ArUco detector turns every fold,
weave, seam and highlight into contours, and those candidates are where a detector's time goes,
so a bench on a clean background hides the cost. The cluttered scene has:

- low-frequency shading: a light falling off across the view (a multiplicative map applied by
  the sensor to everything, markers included) and a mottled support;
- fine texture: the bedding's weave and fibres at 1-3 px, the floor's grain at the sides;
- dark stripes: the robot frame's bars and a few seams and cables, some running under the
  infant, one strap crossing the infant's silhouette;
- bright blobs: specular highlights (above paper white, so they clip) and toys, a few of them
  overlapping the silhouette.

Everything is computed once per camera open from the seed (`build`), never per frame: the
per-frame cost is a copy of `base` (as for the clean background) plus a few small overlay
composites. `build` renders the result once through a noise-free sensor and runs cv2.aruco on it;
any candidate that decodes to a dictionary id is smoothed away, so the background itself never
shows a marker.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class Overlay:
    """A foreground patch composited after the body: canvas ← canvas·(1 − alpha) + grey·alpha."""

    x0: int
    y0: int
    premultiplied: np.ndarray  # grey·alpha, float32
    alpha: np.ndarray  # float32 0..1

    def draw(self, canvas: np.ndarray) -> None:
        h, w = self.alpha.shape
        roi = canvas[self.y0:self.y0 + h, self.x0:self.x0 + w]
        cv2.subtract(roi, cv2.multiply(roi, self.alpha), dst=roi)
        cv2.add(roi, self.premultiplied, dst=roi)


@dataclass(frozen=True)
class Background:
    """A precomputed backdrop: `base` (canvas reflectance), foreground `overlays`, sensor `shading`."""

    base: np.ndarray  # (ch, cw) float32 reflectance, copied into the canvas each frame
    overlays: tuple[Overlay, ...] = ()
    shading: np.ndarray | None = None  # (h, w) float32 illumination factor on the output image
    print_: np.ndarray | None = None  # (ch, cw) float32 factor on the clothing's grey: the romper's print
    removed: int = 0  # candidates that decoded to an id and were smoothed away at build time
    kind: str = "clean"
    stats: dict = field(default_factory=dict)

    def draw_overlays(self, canvas: np.ndarray) -> None:
        for o in self.overlays:
            o.draw(canvas)


def clean(rng: np.random.Generator, size: tuple[int, int]) -> Background:
    """The robot's padded support only: a soft mottled mid grey, fixed to the camera (unit tests)."""
    cw, ch = size
    coarse = rng.uniform(0.35, 0.6, (max(ch // 48, 2), max(cw // 48, 2))).astype(np.float32)
    bg = cv2.resize(coarse, (cw, ch), interpolation=cv2.INTER_CUBIC)
    fine = rng.uniform(-0.03, 0.03, (max(ch // 6, 2), max(cw // 6, 2))).astype(np.float32)
    bg += cv2.resize(fine, (cw, ch), interpolation=cv2.INTER_LINEAR)
    return Background(np.clip(bg, 0.05, 0.95), kind="clean")


def _smooth_noise(rng: np.random.Generator, size: tuple[int, int], cell: float, amplitude: float) -> np.ndarray:
    """Uniform noise of about `cell` px grain, ±amplitude."""
    cw, ch = size
    gw, gh = max(int(cw / cell), 2), max(int(ch / cell), 2)
    grid = rng.uniform(-amplitude, amplitude, (gh, gw)).astype(np.float32)
    return cv2.resize(grid, (cw, ch), interpolation=cv2.INTER_CUBIC if cell > 4 else cv2.INTER_LINEAR)


def _band(canvas: np.ndarray, p0, p1, width: float, value: float) -> None:
    shift = 4
    a = tuple(int(round(c * (1 << shift))) for c in p0)
    b = tuple(int(round(c * (1 << shift))) for c in p1)
    cv2.line(canvas, a, b, (float(value),), thickness=max(int(round(width)), 1), lineType=cv2.LINE_AA, shift=shift)


def _line_through(rng: np.random.Generator, size, angle: float, through) -> tuple[tuple, tuple]:
    cw, ch = size
    d = np.array([math.cos(angle), math.sin(angle)]) * (cw + ch)
    c = np.asarray(through, float)
    return tuple(c - d), tuple(c + d)


def _boxes_touch(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def cluttered(rng: np.random.Generator, size: tuple[int, int], *, infant_box: np.ndarray,
              keep_clear: list[np.ndarray], output_size: tuple[int, int], offset: np.ndarray) -> Background:
    """The textured, cluttered backdrop (module doc).

    `infant_box` (x0, y0, x1, y1, canvas px) is where the trunk lies, so some clutter overlaps it;
    foreground overlays stay out of the `keep_clear` boxes (the back's flat markers), so in the
    normal scene nothing covers a marker and the truth's visibility holds.
    """
    cw, ch = size
    yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float32)
    # support: bedding in the middle (light, fine weave), floor grain at the sides
    base = 0.42 + _smooth_noise(rng, size, 60.0, 0.10) + _smooth_noise(rng, size, 14.0, 0.04)
    weave_p = rng.uniform(4.5, 7.0)
    weave_a = rng.uniform(0.04, 0.07)
    theta = rng.uniform(0, math.pi)
    u = xx * math.cos(theta) + yy * math.sin(theta)
    v = -xx * math.sin(theta) + yy * math.cos(theta)
    base += weave_a * np.sin(2 * math.pi * u / weave_p) * np.sin(2 * math.pi * v / weave_p)
    base += _smooth_noise(rng, size, 1.5, 0.08)  # fibres
    edge = rng.uniform(0.12, 0.2) * cw
    floor = (xx < edge) | (xx > cw - edge)
    grain = 0.30 + 0.06 * np.sin(2 * math.pi * yy / rng.uniform(9, 15) + _smooth_noise(rng, size, 40, 2.0))
    # the floor: boards with dark gaps between them
    boards = np.zeros((ch, cw), np.float32)
    pitch = rng.uniform(45, 80)
    for y in np.arange(rng.uniform(0, pitch), ch, pitch):
        cv2.line(boards, (0, int(y)), (cw, int(y)), (1.0,), thickness=2)
        for x in np.arange(rng.uniform(0, 3 * pitch), cw, rng.uniform(2.5, 4) * pitch):
            cv2.line(boards, (int(x), int(y)), (int(x), int(y + pitch)), (1.0,), thickness=2)
    grain = grain + _smooth_noise(rng, size, 2.0, 0.03) - 0.18 * boards
    base = np.where(floor, grain, base).astype(np.float32)
    # the bedding's print: a plaid of darker and lighter bands, wavy where the cloth is creased
    pitch = rng.uniform(38, 70)
    warp = _smooth_noise(rng, size, 120.0, 8.0)
    px, py = (xx + warp) % pitch, (yy - warp) % pitch
    plaid = ((px < 4) | (py < 4)).astype(np.float32) * -0.16 + ((px > pitch / 2) & (px < pitch / 2 + 9)).astype(np.float32) * 0.08
    base += np.where(floor, 0.0, cv2.GaussianBlur(plaid, (0, 0), 0.7))
    # bedding folds: soft dark curves
    for _ in range(int(rng.integers(4, 8))):
        fold = np.zeros((ch, cw), np.float32)
        pts = np.cumsum(rng.normal(0, 40, (8, 2)), axis=0) + [rng.uniform(0, cw), rng.uniform(0, ch)]
        cv2.polylines(fold, [np.round(pts).astype(np.int32)], False, (1.0,), thickness=int(rng.integers(3, 9)),
                      lineType=cv2.LINE_AA)
        fold = cv2.GaussianBlur(fold, (0, 0), rng.uniform(2.0, 5.0))
        base -= fold * rng.uniform(0.15, 0.3)
    # the robot frame: a few dark bars across the whole view, some passing under the infant
    bx0, by0, bx1, by1 = infant_box
    centre = np.array([(bx0 + bx1) / 2, (by0 + by1) / 2])
    for k in range(int(rng.integers(3, 5))):
        axis = (k % 2) * math.pi / 2 + rng.uniform(-0.15, 0.15) if k < 3 else rng.uniform(0, math.pi)
        through = centre + rng.uniform(-0.45, 0.45, 2) * [bx1 - bx0 + 400, by1 - by0 + 300]
        p0, p1 = _line_through(rng, size, axis, through)
        _band(base, p0, p1, rng.uniform(16, 42), rng.uniform(0.04, 0.1))
    for _ in range(int(rng.integers(5, 9))):  # seams, cables
        p0, p1 = _line_through(rng, size, rng.uniform(0, math.pi), (rng.uniform(0, cw), rng.uniform(0, ch)))
        _band(base, p0, p1, rng.uniform(2, 6), rng.uniform(0.05, 0.2))
    # toy blocks: outlined squares with a letter or a picture on them
    for _ in range(int(rng.integers(8, 14))):
        c = np.array([rng.uniform(0, cw), rng.uniform(0, ch)])
        side = rng.uniform(30, 90)
        a = rng.uniform(0, math.pi / 2)
        sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * side / 2
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        quad = np.round((sq @ rot.T + c) * 16).astype(np.int32)
        cv2.fillConvexPoly(base, quad, (float(rng.uniform(0.5, 0.85)),), lineType=cv2.LINE_AA, shift=4)
        cv2.polylines(base, [quad], True, (float(rng.uniform(0.05, 0.15)),), thickness=int(rng.integers(2, 5)),
                      lineType=cv2.LINE_AA, shift=4)
        glyph = np.round((sq * rng.uniform(0.25, 0.5) @ rot.T + c) * 16).astype(np.int32)
        cv2.polylines(base, [glyph[:3]], False, (float(rng.uniform(0.05, 0.3)),), thickness=int(rng.integers(3, 7)),
                      lineType=cv2.LINE_AA, shift=4)
    # toys and highlights lying around
    for _ in range(int(rng.integers(12, 20))):
        c = (float(rng.uniform(0, cw)), float(rng.uniform(0, ch)))
        r = (float(rng.uniform(6, 40)), float(rng.uniform(6, 40)))
        _blob(base, c, r, float(rng.uniform(0, 180)), float(rng.choice([rng.uniform(0.15, 0.7), rng.uniform(0.95, 1.4)])))
    base = np.clip(base, 0.03, 1.5).astype(np.float32)

    overlays = []
    # a dark strap across the infant's silhouette and bright blobs on its outline, clear of the markers
    for kind in ("strap", "blob", "blob", "blob"):
        for _attempt in range(30):
            patch = _foreground(rng, kind, infant_box)
            if patch is None:
                continue
            box = np.array([patch.x0, patch.y0, patch.x0 + patch.alpha.shape[1], patch.y0 + patch.alpha.shape[0]])
            if box[0] < 0 or box[1] < 0 or box[2] > cw or box[3] > ch:
                continue
            if any(_boxes_touch(box, k) for k in keep_clear):
                continue
            overlays.append(patch)
            break
    shading = _shading(rng, output_size)
    return Background(base, tuple(overlays), shading, print_=_romper_print(rng, size, keep_clear), kind="cluttered")


def _romper_print(rng: np.random.Generator, size: tuple[int, int], keep_clear: list[np.ndarray]) -> np.ndarray:
    """Stripes and dots on the infant's clothes (a factor on its grey), plain around the back's markers."""
    cw, ch = size
    yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float32)
    a = rng.uniform(-0.4, 0.4) + (math.pi / 2 if rng.uniform() < 0.5 else 0.0)
    u = xx * math.cos(a) + yy * math.sin(a)
    pitch = rng.uniform(28, 55)
    stripes = ((u % pitch) < pitch * rng.uniform(0.25, 0.45)).astype(np.float32)
    factor = 1.0 + rng.uniform(0.4, 0.9) * stripes
    for _ in range(int(rng.integers(20, 40))):
        c = (int(rng.uniform(0, cw)), int(rng.uniform(0, ch)))
        cv2.circle(factor, c, int(rng.uniform(4, 10)), (float(rng.uniform(0.3, 2.0)),), -1, cv2.LINE_AA)
    factor = cv2.GaussianBlur(factor, (0, 0), 0.8)
    for k in keep_clear:
        x0, y0 = max(int(k[0]), 0), max(int(k[1]), 0)
        factor[y0:max(int(k[3]), y0), x0:max(int(k[2]), x0)] = 1.0
    return factor


def _blob(canvas: np.ndarray, centre, radii, angle: float, value: float, soft: float | None = None) -> None:
    shift = 4
    c = (int(round(centre[0] * 16)), int(round(centre[1] * 16)))
    ax = (max(int(round(radii[0] * 16)), 16), max(int(round(radii[1] * 16)), 16))
    mask = np.zeros(canvas.shape, np.float32) if soft else None
    target = mask if soft else canvas
    cv2.ellipse(target, c, ax, angle, 0, 360, (1.0 if soft else value,), thickness=-1, lineType=cv2.LINE_AA, shift=shift)
    if soft:
        mask = cv2.GaussianBlur(mask, (0, 0), soft)
        canvas += mask * (value - canvas)


def _foreground(rng: np.random.Generator, kind: str, infant_box: np.ndarray) -> Overlay | None:
    """One patch overlapping the edge of the infant's silhouette."""
    bx0, by0, bx1, by1 = infant_box
    if kind == "strap":
        # across the trunk, from one side of its outline to beyond the other
        w = int(rng.uniform(22, 36))
        length = int((by1 - by0) * rng.uniform(0.9, 1.3))
        cx = rng.uniform(bx0 + 0.15 * (bx1 - bx0), bx1 - 0.15 * (bx1 - bx0))
        cy = (by0 + by1) / 2 + rng.uniform(-0.2, 0.2) * (by1 - by0)
        angle = math.pi / 2 + rng.uniform(-0.3, 0.3)
        half = np.array([math.cos(angle), math.sin(angle)]) * length / 2
        pad = w
        x0, y0 = int(min(cx - half[0], cx + half[0]) - pad), int(min(cy - half[1], cy + half[1]) - pad)
        x1, y1 = int(max(cx - half[0], cx + half[0]) + pad), int(max(cy - half[1], cy + half[1]) + pad)
        alpha = np.zeros((y1 - y0, x1 - x0), np.float32)
        _band(alpha, (cx - half[0] - x0, cy - half[1] - y0), (cx + half[0] - x0, cy + half[1] - y0), w, 1.0)
        value = rng.uniform(0.05, 0.12)
    else:
        # on the outline: a point of the box's edge
        side = int(rng.integers(0, 4))
        t = rng.uniform(0.1, 0.9)
        cx = bx0 + t * (bx1 - bx0) if side < 2 else (bx0 if side == 2 else bx1)
        cy = (by0 if side == 0 else by1) if side < 2 else by0 + t * (by1 - by0)
        r = rng.uniform(14, 34)
        x0, y0 = int(cx - r - 8), int(cy - r - 8)
        alpha = np.zeros((int(2 * r + 16), int(2 * r + 16)), np.float32)
        _blob(alpha, (cx - x0, cy - y0), (r, r * rng.uniform(0.5, 1.0)), float(rng.uniform(0, 180)), 1.0,
              soft=float(rng.uniform(1.0, 3.0)))
        value = float(rng.uniform(1.0, 1.5)) if rng.uniform() < 0.6 else float(rng.uniform(0.1, 0.3))
    alpha = np.clip(alpha, 0.0, 1.0)
    return Overlay(x0, y0, (alpha * value).astype(np.float32), alpha)


def _shading(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """Light falling off across the view: a lamp off to one side and the lens's vignetting."""
    w, h = size
    step = 8  # smooth by nature: computed on a coarse grid, interpolated up
    yy, xx = (np.mgrid[0:h // step + 2, 0:w // step + 2] * step).astype(np.float32)
    lamp = np.array([rng.uniform(-0.5, 1.5) * w, rng.uniform(-0.5, 1.5) * h])
    d2 = ((xx - lamp[0]) ** 2 + (yy - lamp[1]) ** 2) / float(w * w)
    lamp_term = 1.0 / (1.0 + rng.uniform(0.3, 0.8) * d2)
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / float((w / 2) ** 2 + (h / 2) ** 2)
    vignette = 1.0 - 0.25 * r2
    s = lamp_term * vignette
    s = cv2.resize((s / s.max() * rng.uniform(0.95, 1.0)).astype(np.float32),
                   ((w // step + 2) * step, (h // step + 2) * step), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(s[:h, :w])


def scrub_markers(bg: Background, dictionary: cv2.aruco.Dictionary, optics, radiance_scale: float = 200.0) -> Background:
    """`bg` with every region that cv2.aruco decodes as a marker of `dictionary` smoothed away.

    Checks the composite (base + overlays) through the lens at two brightnesses, without noise.
    """
    det = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
    base = bg.base.copy()
    removed = 0
    w, h = optics.calibration.size
    for _round in range(4):
        canvas = base.copy()
        bg_over = Background(canvas, bg.overlays)
        bg_over.draw_overlays(canvas)
        distorted = optics.distort(canvas, np.empty((h, w), np.float32))
        if bg.shading is not None:
            distorted *= bg.shading
        found = []
        for scale in (radiance_scale, radiance_scale * 0.5):
            img = cv2.convertScaleAbs(distorted, alpha=scale)
            corners, ids, _ = det.detectMarkers(img)
            if ids is not None:
                found += [c.reshape(4, 2) for c in corners]
        if not found:
            break
        for c in found:
            # the candidate's place on the canvas: undo the lens (map output pixel -> canvas pixel)
            cx = optics.map_x[np.clip(c[:, 1].astype(int), 0, h - 1), np.clip(c[:, 0].astype(int), 0, w - 1)]
            cy = optics.map_y[np.clip(c[:, 1].astype(int), 0, h - 1), np.clip(c[:, 0].astype(int), 0, w - 1)]
            x0, x1 = max(int(cx.min()) - 12, 0), min(int(cx.max()) + 12, base.shape[1])
            y0, y1 = max(int(cy.min()) - 12, 0), min(int(cy.max()) + 12, base.shape[0])
            part = base[y0:y1, x0:x1]
            part[...] = cv2.GaussianBlur(part, (0, 0), 6.0)
            removed += 1
    return dataclasses.replace(bg, base=base, removed=removed)
