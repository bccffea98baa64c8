"""Tracking by prediction: look for each object only where its motion model puts it.

On a cluttered floor an ArUco pass over the whole 1296x972 frame costs tens of milliseconds,
nearly all of it on texture contours that are no marker. Most frames need none of it: every face
seen is re-found from its predicted corners (detect.track). An object found in the last frames
none of whose faces is re-found is searched in a window around its predicted image (its whole
model projected at the predicted pose, so a bracelet face turning into view is inside too), with
ArUco's perimeter limits set
from the predicted face size so that texture contours are dropped early, and with the window
scaled down where faces are large (ArUco only needs a face ~WINDOW_FACE_PX wide to find and
identify it; the corners are then re-measured at full resolution by the edge refinement), a
limb's halved as far as the acquisition's tiles are (its crisp faces are found so at a third of the
cost; the real video's soft reference faces were not).

Objects not being tracked are (re)acquired by a reduced full-frame search: the frame decimated
(as far as the smallest face seen allows), cut into overlapping tiles (12 at 1296x972, as many
by area at other sizes), one tile per frame: each lost object's tile (where it was last) in a row,
then the sweep's next, so that no single frame pays for a whole search, a limb that comes back
where it went is found within a few frames, and one that comes back elsewhere within a sweep; or,
in the daemon, the whole sweep on a thread of its own (vision/behind.py), whose finds are looked
for again in the current frame. An object lost at the frame's border has left the view, and can only come back
through the border: for BORDER_SEARCH_FRAMES the acquisition then searches only there, around where
it left, and every other frame a piece of the border's band too (each a third of a tile's cost; on
the bench scene the wrists swing out of view for most of its frames, and come back within a face of
where they left). An object whose window found none of its faces is left to this search until it
is seen again. While the reference is lost (no position is valid anyway) the whole frame is searched
every frame, at full size with ArUco's own passes until a face was seen, then halved and at full size
in turn while halved finds nothing. Nothing of this runs while every configured object is tracked.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .behind import BehindSearch
from .detect import Detection, MarkerDetector
from .edges import FOCAL_CENTRE, LensMap, compiled, past_border_px, quad_bounds
from .geometry import RigidModel

WINDOW_FACE_PX = 40.0  # windows are scaled down so that their largest face is about this wide
MIN_SCALED_FACE_PX = 22.0  # ... but never below this for their smallest (24/18 measured no faster, less accurate)
# (scaling by the smallest face alone cut a 361x332 window of 46-49 px faces from 1.1 to 0.6 ms on the
# bench scene, but lost the real video's reference 601 in 8 of 114 frames: its soft faces at 23 px)
SMALL_FACE_PX = 30.0  # windows with faces smaller than this keep both adaptive-threshold passes
PERIMETER_RANGE = (0.3, 1.5)  # candidate perimeters accepted, relative to 4x the predicted face side
ACQUIRE_MIN_FACE_PX = 14.0  # smallest face (full-resolution px) the acquisition looks for
ACQUIRE_DECIMATED_FACE_PX = 15.0  # decimate only while the smallest expected face stays this wide
# at most halved: a tile of the cluttered frames costs about the same at 2 as at 3 and finds a quarter
# more of the markers in it (bench/bench_lores.py: 0.180 ms and 97 ids against 0.192 and 77; by 3 the
# resize has no SIMD path, 0.098 ms against 0.014); at 4, 53 ids
ACQUIRE_MAX_DECIMATE = 2
ACQUIRE_MAX_FACE_PX = 400.0
# tiles overlap by this much at 1296x972 (and in proportion at other widths: the faces scale with the
# frame), so a face up to this size lies wholly in one of them (a limb's faces at 1296x972 measured
# 30-66 px on the bench scene; the tiles are for limbs: the reference, larger, is searched for on the whole frame)
ACQUIRE_TILE_OVERLAP_PX = 110
ACQUIRE_TILES_AT = (1296, 972)  # `tiles` is the count at this size, and in proportion to the frame's area elsewhere
# an object that left the view (lost within a face of the frame's border): its exit window reaches this
# many of its faces from where it left; the border's band is as deep as a face wholly in view, turned any
# way, plus a frame's motion; and after this many acquisitions (1 s at 40 fps) without it, the tile sweep
# takes over (it may come back from anywhere: from under a blanket, or around the body out of view)
BORDER_EXIT_FACES = 2.5
BORDER_DEPTH_FACES = 2.0
BORDER_SEARCH_FRAMES = 40
# a find of the sweep behind is looked for again this many face sides around where it was: the
# object moved in the frames the sweep took (a limb at 1.3 m/s moves ~1.5 faces in 2 frames at 40 fps)
CARRY_PAD_FACES = 2.0


@dataclass(frozen=True)
class Window:
    """A rectangle of the frame (x0, y0 inclusive; x1, y1 exclusive) and the face sizes expected in it."""

    x0: int
    y0: int
    x1: int
    y1: int
    face_min_px: float
    face_max_px: float
    limb: bool = False  # a bracelet's: searched halved as the acquisition's tiles are (_in_window)

    @property
    def area(self) -> int:
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    def overlaps(self, o: "Window") -> bool:
        return self.x0 < o.x1 and o.x0 < self.x1 and self.y0 < o.y1 and o.y0 < self.y1

    def union(self, o: "Window") -> "Window":
        return Window(min(self.x0, o.x0), min(self.y0, o.y0), max(self.x1, o.x1), max(self.y1, o.y1),
                      min(self.face_min_px, o.face_min_px), max(self.face_max_px, o.face_max_px),
                      self.limb and o.limb)


Box = tuple[int, int, int, int]  # x0, y0, x1, y1


@dataclass(frozen=True)
class Acquisition:
    """Where a frame's acquisition looked: `kind` "none", "tiles" (the sweep's tile, inline),
    "border" (an object left the view there), "whole" (nothing tracked, the reference lost, or the
    view jumped) or "behind" (a sweep handed to its thread this frame, or still under way there);
    the boxes searched or handed over, and their decimation."""

    kind: str = "none"
    boxes: tuple[Box, ...] = ()
    decimation: int = 1


@dataclass(frozen=True)
class SearchPlan:
    """What one frame searched, in the order it ran (Planner.last_plan): the faces re-found from
    their predicted corners and those confirmed, windows around faces of held objects the re-find
    missed, windows around objects none of whose faces it confirmed, the flat markers' windows
    searched again with ArUco's own passes, the acquisition, and whether the view jumped (most of
    what the last frame held gone at once: the whole frame searched again)."""

    refind: tuple[int, ...] = ()
    confirmed: tuple[int, ...] = ()
    face_windows: tuple[Window, ...] = ()
    windows: tuple[tuple[str, Window], ...] = ()
    second_looks: tuple[Window, ...] = ()
    acquisition: Acquisition = Acquisition()
    jumped: bool = False


# every object searched for lost this long: the inline acquisition rests every other plain tile
LOST_SLOW_S = 1.0


@dataclass
class Pursuit:
    """Which objects the acquisition is after, and how: the search policy's state over frames.

    `lost`: objects the sweep looks for, since when (ns); `exited`: of them, those lost at the
    frame's border (they left the view, and come back through it); `fruitless`: limbs whose window
    found none of their faces, left to the acquisition until seen again; `rested`: the inline
    acquisition skipped the last frame (resting)."""

    lost: dict[str, int] = field(default_factory=dict)
    exited: set[str] = field(default_factory=set)
    fruitless: set[str] = field(default_factory=set)
    rested: bool = False

    def reset(self) -> None:
        self.lost.clear()
        self.exited.clear()
        self.fruitless.clear()
        self.rested = False

    def seen(self, name: str) -> bool:
        """`name` found again; whether the acquisition is after nothing now."""
        self.lost.pop(name, None)
        self.exited.discard(name)
        self.fruitless.discard(name)
        return not self.lost

    def resting(self, t: int, reference: str, reference_held: bool, busy: bool = False) -> bool:
        """Whether the inline acquisition passes over this frame's plain tile (asked only when one is
        due, Search.may_rest): while the reference is held and other objects are lost, every other plain
        turn rests when every lost object has been lost for LOST_SLOW_S or more (a limb tucked under the body
        for long), or at once when the frame is `busy` (face windows of its own to search). The plain
        sweep then takes twice as long; a limb that comes back where it went is still looked for within
        1 + (objects lost) frames (bench/bench_acquisition.py)."""
        if (not self.lost or reference in self.lost or not reference_held
                or not busy and any(t - since < LOST_SLOW_S * 1e9 for since in self.lost.values())):
            self.rested = False
            return False
        self.rested = not self.rested
        return self.rested


@dataclass(frozen=True)
class Outline:
    """A model's face corners (4n, 3), face centres (n, 3), black-square sizes (n,), outward normals
    (n, 3) and ids, stacked once."""

    corners: np.ndarray
    centres: np.ndarray
    sizes: np.ndarray
    normals: np.ndarray
    ids: tuple[int, ...]

    @classmethod
    def of(cls, model: RigidModel) -> "Outline":
        return cls(np.concatenate([f.corners for f in model.faces]), np.array([f.centre for f in model.faces]),
                   np.array([f.size for f in model.faces]), np.array([f.normal for f in model.faces]),
                   tuple(f.id for f in model.faces))


def object_window(outline: Outline, R: np.ndarray, t: np.ndarray, camera_matrix: np.ndarray,
                  dist_coeffs: np.ndarray, pad_mm: float, image_size: tuple[int, int],
                  lens: LensMap | None = None) -> Window | None:
    """The window around an object at pose (R, t), grown by pad_mm (at its depth) and by half a face
    on a bracelet (a face turning into view) or a quarter on a flat marker (its white border and some);
    None when no face of it can be seen in the frame there.

    With `lens` and the kernel, projected as facing_faces does (two kernel calls: 23 against 48 us a
    bracelet here, projectPoints and numpy's calls)."""
    n = len(outline.ids)
    if _kernel_projects(lens, camera_matrix):
        R, t = np.ascontiguousarray(R, np.float64), np.ascontiguousarray(t, np.float64)
        uv, toward = np.empty((n, 4, 2)), np.empty(n, np.uint8)
        _facing(outline, R, t, 0.0, camera_matrix, lens, uv, toward)  # turned toward the camera
        turned = toward.tolist()
        if _facing(outline, R, t, -2.0, camera_matrix, lens, uv, toward) < n:  # every face's corners
            return None  # a face behind the camera
        z = (outline.centres @ R[2] + t[2]).tolist()
    else:
        cam = outline.corners @ R.T + t
        if cam[:, 2].min() <= 1.0:
            return None
        depth = (outline.centres @ R.T + t).tolist()
        normals = (outline.normals @ R.T).tolist()
        turned = [-(m[0] * d[0] + m[1] * d[1] + m[2] * d[2]) > 0.0 for m, d in zip(normals, depth)]
        z = [d[2] for d in depth]
        uv, _ = cv2.projectPoints(cam, _ZERO3, _ZERO3, camera_matrix, dist_coeffs)
    # (a bracelet's 20 corners: plain floats cost less than numpy's calls, ~40 of them here before)
    quads = uv.reshape(-1, 4, 2)
    lo, hi = quad_bounds(quads)
    fx = float(camera_matrix[0, 0])
    faces = [fx * s / d for s, d in zip(outline.sizes.tolist(), z)]
    pad = fx * pad_mm / min(z) + (0.5 if len(faces) > 1 else 0.25) * max(faces)
    w, h = image_size
    # a face is only found wholly inside the frame (ArUco needs all of it): when no face turned
    # toward the camera is predicted there, the object has left the frame and the acquisition's
    # tile where it was last looks for it instead (on the bench scene, whose wrists leave the frame,
    # a third of the windows were such, and found nothing; the motion pad, growing with every frame
    # unseen, would keep them open). Predicted within a quarter face of the border, 3 of 16 windows
    # on the bench scene were for faces then really straddling it
    if not any(k and p <= 0.0 for k, p in zip(turned, past_border_px(lo, hi, image_size))):
        return None
    x0 = max(int(min(a[0] for a in lo) - pad), 0)
    y0 = max(int(min(a[1] for a in lo) - pad), 0)
    x1 = min(int(max(b[0] for b in hi) + pad) + 1, w)
    y1 = min(int(max(b[1] for b in hi) + pad) + 1, h)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None  # outside the frame
    return Window(x0, y0, x1, y1, min(faces), max(faces))


def _kernel_projects(lens: LensMap | None, camera_matrix: np.ndarray) -> bool:
    """Whether the kernel's projection through the lens's table applies (no skew in the camera matrix)."""
    return compiled is not None and lens is not None and camera_matrix[0, 1] == 0.0


def _facing(outline: Outline, R: np.ndarray, t: np.ndarray, cos_min: float, camera_matrix: np.ndarray,
            lens: LensMap, uv: np.ndarray, mask: np.ndarray) -> int:
    """The kernel: which faces are turned toward the camera beyond cos_min (mask) and their corners in
    the image (uv, those faces' only); how many."""
    return compiled.facing(outline.centres, outline.normals, outline.corners, R, t, cos_min,
                           lens.kc if lens.k is camera_matrix else camera_matrix.take(FOCAL_CENTRE),
                           None if lens.identity else lens.to_image, lens.pad, float(lens.step), uv, mask)


def facing_faces(outline: Outline, R: np.ndarray, t, camera_matrix: np.ndarray, dist_coeffs: np.ndarray,
                 max_view_deg: float, lens: LensMap | None = None) -> tuple[list[int], np.ndarray]:
    """Ids and image corners (m, 4, 2) of the faces turned toward the camera (within max_view_deg) at pose (R, t).

    With `lens` (the detector's tables for this camera) and the kernel, in one call through the
    lens's to_image table (9 against 41 us a call here, numpy's calls and projectPoints; the same
    corners within 0.005 px inside the frame, tests/test_search.py)."""
    t = np.ascontiguousarray(t, dtype=np.float64)
    cos_min = math.cos(math.radians(max_view_deg))
    if _kernel_projects(lens, camera_matrix):
        n = len(outline.ids)
        uv, mask = np.empty((n, 4, 2)), np.empty(n, np.uint8)
        if not _facing(outline, np.ascontiguousarray(R, np.float64), t, cos_min, camera_matrix, lens, uv, mask):
            return [], _NO_CORNERS
        facing = [i for i, m in enumerate(mask.tolist()) if m]
        if len(facing) == n:
            return list(outline.ids), uv
        return [outline.ids[i] for i in facing], uv.take(facing, axis=0)  # (take: no fancy index's set-up)
    centres = outline.centres @ R.T + t
    normals = outline.normals @ R.T
    cos = -(normals * centres).sum(axis=1) / np.sqrt((centres * centres).sum(axis=1))
    facing = np.flatnonzero((cos > cos_min) & (centres[:, 2] > 1.0))
    if not len(facing):
        return [], _NO_CORNERS
    cam = outline.corners.reshape(-1, 4, 3)[facing].reshape(-1, 3) @ R.T + t
    uv, _ = cv2.projectPoints(cam, _ZERO3, _ZERO3, camera_matrix, dist_coeffs)
    return [outline.ids[i] for i in facing], uv.reshape(-1, 4, 2)


def detection_window(detections: list[Detection], pad_faces: float, image_size: tuple[int, int]) -> Window | None:
    """A window around markers seen without a usable pose (yet), from their corners: pad_faces face sides around."""
    return points_window([p for d in detections for p in d.image.tolist()], pad_faces, image_size)


def corners_window(quads: np.ndarray, pad_faces: float, image_size: tuple[int, int]) -> Window | None:
    """A window around faces' corners (n, 4, 2), pad_faces face sides around them; None when that is
    (nearly) all outside the frame, or the corners are no numbers (a prediction gone wild)."""
    return points_window(quads.reshape(-1, 2).tolist(), pad_faces, image_size)


def points_window(pts: list[list[float]], pad_faces: float, image_size: tuple[int, int]) -> Window | None:
    """corners_window of faces' corners as plain floats, four [x, y] a face (a face or two: numpy's
    dozen calls cost more than the arithmetic)."""
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    if not all(map(math.isfinite, xs + ys)):
        return None
    # a face's side from its diagonal (corner 0 to corner 2)
    sides = [math.sqrt((xs[k] - xs[k + 2]) * (xs[k] - xs[k + 2]) + (ys[k] - ys[k + 2]) * (ys[k] - ys[k + 2])) / 1.4142
             for k in range(0, len(xs), 4)]
    pad = pad_faces * max(sides)
    w, h = image_size
    x0, y0 = max(int(min(xs) - pad), 0), max(int(min(ys) - pad), 0)
    x1, y1 = min(int(max(xs) + pad) + 1, w), min(int(max(ys) + pad) + 1, h)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None  # outside the frame (as object_window)
    return Window(x0, y0, x1, y1, min(sides), max(sides))


def merge_windows(windows: list[Window]) -> list[Window]:
    """Windows that overlap so much that their union is smaller than the two become that union.

    Windows that merely touch stay apart: their union would add the empty corners, and a marker
    found in both is kept once (Search.find).
    """
    out = list(windows)
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                if out[i].overlaps(out[j]) and out[i].union(out[j]).area < out[i].area + out[j].area:
                    out[i] = out[i].union(out.pop(j))
                    merged = True
                    break
            if merged:
                break
    return out


class Search:
    """Finds the configured markers in windows and in the acquisition tile of this frame."""

    def __init__(self, detector: MarkerDetector, image_size: tuple[int, int], decimate: int = 2, tiles: int = 12,
                 behind: bool = False):
        self.detector = detector
        # the sweep over the tiles on a thread of its own (vision/behind.py), or inline (deterministic)
        self.behind = BehindSearch(detector, boxed_quads) if behind else None
        self.size = image_size
        self.decimate = decimate
        self._tile = 0
        # the smallest face (px) expected in view, from the markers found (Tracker sets it): far,
        # small faces are lost by a decimated search, so then the acquisition runs at full size
        self.smallest_face_px: float | None = None
        w, h = image_size
        # as many tiles as make each about as many pixels as `tiles` make of a 1296x972 frame (fewer at
        # 640x480: 12 tiles there kept a returning limb waiting a 24-frame sweep, tracked 95.9 % against
        # 99.3 % with a count of 3, on bench/bench_speed.py's scene; a count of 3 lays out 2 x 2 tiles)
        count = max(1, round(tiles * w * h / (ACQUIRE_TILES_AT[0] * ACQUIRE_TILES_AT[1])))
        overlap = round(ACQUIRE_TILE_OVERLAP_PX * w / ACQUIRE_TILES_AT[0])
        rows = max(1, round(math.sqrt(count * h / w)))
        cols = max(1, math.ceil(count / rows))
        self.tiles = [(x0, y0, x1, y1) for y0, y1 in _spans(h, rows, overlap) for x0, x1 in _spans(w, cols, overlap)]
        # the tile where each lost object was last, by name: the focus turns take them in turn
        self._foci: dict[str, int] = {}
        self._next_focus = 0
        self._on_focus = True
        self._border: _Border | None = None
        self._full_turn = False  # this turn of the acquisition runs at full size (decimation)
        self.last_acquisition = Acquisition()  # the last find()'s (SearchPlan)

    def reset(self) -> None:
        self._tile = 0
        self._foci.clear()
        self._border = None
        self.smallest_face_px = None
        self._full_turn = False
        if self.behind is not None:
            self.behind.take()  # what it found belongs to the frames before

    def focus(self, x: float | None, y: float | None = None, face_px: float | None = None,
              name: str = "") -> None:
        """The acquisition looks at the tile around (x, y) (clamped into the frame), where the just-lost
        object `name` was last: a limb that went under the body comes back there. Each lost object keeps
        its tile, and the focus turns take them all in a row before the sweep's next tile: with the
        last loss's tile alone, a wrist lost before an ankle waited for the plain sweep; with one focus
        tile between plain ones, a limb back while two were lost waited up to 5 frames. With its face
        size `face_px`, an object lost within a face of the border has left the view there: the
        acquisition searches the border alone for a while (BORDER_SEARCH_FRAMES). None: back to the
        plain sweep."""
        self._border = None
        if x is None:
            self._foci.clear()
            return
        w, h = self.size
        x, y = min(max(x, 0.0), w - 1.0), min(max(y, 0.0), h - 1.0)
        centre = [abs((x0 + x1) / 2 - x) + abs((y0 + y1) / 2 - y) for x0, y0, x1, y1 in self.tiles]
        self._foci.pop(name, None)
        self._foci[name] = centre.index(min(centre))
        if face_px is not None and self.left_view(x, y, face_px):
            self._border = _Border.around(x, y, face_px, self.size)

    def unfocus(self, name: str) -> None:
        """`name` found again: its tile leaves the focus turns."""
        self._foci.pop(name, None)

    @property
    def focus_tile(self) -> int | None:
        """The tile (index into `tiles`) the next focus turn looks at: the lost objects' in turn."""
        if not self._foci:
            return None
        tiles = list(self._foci.values())
        return tiles[self._next_focus % len(tiles)]

    @property
    def focus_due(self) -> bool:
        """Whether the next turn is a lost object's tile (a focus turn, which never rests)."""
        return self._border is None and bool(self._foci) and self._on_focus

    @property
    def may_rest(self) -> bool:
        """Whether the next inline turn is the sweep's plain tile, the one turn a frame may pass over
        (Pursuit.resting): the border's exit box and a lost object's own tile are searched whenever due,
        and the sweep behind has no inline turn."""
        return self.behind is None and not self.on_border and not self.focus_due

    def rest(self) -> None:
        """A plain turn passed over: the focus turns come next."""
        self._on_focus = True

    def left_view(self, x: float, y: float, face_px: float) -> bool:
        """Whether an object last at (x, y), faces face_px wide, was lost at the frame's border (within
        a face of it, or beyond): it has left the view there."""
        w, h = self.size
        return min(x, y, w - 1.0 - x, h - 1.0 - y) <= face_px

    @property
    def on_border(self) -> bool:
        """Whether the acquisition is searching the border alone (an object left the view)."""
        return self._border is not None

    def find(self, gray: np.ndarray, windows: list[Window], acquire: bool, whole: bool = False,
             known: set[int] | frozenset[int] = frozenset(), spare: bool = True) -> list[Detection]:
        """Markers in the windows, plus one acquisition tile when `acquire` (the whole decimated frame
        when `whole`: nothing is tracked, so there is no window to pay for). Markers in `known`
        (found already this frame) are not refined again. `spare`: the frame has time to spare for
        the border's next piece (see next_boxes)."""
        quads: list[np.ndarray] = []
        ids: list[int] = []
        grow: list[float] = []

        def add(q: np.ndarray, found: list[int], g: float, skip: set[int] | frozenset[int]) -> None:
            keep = [k for k, marker_id in enumerate(found) if marker_id not in skip]
            if keep:  # (most searches find nothing new: no index of an empty array then)
                quads.append(q if len(keep) == len(found) else q[keep])
                ids.extend(found[k] for k in keep)
                grow.extend([g] * len(keep))

        self.last_acquisition = Acquisition()
        if acquire and self.behind is not None and not whole and self._border is None:
            # the sweep runs behind; what it found is looked for again here, in this frame
            windows, acquire = list(windows) + self._carried(gray, known), False
        for w in merge_windows(windows):
            add(*self._in_window(gray, w), known)
        if acquire:
            seen = set(ids) | set(known)
            add(*self._acquire(gray, whole, spare and not windows, seen), seen)
        if not ids:
            return []
        # one id found twice (two windows that touch without overlapping): the first is kept
        first: dict[int, int] = {}
        for k, marker_id in enumerate(ids):
            first.setdefault(marker_id, k)
        all_quads = np.concatenate(quads)
        if len(first) < len(ids):
            order = sorted(first.values())
            all_quads, ids, grow = all_quads[order], [ids[k] for k in order], [grow[k] for k in order]
        return self.detector.refine(gray, all_quads, ids, np.array(grow))

    def find_faces(self, gray: np.ndarray, windows: list[Window],
                   known: set[int] | frozenset[int] = frozenset()) -> list[Detection]:
        """Faces of held objects that the re-find missed, each in its own window: re-found from ArUco's
        corners as a tracked face is, or else kept as ArUco read them.

        Without the full corner checks: the bracelet's fit leaves such faces out beside the faces that
        hold it (planner.fit_out), and those checks (mostly on faces turned far) cost 2-4x the
        window's ArUco. The re-find is for next frame's: its corners extrapolated from ArUco's own
        read the limbs less well."""
        quads: list[np.ndarray] = []
        ids: list[int] = []
        grow: list[float] = []
        for w in merge_windows(windows):
            q, i, g = self._in_window(gray, w)
            for k, marker_id in enumerate(i):
                if marker_id not in known and marker_id not in ids:
                    quads.append(q[k])
                    ids.append(marker_id)
                    grow.append(g)
        return self.detector.refine(gray, np.array(quads), ids, np.array(grow), checked=False) if ids else []

    def find_again(self, gray: np.ndarray, window: Window) -> list[Detection]:
        """A second, thorough look at one window (ArUco's three threshold passes): the reference's recall."""
        q, ids, g = self._in_window(gray, window, "stock")
        return self.detector.refine(gray, q, ids, np.full(len(ids), g)) if ids else []

    def _in_window(self, gray: np.ndarray, w: Window, thresholds: str = "window") -> tuple[np.ndarray, list[int], float]:
        crop = gray[w.y0:w.y1, w.x0:w.x1]
        if min(crop.shape) < max(PERIMETER_RANGE[0] * w.face_min_px, 2.0):
            # a sliver (a window cut by the frame's edge) holds no face it could find; OpenCV would
            # refuse to decimate an empty crop and lose the frame
            return _NO_CORNERS, [], 1.0
        # a decimation by a power of two (decimated) down to WINDOW_FACE_PX faces, keeping the smallest
        # face at MIN_SCALED_FACE_PX or more
        d = power_of_two(min(w.face_max_px / WINDOW_FACE_PX, max(w.face_min_px, 1.0) / MIN_SCALED_FACE_PX))
        if w.limb and thresholds == "window":
            d = max(d, power_of_two(min(w.face_min_px / ACQUIRE_DECIMATED_FACE_PX, ACQUIRE_MAX_DECIMATE)))
        scale = 1.0
        if d >= 2:
            scale = 1.0 / d
            crop = decimated(crop, d)
        perimeter = (PERIMETER_RANGE[0] * 4.0 * w.face_min_px * scale,
                     PERIMETER_RANGE[1] * 4.0 * w.face_max_px * scale)
        if w.limb and thresholds == "window" and d > 1:
            thresholds = "decimated"
        elif thresholds == "window" and w.face_min_px * scale < SMALL_FACE_PX:
            thresholds = "tuned"  # small faces in dim light need the 5 px pass too
        q, ids = self.detector.quads(crop, perimeter, thresholds)
        if ids:
            q = _to_frame(q, scale, w.x0, w.y0)
        return q, ids, 1.0 / scale

    def next_boxes(self, whole: bool = False, spare: bool = True) -> list[tuple[int, int, int, int]]:
        """Where the acquisition looks this frame (x0, y0, x1, y1 each), and on to the next: the whole
        frame; while an object is out of view, around where it left and every other frame a piece of
        the border too (not on a frame without time to spare: `spare` False, the piece waits for the
        next frame); or the next lost object's tile (each in a row), or the sweep's next tile."""
        if whole:
            return [(0, 0, self.size[0], self.size[1])]
        if self._border is not None:
            boxes = self._border.next(spare)
            if self._border.left == 0:
                self._border = None  # not back through the border: the sweep, every other tile the exit's
            return boxes
        focus = self.focus_tile
        if focus is not None and self._on_focus:
            # every lost object's tile in a row, then one plain tile
            self._next_focus += 1
            self._on_focus = self._next_focus % len(self._foci) != 0
            return [self.tiles[focus]]
        box = self.tiles[self._tile]
        self._tile = (self._tile + 1) % len(self.tiles)
        self._on_focus = True
        return [box]

    def _acquire(self, gray: np.ndarray, whole: bool, spare: bool = True,
                 known: set[int] | frozenset[int] = frozenset()) -> tuple[np.ndarray, list[int], float]:
        """One tile of the decimated frame (the next call takes the next tile), all of it, or the
        border's boxes (next_boxes; once the exit's box has found a face not `known` already, the
        piece waits for the next frame: the face's refine and its object's pose from scratch are this
        frame's spare time. A tracked face in the exit's box postpones nothing)."""
        d = self.decimation(whole)
        perimeter, thresholds = self._settings(d, whole, whole and self._full_turn)
        if self._border is not None and not whole:
            # the border looks for the faces that left, half to twice their size then (ArUco spends less
            # on the clutter's contours: ~80 against ~100 us on the bench scene's exit boxes)
            face = self._border.face_px
            perimeter = (max(perimeter[0], 2.0 * face / d), min(perimeter[1], 8.0 * face / d))
        quads, ids = [], []
        border = self._border
        kind = "whole" if whole else "border" if border is not None else "tiles"
        self.last_acquisition = Acquisition(kind, tuple(self.next_boxes(whole, spare)), d)
        for x0, y0, x1, y1 in self.last_acquisition.boxes:
            if border is not None and any(i not in known for i in ids):
                border.postpone()
                break
            q, i = boxed_quads(self.detector, gray[y0:y1, x0:x1], x0, y0, d, perimeter, thresholds)
            if i:
                if not whole:
                    # a face the frame's border cuts waits until it is wholly in view, a frame or two as
                    # it comes in: its edges cannot be measured across the border, and refining it cost
                    # 0.3-1 ms on the bench scene, mostly for a wrist's face on its way out
                    keep = [k for k, cut in enumerate(self.detector.cut_by_border(gray, q)) if not cut]
                    q, i = q[keep], [i[k] for k in keep]
                quads.append(q)
                ids += i
        if whole:
            # (the tiles inline stay halved: a sweep at full size cost 3-4x a tile a frame for as long as
            # a limb stayed hidden; behind, where it costs the tracking loop nothing, they take turns too)
            self._found(d, any(i not in known for i in ids))
        return (np.concatenate(quads) if len(quads) > 1 else quads[0]) if ids else _NO_CORNERS, ids, float(d)

    def _settings(self, d: int, whole: bool, turn: bool) -> tuple[tuple[float, float], str]:
        """ArUco's perimeter limits and threshold passes for an acquisition decimated by d (`turn`: a
        turn at full size after fruitless halved ones)."""
        perimeter = (4.0 * ACQUIRE_MIN_FACE_PX / d, 4.0 * ACQUIRE_MAX_FACE_PX / d)
        # halved, the faces are ~20-30 px: the single 25 px threshold pass of the windows finds
        # them (all 9 of a cluttered frame's, at 0.57x the two passes' cost), at the higher offset
        # a box-filtered image allows (detect.DECIMATED_THRESHOLD_OFFSET)
        # at full size, the whole frame and the turns that follow fruitless halved ones take OpenCV's
        # own threshold passes: they find every marker its default detector finds (touching corners
        # included, which the tuned 5/25 px passes missed on a printed chessboard board)
        if d == 1:
            return perimeter, "stock" if whole or turn else "tuned"
        return perimeter, "window" if whole else "decimated"

    def sweep(self) -> list[Box]:
        """Every tile, the focus's first (where a just-lost object was last): the sweep behind."""
        first = list(dict.fromkeys(reversed(self._foci.values())))  # the latest loss's first
        return [self.tiles[i] for i in first] + [t for i, t in enumerate(self.tiles) if i not in first]

    def _carried(self, gray: np.ndarray, known: set[int] | frozenset[int]) -> list[Window]:
        """The sweep behind: a new one over this frame once the last is done, and windows in this
        frame around what the finished ones found that this frame has not (the objects moved since:
        CARRY_PAD_FACES around)."""
        finds, done = self.behind.take()
        for d, anything in done:
            self._found(d, anything)
        self.last_acquisition = Acquisition("behind")  # under way
        if not self.behind.busy:
            d = self.decimation(True)
            boxes = self.sweep()
            if self.behind.submit(gray, boxes, d, *self._settings(d, False, self._full_turn)):
                self.last_acquisition = Acquisition("behind", tuple(boxes), d)
        out = []
        for quads, ids in finds:
            for k, marker_id in enumerate(ids):
                if marker_id in known:
                    continue  # tracked: re-found this frame already
                w = corners_window(quads[k:k + 1], CARRY_PAD_FACES, self.size)
                if w is not None:
                    out.append(w)
        return out

    def decimation(self, alternate: bool) -> int:
        """How far this acquisition shrinks the frame: halved only while the smallest face expected
        (the farthest face seen, at the smallest configured size) stays ACQUIRE_DECIMATED_FACE_PX
        wide, never with no face seen yet (the whole frame at full size: halved, ChArUco photos' 20 mm
        markers were 5 of 17 found), and, for the whole frame and the sweep behind (`alternate`), at
        full size on every other turn while halved ones keep finding nothing (touching and tightly
        spaced markers merge when halved)."""
        if self.smallest_face_px is None or alternate and self._full_turn:
            return 1
        d = min(self.decimate, int(self.smallest_face_px / ACQUIRE_DECIMATED_FACE_PX), ACQUIRE_MAX_DECIMATE)
        return power_of_two(d)  # what decimated takes (a configured 3 too)

    def _found(self, d: int, anything: bool) -> None:
        """After a whole frame, or a sweep behind, that found nothing new at one resolution, the next
        goes at the other (full size, then halved again)."""
        self._full_turn = not anything and not self._full_turn and d > 1


class _Border:
    """The acquisition's schedule while an object is out of view: every frame the window around where
    it left, and every other frame one of the pieces of the border's band in turn too, for
    BORDER_SEARCH_FRAMES. (Searched only every other frame, the exit window found a returning wrist a
    frame late in 3 of its 7 returns at 640x480, where the sweep's 3 tiles had seen it at once.)"""

    def __init__(self, exit_box: tuple[int, int, int, int], face_px: float, size: tuple[int, int]):
        self.exit_box = exit_box
        self.face_px = face_px
        self.size = size
        self.left = BORDER_SEARCH_FRAMES
        self._piece = 0
        self._with_piece = False

    @classmethod
    def around(cls, x: float, y: float, face_px: float, size: tuple[int, int]) -> "_Border":
        w, h = size
        r = BORDER_EXIT_FACES * face_px
        exit_box = (max(int(x - r), 0), max(int(y - r), 0), min(int(x + r) + 1, w), min(int(y + r) + 1, h))
        return cls(exit_box, face_px, size)

    @functools.cached_property
    def pieces(self) -> list[tuple[int, int, int, int]]:
        """The band along the four edges, BORDER_DEPTH_FACES deep, in pieces as long as the exit's box is
        wide, overlapping by a face turned any way (one that straddles a cut is wholly in one of them).
        Built when first asked for: the frame the object is given up has no piece (it has no time to spare)."""
        (w, h), face_px = self.size, self.face_px
        r = BORDER_EXIT_FACES * face_px
        depth = min(max(int(BORDER_DEPTH_FACES * face_px), 16), h // 2, w // 2)
        overlap = int(1.5 * face_px)
        across = _spans(w, max(1, math.ceil(w / (2 * r))), overlap)
        down = _spans(h, max(1, math.ceil(h / (2 * r))), overlap)
        return ([(a, 0, b, depth) for a, b in across] + [(a, h - depth, b, h) for a, b in across]
                + [(0, a, depth, b) for a, b in down] + [(w - depth, a, w, b) for a, b in down])

    def next(self, spare: bool = True) -> list[tuple[int, int, int, int]]:
        """This frame's boxes; without time to spare, the exit's alone, and the piece due comes next frame."""
        self.left -= 1
        if not spare:
            return [self.exit_box]
        self._with_piece = not self._with_piece
        if not self._with_piece:
            return [self.exit_box]
        box = self.pieces[self._piece]
        self._piece = (self._piece + 1) % len(self.pieces)
        return [self.exit_box, box]

    def postpone(self) -> None:
        """The piece next() just gave was not searched: it comes next frame."""
        if self._with_piece:
            self._piece = (self._piece - 1) % len(self.pieces)
            self._with_piece = False


_ZERO3 = np.zeros(3)
_NO_CORNERS = np.zeros((0, 4, 2))


def _spans(length: int, count: int, overlap: int) -> list[tuple[int, int]]:
    """`count` spans covering 0..length, each overlapping the next by `overlap`."""
    overlap = min(overlap, length // 2) if count > 1 else 0
    step = (length + (count - 1) * overlap) / count
    return [(max(int(round(i * (step - overlap))), 0), min(int(round(i * (step - overlap) + step)), length))
            for i in range(count)]


def power_of_two(d: float) -> int:
    """The largest power of two not above d (1 below 2): what decimated takes."""
    return 1 << max(int(d), 1).bit_length() - 1


def decimated(crop: np.ndarray, d: int) -> np.ndarray:
    """`crop` shrunk by d, a power of two, as a d x d box filter: halved (INTER_AREA by 2) that many times.

    Halving is INTER_AREA's SIMD path: on an acquisition tile by 4 in two halvings 0.020 ms against
    0.073 in one resize, by 3 (no such path) 0.098 against 0.014 by 2 (bench/bench_lores.py; OpenCV
    4.11 and 5.1 alike). Cut to whole cells first: with a remainder row or column INTER_AREA leaves its
    integer path for a generic one ~30x slower. The cells keep their places, so _to_frame's mapping
    is unchanged (a d x d cell is the mean of its four halves' means, up to rounding).
    """
    if d & (d - 1):
        raise ValueError(f"decimation by {d}: a power of two only")
    while d > 1:
        h, w = crop.shape[0] // 2, crop.shape[1] // 2
        crop = cv2.resize(crop[:h * 2, :w * 2], (w, h), interpolation=cv2.INTER_AREA)
        d //= 2
    return crop


def boxed_quads(detector: MarkerDetector, crop: np.ndarray, x0: int, y0: int, d: int,
                perimeter: tuple[float, float], thresholds: str) -> tuple[np.ndarray, list[int]]:
    """ArUco's quads in a box of the frame whose top-left is (x0, y0), decimated by d, in frame pixels:
    the acquisition's one step, inline and behind."""
    q, ids = detector.quads(decimated(crop, d) if d > 1 else crop, perimeter, thresholds)
    return (_to_frame(q, 1.0 / d, x0, y0) if ids else q), ids


def _to_frame(quads: np.ndarray, scale: float, x0: int, y0: int) -> np.ndarray:
    """Quads found in a window scaled by `scale` -> full-frame pixels (pixel centres map as INTER_AREA does)."""
    out = (quads + 0.5) / scale - 0.5
    out += (x0, y0)  # (one add, not two through indexed views)
    return out
