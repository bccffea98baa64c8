"""Where every marker corner is, in the frame of the object that carries it.

Conventions (README "Geometry" says the same):
- A MoViT face is 8q x 8q: 1q white border, 1q black border, a 4x4 code. Sizes in the config
  (`size_mm`, `face_size_mm`) are the black square, 6q. q = black / 6.
- Marker frame = OpenCV's: origin at the centre, x right, y up on the printed marker, z out of
  it; corners in ArUco order top-left, top-right, bottom-right, bottom-left.
- A bracelet with n faces on a limb of diameter D has face width w = D·tan(π/n) (eq 3.4); its
  black square is 0.75·w unless `face_size_mm` says otherwise. On a band of `thickness_mm` t the
  faces lie on the polygon round D + 2t: w = (D + 2t)·tan(π/n), centres at (D + 2t)/2.
- Bracelet frame: origin on the limb axis at the faces' mid-height, z along the limb pointing
  distally. Face k has outward normal (cos 2πk/n, sin 2πk/n, 0), its centre at D/2 + thickness
  along it (the face width follows that polygon too); the marker's +y is the bracelet's +z and its +x is z × normal.
- Reference frame: a flat reference is its own marker frame. A reference body (`markers.reference`
  with `ids` and `layout`) has a frame that plays the same part, x to the infant's right, y towards
  the head, z out of the back:
  - tent (2 faces, inside angle `fold_deg` between them): origin at the middle of the ridge, y
    along the ridge, z up the bisector of the two faces. Face 0 slopes down to -x, face 1 to +x,
    each tilted (180° − fold_deg)/2 from the xy plane; both are printed upright (+y along the
    ridge) and their black squares stop 1q short of the ridge, so on the flat net they are 2q apart
    with the fold line between.
  - board (a flat grid): origin at the grid's centre, axes as a flat marker's; `ids` fill rows of
    `columns` from the top left (−x, +y) in reading order, centres `spacing_mm` apart (default 8q:
    white borders touching), every face upright.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..config import MarkersConfig, ReferenceConfig


def face_width(diameter_mm: float, n_faces: int) -> float:
    """Side of the regular n-gon whose inscribed circle is the limb (eq 3.4)."""
    return diameter_mm * math.tan(math.pi / n_faces)


def square_corners(size: float) -> np.ndarray:
    """The 4 corners of a square of side `size` in its own marker frame, ArUco order, (4, 3)."""
    h = size / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@dataclass(frozen=True)
class Face:
    """One marker on a rigid object: its pose in the object frame and its corners there."""

    id: int
    index: int  # position in the object's id list
    rotation: np.ndarray  # 3x3, marker frame -> object frame
    centre: np.ndarray  # (3,), marker centre in the object frame
    size: float  # black square, mm
    corners: np.ndarray  # (4, 3) black-square corners in the object frame, ArUco order

    @property
    def normal(self) -> np.ndarray:
        return self.rotation[:, 2]


@dataclass(frozen=True)
class RigidModel:
    """A tracked object: the reference marker, a single marker, or a bracelet of faces."""

    name: str
    kind: str  # "reference" | "single" | "bracelet"
    faces: tuple[Face, ...]
    diameter_mm: float | None = None

    @functools.cached_property
    def ids(self) -> tuple[int, ...]:
        return tuple(f.id for f in self.faces)

    @functools.cached_property
    def _by_id(self) -> dict[int, Face]:
        return {f.id: f for f in self.faces}

    def face(self, marker_id: int) -> Face:
        return self._by_id[marker_id]

    @property
    def q_mm(self) -> float:
        """Grid pitch of the smallest face (for the blur budget, eq 3.8)."""
        return min(f.size for f in self.faces) / 6.0


def single_model(name: str, kind: str, marker_id: int, size: float) -> RigidModel:
    """A flat marker whose object frame is its own marker frame."""
    face = Face(marker_id, 0, np.eye(3), np.zeros(3), size, square_corners(size))
    return RigidModel(name, kind, (face,))


def bracelet_model(name: str, ids: tuple[int, ...], diameter_mm: float,
                   face_size_mm: float | None = None, thickness_mm: float = 0.0) -> RigidModel:
    """A bracelet of len(ids) faces on a limb of `diameter_mm`, printed on a band `thickness_mm` thick.

    The faces lie on the band's outer surface, the regular n-gon inscribing a circle of D + 2t:
    their centres at (D + 2t)/2 and their width (D + 2t)·tan(π/n), so a net printed for that
    polygon closes (a width from D alone would leave a gap of n·2t·tan(π/n) round the band).
    """
    n = len(ids)
    polygon_mm = diameter_mm + 2.0 * thickness_mm
    w = face_width(polygon_mm, n)
    size = face_size_mm if face_size_mm is not None else 0.75 * w
    radius = polygon_mm / 2.0
    z = np.array([0.0, 0.0, 1.0])
    faces = []
    for k, marker_id in enumerate(ids):
        a = 2.0 * math.pi * k / n
        normal = np.array([math.cos(a), math.sin(a), 0.0])
        x = np.cross(z, normal)
        rot = np.column_stack([x, z, normal])  # marker x, y, z in bracelet coordinates
        centre = radius * normal
        corners = centre + square_corners(size) @ rot.T
        faces.append(Face(marker_id, k, rot, centre, size, corners))
    return RigidModel(name, "bracelet", tuple(faces), diameter_mm)


@dataclass(frozen=True)
class MarkerSet:
    """All configured objects, and the id -> (object, face) lookup the detector filters by."""

    reference: RigidModel
    bracelets: tuple[RigidModel, ...]
    singles: tuple[RigidModel, ...]

    @property
    def objects(self) -> tuple[RigidModel, ...]:
        return (self.reference, *self.bracelets, *self.singles)

    def owner(self) -> dict[int, tuple[RigidModel, Face]]:
        return {f.id: (obj, f) for obj in self.objects for f in obj.faces}

    @property
    def q_min_mm(self) -> float:
        return min(obj.q_mm for obj in self.objects)


def _face(marker_id: int, index: int, rot: np.ndarray, centre: np.ndarray, size: float) -> Face:
    return Face(marker_id, index, rot, centre, size, centre + square_corners(size) @ rot.T)


def tent_model(name: str, ids: tuple[int, int], size: float, fold_deg: float) -> RigidModel:
    """Two faces folded along a ridge (module doc): no planar ambiguity, two views of the back's turn."""
    tilt = math.radians((180.0 - fold_deg) / 2.0)
    c, s = math.cos(tilt), math.sin(tilt)
    d = size / 6.0 + size / 2.0  # ridge to black-square centre along the slope: 1q border + half the square
    y = np.array([0.0, 1.0, 0.0])
    faces = []
    for k, (marker_id, side) in enumerate(zip(ids, (-1.0, 1.0))):
        down = np.array([side * c, 0.0, -s])  # down the slope, away from the ridge
        normal = np.array([side * s, 0.0, c])
        x = down if side > 0 else -down  # marker +x points to the body's +x on both faces
        faces.append(_face(marker_id, k, np.column_stack([x, y, normal]), d * down, size))
    return RigidModel(name, "reference", tuple(faces))


def board_model(name: str, ids: tuple[int, ...], size: float, columns: int | None = None,
                spacing_mm: float | None = None) -> RigidModel:
    """A flat grid of faces in one frame (module doc): more corners, a longer lever for the orientation."""
    cols = columns if columns is not None else len(ids)
    rows = len(ids) // cols
    pitch = spacing_mm if spacing_mm is not None else size * 8.0 / 6.0
    faces = []
    for k, marker_id in enumerate(ids):
        r, col = divmod(k, cols)
        centre = np.array([(col - (cols - 1) / 2.0) * pitch, ((rows - 1) / 2.0 - r) * pitch, 0.0])
        faces.append(_face(marker_id, k, np.eye(3), centre, size))
    return RigidModel(name, "reference", tuple(faces))


def reference_model(cfg: ReferenceConfig) -> RigidModel:
    if cfg.ids is None:
        return single_model("reference", "reference", cfg.id, cfg.size_mm)
    if cfg.layout == "tent":
        return tent_model("reference", cfg.ids, cfg.size_mm, cfg.fold_deg)
    return board_model("reference", cfg.ids, cfg.size_mm, cfg.columns, cfg.spacing_mm)


@dataclass(frozen=True)
class NetFace:
    """One face of the reference as printed on its flat sheet (before any folding)."""

    id: int
    size_mm: float  # black square
    centre_mm: tuple[float, float]  # on the sheet, x right, y up, origin at the sheet's middle
    rotation_deg: float  # counter-clockwise turn of the printed marker (0 = upright)


@dataclass(frozen=True)
class ReferenceNet:
    """The reference body unfolded: where each face is printed and where to fold (for `movitd markers`)."""

    faces: tuple[NetFace, ...]
    folds_x_mm: tuple[float, ...]  # vertical fold lines on the sheet (a tent has one, at x = 0)
    fold_deg: float | None  # inside angle to fold to


def reference_net(cfg: ReferenceConfig) -> ReferenceNet:
    """The flat net of the reference: a tent's faces lie 2q apart either side of its fold line."""
    model = reference_model(cfg)
    if cfg.layout == "tent":
        d = cfg.size_mm * (1.0 / 6.0 + 0.5)
        faces = tuple(NetFace(f.id, f.size, (side * d, 0.0), 0.0) for f, side in zip(model.faces, (-1.0, 1.0)))
        return ReferenceNet(faces, (0.0,), cfg.fold_deg)
    faces = tuple(NetFace(f.id, f.size, (float(f.centre[0]), float(f.centre[1])), 0.0) for f in model.faces)
    return ReferenceNet(faces, (), None)


def marker_set(cfg: MarkersConfig) -> MarkerSet:
    ref = reference_model(cfg.reference)
    bracelets = tuple(bracelet_model(name, b.ids, b.diameter_mm, b.face_size_mm, b.thickness_mm)
                      for name, b in cfg.bracelets.items())
    singles = tuple(single_model(name, "single", s.id, s.size_mm) for name, s in cfg.singles.items())
    return MarkerSet(ref, bracelets, singles)


@dataclass(frozen=True)
class Pose:
    """A rigid transform object -> camera: p_cam = R @ p_obj + t (t in mm)."""

    R: np.ndarray  # 3x3
    t: np.ndarray  # (3,)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return points @ self.R.T + self.t


def in_reference_frame(ref: Pose, point_cam: np.ndarray) -> np.ndarray:
    """Eqs 3.1-3.3: T = R_ref^T (T_m - T_ref), a camera-frame point (3,) in the reference marker's
    frame; or points (n, 3), one frame's objects at once."""
    return (np.asarray(point_cam, dtype=np.float64) - ref.t) @ ref.R
