"""The simulated OV5647: a scene instant in, the grayscale frame the sensor would have read out.

Pipeline per frame (all float32 reflectance until the sensor step):
1. an ideal pinhole image on a canvas with the calibration's focal lengths: the platform, the
   body, upper arms and thighs and the flat markers once at mid-exposure (they move slowly);
   then, inside the regions the forearms and shins sweep during the exposure only, those and
   their bracelets re-drawn at `blur_samples` instants and averaged (motion blur), then
   Gaussian-blurred by their depth (defocus);
2. one `cv2.remap` through a map built once: for every distorted output pixel, where the
   calibration's lens model (cv2.projectPoints) says it looked in the pinhole image;
3. the sensor: signal ∝ reflectance × illumination × exposure × analogue gain, shot noise
   growing with the signal plus read noise, quantised and clipped to uint8.

Marker faces are real cv2.aruco codes with the MoViT white border, warped from a texture whose
resolution matches their size on screen (so bilinear sampling is close to area-correct), with
an alpha channel so their outline is anti-aliased too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..calibration import CameraCalibration, undistort_points
from ..config import Config
from ..vision.geometry import Face, MarkerSet, Pose, RigidModel, marker_set, square_corners
from . import background as backdrop
from .scenarios import resolve
from .scene import LimbState, Scene, SceneState, SceneTruth

# Reflectances (0..1) of what is in the scene.
PAPER_WHITE = 0.85
INK_BLACK = 0.05
SKIN = 0.55

# Sensor response, chosen so paper white in office light (illumination 1) at 5 ms and gain 2 reads
# about 200 of 255: small 1.4 µm pixels, a few thousand electrons at most.
ELECTRONS_PER_US = 2500.0 / (PAPER_WHITE * 5000.0)  # per unit reflectance·illumination
DN_PER_ELECTRON = 200.0 / (2500.0 * 2.0)  # per unit analogue gain
READ_NOISE_E = 3.0
# a rolling shutter is drawn in row bands, each at its own time, thin enough that the image moves
# less than this (px) from one band to the next (0.5 left the corners 0.1 px further off)
RS_BAND_PX = 0.2
FLAT_VELOCITY_S = 5e-3  # a flat marker's image velocity is taken from its poses this far either side


class Optics:
    """The calibration as an image formation model: pinhole canvas plus one distortion remap."""

    def __init__(self, calibration: CameraCalibration, max_margin: float = 0.25):
        self.calibration = calibration
        k, dist = calibration.camera_matrix, calibration.dist_coeffs
        w, h = calibration.size
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        ideal = undistort_points(pix, k, dist, crit).reshape(h, w, 2)
        # the canvas covers every ideal position the distorted frame looks at (barrel lenses look
        # outside the frame), within a sane margin
        lo = np.maximum(np.floor(ideal.reshape(-1, 2).min(axis=0)) - 2, [-max_margin * w, -max_margin * h])
        hi = np.minimum(np.ceil(ideal.reshape(-1, 2).max(axis=0)) + 2, [(1 + max_margin) * w, (1 + max_margin) * h])
        self.offset = np.array([-min(lo[0], 0.0), -min(lo[1], 0.0)])
        self.canvas_size = (int(max(hi[0], w - 1) + self.offset[0] + 1), int(max(hi[1], h - 1) + self.offset[1] + 1))
        self.K = k.copy()
        self.K[0, 2] += self.offset[0]
        self.K[1, 2] += self.offset[1]
        self.map_x = (ideal[..., 0] + self.offset[0]).astype(np.float32)
        self.map_y = (ideal[..., 1] + self.offset[1]).astype(np.float32)
        self.fx, self.fy = float(k[0, 0]), float(k[1, 1])

    def pinhole(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> canvas pixels (N, 2), no distortion."""
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[:, 2:3]
        return p[:, :2] / z * [self.fx, self.fy] + self.K[:2, 2]

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> output image pixels (N, 2), with the lens distortion."""
        c = self.calibration
        uv, _ = cv2.projectPoints(np.asarray(points_cam, dtype=np.float64).reshape(-1, 1, 3),
                                  np.zeros(3), np.zeros(3), c.camera_matrix, c.dist_coeffs)
        return uv.reshape(-1, 2)

    def distort(self, canvas: np.ndarray, out: np.ndarray) -> np.ndarray:
        return cv2.remap(canvas, self.map_x, self.map_y, cv2.INTER_LINEAR, dst=out,
                         borderMode=cv2.BORDER_REPLICATE)

    def defocus_sigma_px(self, depth_mm: float, focus_mm: float, aperture_mm: float) -> float:
        """Thin-lens blur circle A·f·|1/d_f − 1/d| in pixels, as a Gaussian sigma (≈ diameter / 2.5)."""
        if aperture_mm <= 0:
            return 0.0
        return aperture_mm * self.fx * abs(1.0 / focus_mm - 1.0 / depth_mm) / 2.5


class MarkerTextures:
    """MoViT faces as premultiplied (grey·alpha, alpha) texture pairs, one per marker id and size.

    A step edge sampled by a pixel's area is a ramp exactly one pixel wide; bilinear sampling of a
    texture gives a ramp one texel wide. So a face is warped from the texture whose texels are
    the size of the face's pixels on screen (a whole number of texels per grid pitch q, so the
    cell edges stay crisp), which makes cheap bilinear warping nearly area-correct.
    """

    MASTER_Q = 64  # master texels per grid pitch q

    def __init__(self, dictionary: cv2.aruco.Dictionary):
        self.dictionary = dictionary
        self._masters: dict[int, np.ndarray] = {}
        self._cache: dict[tuple[int, int], np.ndarray] = {}

    def _master(self, marker_id: int) -> np.ndarray:
        face = self._masters.get(marker_id)
        if face is None:
            q = self.MASTER_Q
            code = cv2.aruco.generateImageMarker(self.dictionary, marker_id, 6 * q, borderBits=1)
            face = np.full((8 * q, 8 * q), PAPER_WHITE, np.float32)
            face[q:7 * q, q:7 * q] = np.where(code > 127, PAPER_WHITE, INK_BLACK)
            self._masters[marker_id] = face
        return face

    def size_for(self, side_px: float) -> int:
        """The texture side (texels across the 8q square) for a face `side_px` pixels across."""
        return 8 * int(min(max(round(side_px / 8.0), 1), self.MASTER_Q))

    def texture(self, marker_id: int, n: int) -> np.ndarray:
        """(2, n + 2, n + 2): grey·alpha and alpha, the 8q square on texels 1..n, transparent outside."""
        key = (marker_id, n)
        tex = self._cache.get(key)
        if tex is None:
            tex = np.zeros((2, n + 2, n + 2), np.float32)
            tex[0, 1:-1, 1:-1] = cv2.resize(self._master(marker_id), (n, n), interpolation=cv2.INTER_AREA)
            tex[1, 1:-1, 1:-1] = 1.0
            self._cache[key] = tex
        return tex


def face_outline(face: Face) -> np.ndarray:
    """The 8q white-bordered square of a face, in its object's frame (ArUco corner order)."""
    return face.centre + square_corners(face.size * 8.0 / 6.0) @ face.rotation.T


def draw_face(canvas: np.ndarray, origin: tuple[int, int], textures: MarkerTextures, marker_id: int,
              corners_px: np.ndarray) -> None:
    """Composite one face whose 8q outline projects to `corners_px` (canvas px) into `canvas`.

    `canvas` may be a region of the full canvas starting at `origin` (x, y); only the face's
    bounding box inside it is touched.
    """
    ox, oy = origin
    local = corners_px - [ox, oy]
    x0 = max(int(math.floor(local[:, 0].min())) - 1, 0)
    y0 = max(int(math.floor(local[:, 1].min())) - 1, 0)
    x1 = min(int(math.ceil(local[:, 0].max())) + 2, canvas.shape[1])
    y1 = min(int(math.ceil(local[:, 1].max())) + 2, canvas.shape[0])
    if x1 <= x0 or y1 <= y0:
        return
    side = sum(float(np.linalg.norm(local[i] - local[(i + 1) % 4])) for i in range(4)) / 4.0
    n = textures.size_for(side)
    tex = textures.texture(marker_id, n)
    # texel centres at integers; the 8q square spans texels 1..n, i.e. edges at 0.5 and n + 0.5
    src = np.array([[0.5, 0.5], [n + 0.5, 0.5], [n + 0.5, n + 0.5], [0.5, n + 0.5]], np.float32)
    dst = (local - [x0, y0]).astype(np.float32)
    hmg = cv2.getPerspectiveTransform(src, dst)
    size = (x1 - x0, y1 - y0)
    # two single-channel warps are several times faster than one two-channel warp
    grey = cv2.warpPerspective(tex[0], hmg, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    alpha = cv2.warpPerspective(tex[1], hmg, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    roi = canvas[y0:y1, x0:x1]
    cv2.subtract(roi, cv2.multiply(roi, alpha), dst=roi)
    cv2.add(roi, grey, dst=roi)


def _fill(canvas: np.ndarray, origin: tuple[int, int], pts_px: np.ndarray, value: float) -> None:
    shift = 4
    p = np.round((pts_px - origin) * (1 << shift)).astype(np.int32)
    cv2.fillConvexPoly(canvas, p, (float(value),), lineType=cv2.LINE_8, shift=shift)


def _circle(canvas: np.ndarray, origin: tuple[int, int], centre_px: np.ndarray, r_px: float, value: float) -> None:
    shift = 4
    c = np.round((centre_px - origin) * (1 << shift)).astype(np.int32)
    cv2.circle(canvas, (int(c[0]), int(c[1])), max(int(round(r_px * (1 << shift))), 1), (float(value),),
               thickness=-1, lineType=cv2.LINE_8, shift=shift)


@dataclass
class _Region:
    """A canvas rectangle that moving things sweep during the exposure."""

    x0: int
    y0: int
    x1: int
    y1: int
    limbs: list[int]

    def overlaps(self, o: _Region) -> bool:
        return self.x0 < o.x1 and o.x0 < self.x1 and self.y0 < o.y1 and o.y0 < self.y1


class Sensor:
    """Photons to 8-bit numbers: exposure × gain brightness, shot + read noise, clipping at 255.

    The noise is drawn from a bank of standard normals generated once per camera (seeded), read at
    a random offset each frame: drawing 1.3 M normals per frame would cost more than the render.
    """

    def __init__(self, size: tuple[int, int], seed: int, noise: float):
        w, h = size
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self._spare = 65536
        self._bank = self.rng.standard_normal(w * h + self._spare, dtype=np.float32)
        self._sd = np.empty((h, w), np.float32)
        self._signal = np.empty((h, w), np.float32)

    def expose(self, radiance: np.ndarray, illumination: float, exposure_us: float, gain: float,
               out: np.ndarray | None = None, noise: float | None = None,
               shading: np.ndarray | None = None) -> np.ndarray:
        """uint8 image of `radiance` (reflectance, HxW float32); `noise` overrides the sensor's scale.

        `shading` (HxW float32) scales the illumination per pixel (the light falling off across the view).
        """
        h, w = radiance.shape
        noise = self.noise if noise is None else noise
        e_per_unit = illumination * exposure_us * ELECTRONS_PER_US
        dn_per_e = gain * DN_PER_ELECTRON
        if shading is None:
            signal = cv2.multiply(radiance, e_per_unit * dn_per_e, dst=self._signal[:h, :w])
        else:
            signal = cv2.multiply(radiance, shading, dst=self._signal[:h, :w], scale=e_per_unit * dn_per_e)
        if noise > 0:
            # variance in DN: shot (e·g²) = DN·dn_per_e, read (r·dn_per_e)²
            sd = cv2.multiply(signal, dn_per_e, dst=self._sd[:h, :w])
            cv2.add(sd, (READ_NOISE_E * dn_per_e) ** 2, dst=sd)
            cv2.sqrt(sd, dst=sd)
            start = int(self.rng.integers(0, self._spare))
            z = self._bank[start:start + w * h].reshape(h, w)
            cv2.multiply(sd, z, dst=sd, scale=noise)
            cv2.add(signal, sd, dst=signal)
        if out is None:
            out = np.empty((h, w), np.uint8)
        cv2.add(signal, 0.0, dst=out, dtype=cv2.CV_8U)  # rounds and saturates to 0..255
        return out


class Renderer:
    """Renders the crawling-infant scene of a config through a calibration (see module doc)."""

    def __init__(self, cfg: Config, calibration: CameraCalibration, *, scene: Scene | None = None,
                 seed: int | None = None, row_time_s: float = 0.0):
        self.cfg = cfg
        # a rolling shutter (camera.row_time_s of the camera rendered for): each row as at its own time
        # from the middle row's, for the moving limbs (the back's sway moves the reference < 0.1 px
        # over its rows); 0, the simulated camera's own, renders every row at one instant
        self.row_time_s = row_time_s
        self.sc = resolve(cfg.camera.synthetic)
        self.calibration = calibration
        self.markers: MarkerSet = marker_set(cfg.markers)
        self.scene = scene if scene is not None else Scene(self.sc, self.markers)
        self.optics = Optics(calibration)
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cfg.markers.dictionary))
        self.textures = MarkerTextures(dictionary)
        seed = self.sc.seed if seed is None else seed
        self.sensor = Sensor(calibration.size, seed, self.sc.noise)
        self.focus_mm = self.sc.focus_mm if self.sc.focus_mm is not None else self.sc.distance_mm
        cw, ch = self.optics.canvas_size
        w, h = calibration.size
        self._canvas = np.empty((ch, cw), np.float32)
        self._frame_t_s = 0.0  # the frame being rendered (render_radiance)
        self._acc = np.empty((ch, cw), np.float32)
        self._scratch = np.empty((ch, cw), np.float32)
        self._distorted = np.empty((h, w), np.float32)
        shade = np.random.default_rng(seed + 104729)
        self.clothing = float(shade.uniform(0.12, 0.4))  # sometimes a dark romper, sometimes light
        self.skin = float(SKIN * shade.uniform(0.85, 1.1))
        self._bracelet_models = {m.name: m for m in self.markers.bracelets}
        self._single_models = {m.name: m for m in self.markers.singles}
        self.background = self._backdrop(seed, dictionary)
        self._clothes = None if self.background.print_ is None else (self.clothing * self.background.print_).astype(np.float32)
        self.background = dataclasses.replace(self.background, print_=None)  # folded into _clothes
        self._mask = np.zeros((ch, cw), np.uint8)

    def _backdrop(self, seed: int, dictionary: cv2.aruco.Dictionary) -> backdrop.Background:
        """The camera-fixed surroundings, built once (movitd/sim/background.py)."""
        size = self.optics.canvas_size
        if self.sc.background == "clean":
            return backdrop.clean(np.random.default_rng(seed + 7919), size)
        st = self.scene.state(0.0)
        centre, half = self.scene.body_outline_mm["trunk"]
        a = np.linspace(0, 2 * math.pi, 24, endpoint=False)
        trunk = self.optics.pinhole(st.body.apply(
            centre + np.stack([half[0] * np.cos(a), half[1] * np.sin(a), np.zeros_like(a)], axis=1)))
        infant = np.array([*trunk.min(axis=0), *trunk.max(axis=0)])
        sway = 30.0  # px: the body sways on the support; overlays keep this far from the back's markers
        keep = [self._flat_box(self.markers.reference, st.reference) + [-sway, -sway, sway, sway]]
        keep += [self._flat_box(self._single_models[n], p) + [-sway, -sway, sway, sway] for n, p in st.singles.items()]
        bg = backdrop.cluttered(np.random.default_rng([seed, 7919]), size, infant_box=infant, keep_clear=keep,
                                output_size=self.calibration.size, offset=self.optics.offset)
        return backdrop.scrub_markers(bg, dictionary, self.optics)

    # --- drawing -------------------------------------------------------------------------------

    def _draw_body(self, canvas: np.ndarray, body: Pose) -> None:
        o = (0, 0)
        for name, (centre, half) in self.scene.body_outline_mm.items():
            a = np.linspace(0, 2 * math.pi, 48, endpoint=False)
            pts_b = centre + np.stack([half[0] * np.cos(a), half[1] * np.sin(a), np.zeros_like(a)], axis=1)
            outline = self.optics.pinhole(body.apply(pts_b))
            if name == "trunk" and self._clothes is not None:
                self._fill_printed(canvas, outline)
            else:
                _fill(canvas, o, outline, self.clothing if name == "trunk" else self.skin * 0.9)

    def _fill_printed(self, canvas: np.ndarray, outline: np.ndarray) -> None:
        """The trunk in the romper's print: copy the precomputed print through the outline's mask."""
        ch, cw = canvas.shape
        x0, y0 = max(int(outline[:, 0].min()) - 1, 0), max(int(outline[:, 1].min()) - 1, 0)
        x1, y1 = min(int(outline[:, 0].max()) + 2, cw), min(int(outline[:, 1].max()) + 2, ch)
        if x1 <= x0 or y1 <= y0:
            return
        mask = self._mask[y0:y1, x0:x1]
        mask[...] = 0
        p = np.round((outline - (x0, y0)) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, p, (255,), lineType=cv2.LINE_8, shift=4)
        cv2.copyTo(self._clothes[y0:y1, x0:x1], mask, canvas[y0:y1, x0:x1])

    def _draw_flat(self, canvas: np.ndarray, model: RigidModel, pose: Pose, origin: tuple[int, int]) -> None:
        for f in model.faces:
            if (pose.R @ f.normal) @ -pose.apply(f.centre) <= 0:
                continue
            corners = self.optics.pinhole(pose.apply(face_outline(f)))
            draw_face(canvas, origin, self.textures, f.id, corners)

    def _segment(self, canvas: np.ndarray, origin: tuple[int, int], p0: np.ndarray, p1: np.ndarray,
                 r0: float, r1: float, value: float) -> None:
        """A limb segment as its silhouette: a tapered band between two discs."""
        uv = self.optics.pinhole(np.vstack([p0, p1]))
        rp0, rp1 = self.optics.fx * r0 / p0[2], self.optics.fx * r1 / p1[2]
        d = uv[1] - uv[0]
        n = np.array([-d[1], d[0]]) / max(float(np.linalg.norm(d)), 1e-6)
        quad = np.array([uv[0] + n * rp0, uv[1] + n * rp1, uv[1] - n * rp1, uv[0] - n * rp0])
        _fill(canvas, origin, quad, value)
        _circle(canvas, origin, uv[1], rp1, value)

    def _draw_proximal(self, canvas: np.ndarray, limb: LimbState) -> None:
        """Shoulder/hip and upper arm/thigh, drawn once per frame: they move at most half as fast."""
        p, r = limb.points, limb.radii
        _circle(canvas, (0, 0), self.optics.pinhole(p[:1])[0], self.optics.fx * r[0] / p[0, 2], self.clothing)
        self._segment(canvas, (0, 0), p[0], p[1], r[0], r[1], self.clothing)  # sleeve / trouser leg

    def _draw_distal(self, canvas: np.ndarray, origin: tuple[int, int], limb: LimbState, draw_markers: bool) -> None:
        """Forearm/shin, hand/foot and the bracelets on them, at one sub-exposure instant."""
        p, r = limb.points, limb.radii
        self._segment(canvas, origin, p[1], p[2], r[1], r[2], self.skin)
        self._segment(canvas, origin, p[2], p[3], r[2], r[3], self.skin * 1.05)  # hand / foot
        if self.scene.scenario.touching:  # a dark cuff against each bracelet's faces, on the body side
            for name, pose in limb.bracelets.items():
                model = self._bracelet_models[name]
                h = model.faces[0].size * 8.0 / 6.0 / 2.0
                radius = float(np.linalg.norm(model.faces[0].centre[:2]))
                a, b = pose.apply(np.array([[0.0, 0.0, -h + 0.5], [0.0, 0.0, -h - 14.0]]))
                self._segment(canvas, origin, a, b, radius, radius, 0.07)
        if not draw_markers or self.scene.limb_hidden(limb.slot, self._frame_t_s):
            return
        faces = []
        for name, pose in limb.bracelets.items():
            for f in self._bracelet_models[name].faces:
                centre = pose.apply(f.centre)
                if (pose.R @ f.normal) @ -centre <= 0:
                    continue  # turned away from the camera
                faces.append((float(np.linalg.norm(centre)), f, pose))
        for _, f, pose in sorted(faces, key=lambda x: -x[0]):  # painter's order: far first
            draw_face(canvas, origin, self.textures, f.id, self.optics.pinhole(pose.apply(face_outline(f))))

    def _distal_box(self, limb: LimbState) -> np.ndarray:
        """Canvas bounding box (x0, y0, x1, y1) of a limb's distal part, bracelets included."""
        pts = [limb.points[1:]]
        for name, pose in limb.bracelets.items():
            pts.append(pose.apply(np.vstack([face_outline(f) for f in self._bracelet_models[name].faces])))
        uv = self.optics.pinhole(np.vstack(pts))
        pad = self.optics.fx * float(limb.radii[1]) / float(limb.points[1:, 2].min()) + 2
        return np.array([uv[:, 0].min() - pad, uv[:, 1].min() - pad, uv[:, 0].max() + pad, uv[:, 1].max() + pad])

    def _draw_flat_rows(self, canvas: np.ndarray, origin: tuple[int, int], model: RigidModel, key: str, pose: Pose,
                        box: np.ndarray, t_s: float, around: tuple[SceneState, SceneState] | None) -> None:
        """A flat marker (the reference, a single) on `canvas` (whose top-left is canvas pixel `origin`):
        at its mid-exposure pose, or through a rolling shutter in row bands, each at its own time (its
        image velocity from `around`, the scene FLAT_VELOCITY_S either side of t_s)."""
        if self.row_time_s <= 0.0 or around is None:
            self._draw_flat(canvas, model, pose, origin)
            return
        uv = self.optics.pinhole(np.array([_flat_pose(st, key).t for st in around]))
        rows = self._band_rows(float(np.hypot(*(uv[1] - uv[0]))) / (2 * FLAT_VELOCITY_S))
        top, bottom = max(int(box[1]), origin[1]), min(int(math.ceil(box[3])) + 1, origin[1] + canvas.shape[0])
        for y0 in range(top, bottom, rows):
            y1 = min(y0 + rows, bottom)
            lag = float(self._row_lag_s(np.array([0.5 * (y0 + y1 - 1)]))[0])
            self._draw_flat(canvas[y0 - origin[1]:y1 - origin[1]], model, _flat_pose(self.scene.state(t_s + lag), key),
                            (origin[0], y0))

    def _flat_box(self, model: RigidModel, pose: Pose) -> np.ndarray:
        uv = self.optics.pinhole(pose.apply(np.vstack([face_outline(f) for f in model.faces])))
        return np.array([uv[:, 0].min() - 2, uv[:, 1].min() - 2, uv[:, 0].max() + 2, uv[:, 1].max() + 2])

    # --- frames -------------------------------------------------------------------------------

    def instants(self, t_s: float, exposure_us: float, samples: int) -> list[float]:
        """Sub-exposure times spread evenly over [t − exposure/2, t + exposure/2]."""
        e = exposure_us * 1e-6
        return [t_s + e * ((i + 0.5) / samples - 0.5) for i in range(samples)]

    def render_radiance(self, t_s: float, exposure_us: float, *, blur_samples: int | None = None,
                        draw_markers: bool = True) -> tuple[np.ndarray, SceneState]:
        """The distorted, noise-free image (reflectance × 1, float32 HxW) and the mid-exposure state.

        The returned array is the renderer's own buffer, overwritten by the next call.
        """
        n = self.sc.blur_samples if blur_samples is None else blur_samples
        self._frame_t_s = t_s  # limb-hidden decides per frame, not per sub-exposure (_draw_distal)
        mid = self.scene.state(t_s)
        canvas = self._canvas
        np.copyto(canvas, self.background.base)
        self._draw_body(canvas, mid.body)
        self.background.draw_overlays(canvas)
        for patch in self.scene.props():  # clutter-touching: against the reference's border, under it
            _fill(canvas, (0, 0), self.optics.pinhole(mid.body.apply(self.scene.patch_points(patch))), patch.value)
        by_depth = sorted(range(len(mid.limbs)), key=lambda i: -float(np.linalg.norm(mid.limbs[i].points[2])))
        for i in by_depth:
            self._draw_proximal(canvas, mid.limbs[i])
        # the back is nearer the camera than any limb: flat markers go on top of the limbs
        flats = [(self.markers.reference, "reference", mid.reference)]
        flats += [(self._single_models[name], name, pose) for name, pose in mid.singles.items()]
        flats = [(m, key, p, self._flat_box(m, p)) for m, key, p in flats] if draw_markers else []
        # a rolling shutter: the flat markers' image velocities, from the scene either side
        around = (tuple(self.scene.state(t_s + d) for d in (-FLAT_VELOCITY_S, FLAT_VELOCITY_S))
                  if self.row_time_s > 0.0 and flats else None)
        for model, key, pose, box in flats:
            self._draw_flat_rows(canvas, (0, 0), model, key, pose, box, t_s, around)
        covers = [(self.optics.pinhole(mid.body.apply(self.scene.patch_points(p, 1.0))), p.value)
                  for p in self.scene.occluders(t_s)] if draw_markers else []
        for pts, value in covers:  # reference-occluded: on top of the back's markers
            _fill(canvas, (0, 0), pts, value)
        body_sigma = self.optics.defocus_sigma_px(float(np.linalg.norm(mid.reference.t)), self.focus_mm,
                                                  self.sc.aperture_mm)
        if body_sigma > 0.3:  # focused away from the back (camera.synthetic.focus_mm)
            cv2.GaussianBlur(canvas, (0, 0), body_sigma, dst=canvas)
        states = [self.scene.state(t) for t in self.instants(t_s, exposure_us, n)] if n > 1 else [mid]
        half = exposure_us * 0.5e-6
        start, end = self.scene.state(t_s - half), self.scene.state(t_s + half)
        ch, cw = canvas.shape
        regions: list[_Region] = []
        # a rolling shutter: each limb's image velocity (what its bands are drawn by)
        exposure_s = max(exposure_us * 1e-6, 1e-6)
        velocity = ([self._image_travel(start.limbs[i], end.limbs[i]) / exposure_s for i in range(len(mid.limbs))]
                    if self.row_time_s > 0.0 else [])
        for i in range(len(mid.limbs)):
            boxes = np.array([self._distal_box(st.limbs[i]) for st in states])
            pad = 3.0 * self._limb_sigma(mid.limbs[i]) + 2.0
            if velocity:  # room for the skew
                lag = self._row_lag_s(np.array([boxes[:, 1].min(), boxes[:, 3].max()]))
                pad += float(np.hypot(*velocity[i])) * float(np.abs(lag).max())
            x0 = int(max(math.floor(boxes[:, 0].min() - pad), 0))
            y0 = int(max(math.floor(boxes[:, 1].min() - pad), 0))
            x1 = int(min(math.ceil(boxes[:, 2].max() + pad), cw))
            y1 = int(min(math.ceil(boxes[:, 3].max() + pad), ch))
            if x1 > x0 and y1 > y0:
                regions.append(_Region(x0, y0, x1, y1, [i]))
        for reg in _merge(regions):
            acc = self._acc[reg.y0:reg.y1, reg.x0:reg.x1]
            scratch = self._scratch[reg.y0:reg.y1, reg.x0:reg.x1]
            base = canvas[reg.y0:reg.y1, reg.x0:reg.x1]
            origin = (reg.x0, reg.y0)
            acc[...] = 0.0
            order = [i for i in by_depth if i in reg.limbs]
            for y0, y1, sts in self._bands(reg, states, velocity, t_s, exposure_us, n):
                sub_scratch, sub_base, sub_acc = scratch[y0:y1], base[y0:y1], acc[y0:y1]
                for st in sts:
                    np.copyto(sub_scratch, sub_base)
                    for i in order:
                        self._draw_distal(sub_scratch, (reg.x0, reg.y0 + y0), st.limbs[i], draw_markers)
                    cv2.add(sub_acc, sub_scratch, dst=sub_acc)
            # what the moving limbs added over the static base, so blurs leave the base sharp
            cv2.scaleAdd(base, -float(len(states)), acc, dst=acc)
            # each sample stands for 1/n of the exposure: smear it along its share of the motion
            steps = [self._image_travel(start.limbs[i], end.limbs[i]) / len(states) for i in reg.limbs]
            step = max(steps, key=lambda v: float(np.hypot(*v)))
            kernel = _line_kernel(step)
            if kernel is not None:
                cv2.filter2D(acc, -1, kernel, dst=scratch, borderType=cv2.BORDER_REPLICATE)
                acc, scratch = scratch, acc
            sigma = max(self._limb_sigma(mid.limbs[i]) for i in reg.limbs)
            if sigma > 0.3:
                cv2.GaussianBlur(acc, (0, 0), sigma, dst=scratch, borderType=cv2.BORDER_REPLICATE)
                acc, scratch = scratch, acc
            cv2.scaleAdd(acc, 1.0 / len(states), base, dst=base)
            for model, key, pose, box in flats:  # a limb under the back's markers
                if box[0] < reg.x1 and reg.x0 < box[2] and box[1] < reg.y1 and reg.y0 < box[3]:
                    self._draw_flat_rows(base, origin, model, key, pose, box, t_s, around)
                    if body_sigma > 0.3:
                        x0, y0 = max(int(box[0]) - reg.x0, 0), max(int(box[1]) - reg.y0, 0)
                        x1, y1 = min(int(box[2]) + 1 - reg.x0, base.shape[1]), min(int(box[3]) + 1 - reg.y0, base.shape[0])
                        part = base[y0:y1, x0:x1]
                        cv2.GaussianBlur(part, (0, 0), body_sigma, dst=part)
            for pts, value in covers:  # what covers the back's markers covers the limbs under them too
                if pts[:, 0].min() < reg.x1 and reg.x0 < pts[:, 0].max() and pts[:, 1].min() < reg.y1 and reg.y0 < pts[:, 1].max():
                    _fill(base, origin, pts, value)
        return self.optics.distort(canvas, self._distorted), mid

    def _row_lag_s(self, canvas_rows: np.ndarray) -> np.ndarray:
        """When canvas rows are exposed, from the middle row's instant (the frame's time): the sensor
        row a canvas row maps to, up to the lens distortion, times the row time."""
        h = self.calibration.size[1]
        return (canvas_rows - self.optics.offset[1] - 0.5 * (h - 1)) * self.row_time_s

    def _bands(self, reg: "_Region", states: list[SceneState], velocity: list[np.ndarray], t_s: float,
               exposure_us: float, n: int):
        """The region's rows in bands, each with the scene states its exposure samples: the frame's
        own for a global shutter (one band); for a rolling shutter, bands thin enough that the
        fastest limb in the region moves under RS_BAND_PX from one to the next, each drawn as at
        its middle row's time (what the sensor does row by row)."""
        if self.row_time_s <= 0.0:
            yield 0, reg.y1 - reg.y0, states
            return
        rows = self._band_rows(max(float(np.hypot(*velocity[i])) for i in reg.limbs))
        for y0 in range(0, reg.y1 - reg.y0, rows):
            y1 = min(y0 + rows, reg.y1 - reg.y0)
            lag = float(self._row_lag_s(np.array([reg.y0 + 0.5 * (y0 + y1 - 1)]))[0])
            yield y0, y1, ([self.scene.state(t) for t in self.instants(t_s + lag, exposure_us, n)] if n > 1
                           else [self.scene.state(t_s + lag)])

    def _band_rows(self, speed_px_s: float) -> int:
        """Rows in one rolling-shutter band for an image moving at this speed."""
        return max(1, int(RS_BAND_PX / max(speed_px_s * self.row_time_s, 1e-9)))

    def _image_travel(self, a: LimbState, b: LimbState) -> np.ndarray:
        """How far (canvas px, x and y) the limb's first bracelet, or its wrist/ankle, moved from a to b."""
        pa = next(iter(a.bracelets.values())).t if a.bracelets else a.points[2]
        pb = next(iter(b.bracelets.values())).t if b.bracelets else b.points[2]
        uv = self.optics.pinhole(np.vstack([pa, pb]))
        return uv[1] - uv[0]

    def _limb_sigma(self, limb: LimbState) -> float:
        return self.optics.defocus_sigma_px(float(np.linalg.norm(limb.points[2])), self.focus_mm, self.sc.aperture_mm)

    def render(self, t_s: float, exposure_us: float, gain: float, *, blur_samples: int | None = None,
               draw_markers: bool = True, t_ns: int = 0, out: np.ndarray | None = None) -> tuple[np.ndarray, SceneTruth]:
        """One sensor frame (uint8 HxW) at scene time `t_s` (mid-exposure) and what it truly shows."""
        draw_markers = draw_markers and not self.scene.markers_hidden(t_s)
        radiance, _ = self.render_radiance(t_s, exposure_us, blur_samples=blur_samples, draw_markers=draw_markers)
        image = self.sensor.expose(radiance, self.sc.illumination, exposure_us, gain, out=out,
                                   shading=self.background.shading)
        return image, self.scene.truth(t_s, t_ns, markers_drawn=draw_markers)

    def true_corners(self, truth: SceneTruth) -> dict[int, np.ndarray]:
        """Every face's black-square corners (4, 2) in output pixels (with distortion), by marker id.

        Faces turned away are included; use `truth.face_view_deg` (< 90) to select visible ones.
        """
        out = {}
        models = {m.name: m for m in self.markers.objects}
        for name, pose in {"reference": truth.reference, **truth.objects}.items():
            for f in models[name].faces:
                out[f.id] = self.optics.project(pose.apply(f.corners))
        return out


def _flat_pose(state: SceneState, key: str) -> Pose:
    return state.reference if key == "reference" else state.singles[key]


def _line_kernel(step: np.ndarray) -> np.ndarray | None:
    """A normalised anti-aliased line of length |step| px along step: linear motion over one sample."""
    length = float(np.hypot(step[0], step[1]))
    if length < 0.5:
        return None
    size = 2 * int(math.ceil(length / 2.0 + 1.0)) + 1
    kernel = np.zeros((size, size), np.float32)
    c = size // 2
    n = max(int(math.ceil(length * 4)), 2)
    for s in np.linspace(-0.5, 0.5, n):
        x, y = c + s * step[0], c + s * step[1]
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        kernel[y0, x0] += (1 - fx) * (1 - fy)
        kernel[y0, x0 + 1] += fx * (1 - fy)
        kernel[y0 + 1, x0] += (1 - fx) * fy
        kernel[y0 + 1, x0 + 1] += fx * fy
    return kernel / kernel.sum()


def _merge(regions: list[_Region]) -> list[_Region]:
    """Union overlapping rectangles until none overlap, so each is rendered with all it contains."""
    merged = True
    while merged:
        merged = False
        for i in range(len(regions)):
            for j in range(i + 1, len(regions)):
                a, b = regions[i], regions[j]
                if a.overlaps(b):
                    regions[i] = _Region(min(a.x0, b.x0), min(a.y0, b.y0), max(a.x1, b.x1), max(a.y1, b.y1),
                                         a.limbs + b.limbs)
                    del regions[j]
                    merged = True
                    break
            if merged:
                break
    return regions


@dataclass(frozen=True)
class MarkerImage:
    """A rendered flat marker and where its black square's corners truly are."""

    image: np.ndarray  # uint8 HxW
    corners_px: np.ndarray  # (4, 2) float64, ArUco order, output pixels (distortion included)


def render_single_marker(calibration: CameraCalibration, dictionary: str | cv2.aruco.Dictionary, marker_id: int,
                         size_mm: float, pose: Pose, *, background: float = 0.5, illumination: float = 1.0,
                         exposure_us: float = 5000.0, gain: float = 2.0, noise: float = 1.0,
                         defocus_sigma_px: float = 0.0, seed: int = 0, optics: Optics | None = None,
                         sensor: Sensor | None = None) -> MarkerImage:
    """One MoViT face (black square `size_mm`, white border 1q beyond) at `pose` (marker -> camera).

    For measuring corner accuracy on rendered markers. Pass `optics` (and `sensor`) to reuse the
    distortion map and noise bank across many calls; building them costs about half a second.
    """
    if isinstance(dictionary, str):
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    optics = optics if optics is not None else Optics(calibration)
    sensor = sensor if sensor is not None else Sensor(calibration.size, seed, noise)
    cw, ch = optics.canvas_size
    canvas = np.full((ch, cw), background, np.float32)
    face = Face(marker_id, 0, np.eye(3), np.zeros(3), size_mm, square_corners(size_mm))
    draw_face(canvas, (0, 0), MarkerTextures(dictionary), marker_id, optics.pinhole(pose.apply(face_outline(face))))
    if defocus_sigma_px > 0.3:
        cv2.GaussianBlur(canvas, (0, 0), defocus_sigma_px, dst=canvas)
    w, h = calibration.size
    radiance = optics.distort(canvas, np.empty((h, w), np.float32))
    image = sensor.expose(radiance, illumination, exposure_us, gain, noise=noise)
    return MarkerImage(image, optics.project(pose.apply(face.corners)))
