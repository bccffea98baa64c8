"""The search policy's one owner: what each frame looks for, where, and at what resolution.

Tracking by prediction (vision/search.py) makes these choices every frame: which faces are re-found
from their predicted corners, which faces of held objects get a window of their own, which objects a
window around their predicted image, which the acquisition is after (and so which tile, border piece
or whole frame it searches), and when the view jumped. The Planner makes them from the motion tracks
the Tracker keeps, runs them through Search and the detector, and says what it did in `last_plan`
(SearchPlan): the Tracker only fits poses to what it finds.
"""

from __future__ import annotations

import numpy as np

from ..calibration import CameraCalibration
from .appearance import Appearances
from .detect import MIN_FORESHORTENING, Detection, MarkerDetector
from .edges import past_border_px, quad_bounds, quad_sides
from .geometry import MarkerSet
from .motion import Track
from .search import (ACQUIRE_MIN_FACE_PX, Acquisition, Outline, Pursuit, Search, SearchPlan, Window,
                     corners_window, detection_window, facing_faces, merge_windows, object_window,
                     points_window)
from .shutter import RollingShutter

UNPOSED_MAX_NS = 60_000_000  # an unposed sighting guides the next frame or two (40 fps)
UNPOSED_PAD_FACES = 1.5
# this many of the objects the last frame held, and at least this share of them, gone at once: the
# view jumped (a hand-held camera's jerk, the next photo of a folder), and the whole frame is searched
SCATTERED_MIN = 3
SCATTERED_SHARE = 0.25
FACE_WINDOW_PAD_FACES = 0.75  # a face not re-found is searched this many face sides around its predicted corners
# a face of a tracked object that the re-find missed is looked for in a window of its own while its
# shortest predicted side is at least this share of its longest (~78 degrees from the camera)
FACE_WINDOW_MIN_FORESHORTENING = 0.2
# ... reaching this many face sides around its predicted corners: the pose predicts a held bracelet's
# faces to a few pixels (0.75, the windows' pad for faces of an object not held, cost 2x the ArUco
# for the same faces found on bench_speed's scene; 0.25 found them all too)
FACE_OWN_PAD_FACES = 0.3
# a tracked bracelet's faces turned this far toward the camera are re-found from its predicted pose (the
# default detector read faces at 70-84 degrees that 70 left out)
FACING_DEG = 85.0


class Planner:
    """Decides and runs each frame's searches; keeps what they need over frames: the faces' last
    corners, objects seen without a pose, the acquisition's pursuit (Pursuit) and its sweep (Search)."""

    def __init__(self, markers: MarkerSet, tracks: dict[str, Track], detector: MarkerDetector,
                 calibration: CameraCalibration, shutter: RollingShutter, refind: bool = True,
                 acquire_decimate: int = 2, acquire_tiles: int = 12, acquire_behind: bool = False):
        self.markers = markers
        self.detector = detector
        self.calibration = calibration
        self.shutter = shutter
        self._refind = refind
        self._tracks = tracks  # the Tracker's, read only here: each object's motion and when it was seen
        owner = markers.owner()
        self._owner = owner  # marker id -> (object, face)
        self._outlines = {m.name: Outline.of(m) for m in markers.objects}
        self._bracelets = frozenset(m.name for m in markers.bracelets)
        self._min_face_mm = min(f.size for m in markers.objects for f in m.faces)
        self._largest_face_mm = {m.name: max(f.size for f in m.faces) for m in markers.objects}
        self._face_mm = {marker_id: face.size for marker_id, (_, face) in owner.items()}  # black-square size, mm
        self.search = Search(detector, calibration.size, acquire_decimate, acquire_tiles, acquire_behind)
        self.pursuit = Pursuit()  # which objects the acquisition is after, and how
        self._unposed: dict[str, tuple[int, list[Detection]]] = {}  # seen last frame, but with no pose to predict from
        self._corners: dict[int, list[tuple[int, np.ndarray]]] = {}  # marker id -> its last (t, corners), oldest first
        self._appearances = Appearances(detector.cells)  # faces seen once whose object has no velocity
        self._last_t: int | None = None
        self.fit_out: set[int] = set()  # this frame's faces a bracelet's fit leaves out beside others (detect)
        self.last_plan = SearchPlan()  # what the last frame searched (the benches', the tests')

    def reset(self) -> None:
        """Forget every frame before (a new session, or a camera that was reopened)."""
        self.search.reset()
        self._corners.clear()
        self._appearances.clear()
        self._unposed.clear()
        self.pursuit.reset()
        self._last_t = None
        self.fit_out = set()
        self.last_plan = SearchPlan()

    def sighted(self, by_object: dict[str, list[Detection]], t: int) -> None:
        """This frame's faces of each object: an object posed from none of them is looked for around them next frame."""
        self._unposed = {name: (t, dets) for name, dets in by_object.items()}

    def posed(self, name: str) -> None:
        """`name` has a pose this frame: the acquisition is no longer after it."""
        if self.pursuit.seen(name):
            self.search.focus(None)
        else:
            self.search.unfocus(name)
        self._unposed.pop(name, None)

    def detect(self, image: np.ndarray, t: int) -> list[Detection]:
        """This frame's searches, in the order they run (last_plan): every face of a tracked object
        re-found from its predicted corners in one batch (_predicted); a window of its own for each
        face of a held object the re-find missed (_face_windows); a window where an object will be
        when none of its faces is re-found, or else the acquisition after it (_object_windows); a
        second look at a flat marker's window that found nothing; the whole frame when the view
        jumped. Then what the next frame's plan needs (_remember)."""
        ids, predicted_all, seen, predictions, unfindable, beyond = self._predicted(image, t)
        keep = [i for i in range(len(ids)) if i not in beyond]
        direct = self.detector.track(image, predicted_all[keep] if beyond else predicted_all,
                                     [ids[i] for i in keep]) if keep else []
        got = {d.id for d in direct}
        # a face turned far (detect.MIN_FORESHORTENING) is re-found for the record but holds no object:
        # one only such faces hold is searched for in its window, as if none of its faces were re-found
        holding = {d.id for d, s in zip(direct, quad_sides(np.array([d.image for d in direct])).tolist())
                   if min(s) >= MIN_FORESHORTENING * max(s)} if direct else set()
        held = {self._owner[i][0].name for i in holding}  # objects the re-find holds
        face_windows = self._face_windows(ids, predicted_all, got, held, beyond) if ids else []
        windows, acquire, lost_now = self._object_windows(t, ids, predicted_all, seen, predictions, unfindable, holding)
        pursuit = self.pursuit
        whole = False
        by_id = {d.id: d for d in direct}
        acquisition = Acquisition()
        ref_name = self.markers.reference.name
        if (acquire and not windows and self.search.may_rest
                and pursuit.resting(t, ref_name, self._tracks[ref_name].found_last, busy=bool(face_windows))):
            # every object searched for has stayed away a while, or the face windows are this frame's
            # search: its plain tile rests; the border's and the lost objects' own tiles never do
            acquire = False
            self.search.rest()
        # without the reference no position is valid: while it is lost (missed last frame, and not
        # re-found now), search all of the frame, beside its window (a hand-held camera's jerk carried
        # the real video's reference out of the window its motion predicted, frames 92-93)
        ref_lost = (not self._tracks[ref_name].found_last
                    and not any(i in got for i in self.markers.reference.ids))
        if windows or acquire or face_windows and ref_lost:
            # a frame with windows to search, or an object to give up, has no time to spare for the
            # border's band (Search.next_boxes): its piece waits a frame
            whole = ref_lost or not windows and not direct
            for d in self.search.find(image, list(windows.values()), acquire,
                                      whole=whole, known=got, spare=not lost_now):
                by_id.setdefault(d.id, d)
            acquisition = self.search.last_acquisition
        if face_windows:
            for d in self.search.find_faces(image, face_windows, known=set(by_id)):
                by_id[d.id] = d
        # a flat marker's window (the reference, a single) that found none of its faces: a second look
        # with ArUco's own threshold passes (tightly spaced markers, printed boards: the window's single
        # 25 px pass found 2 of 14 markers of a chessboard board whose markers touch at their corners)
        again = [w for name, w in windows.items() if name not in self._bracelets
                 and not any(i in by_id for i in self._outlines[name].ids)]
        for w in merge_windows(again):
            for d in self.search.find_again(image, w):
                by_id.setdefault(d.id, d)
        # most of what the last frame held is gone at once (the camera jerked, a photo of another view):
        # the whole frame is searched now rather than each object left to the tile sweep
        had = [m.name for m in self.markers.objects if self._tracks[m.name].found_last]
        gone = sum(1 for name in had if not any(i in by_id for i in self._outlines[name].ids))
        jumped = gone >= SCATTERED_MIN and SCATTERED_SHARE * len(had) <= gone and not (acquire and whole)
        if jumped:
            for d in self.search.find(image, [], True, whole=True, known=set(by_id)):
                by_id.setdefault(d.id, d)
        found = list(by_id.values())
        self.last_plan = SearchPlan(tuple(ids[i] for i in keep), tuple(sorted(got)), tuple(face_windows),
                                    tuple(windows.items()), tuple(again), acquisition, jumped)
        # limbs whose window found nothing (limbs only: with the singles too, the real video had a frame
        # where every position jumped, reference 901 frame 90, tests/test_real_aruco.py)
        pursuit.fruitless |= {name for name in windows if name in self._bracelets
                            and not any(i in by_id for i in self._outlines[name].ids)}
        self._remember(image, t, found, got, held)
        return found

    def _predicted(self, image: np.ndarray, t: int) -> tuple[list[int], np.ndarray | None, list[int],
                                                             dict[str, tuple], set[int], set[int]]:
        """The faces to re-find and their predicted corners (last frame's faces from their image motion,
        a tracked bracelet's faces turning into view from its predicted pose); the faces of those seen
        last frame; each object's predicted pose, where one was asked for; the faces no search can find
        this frame, and the indices of those predicted too far out to re-find."""
        k, dist = self.calibration.camera_matrix, self.calibration.dist_coeffs
        pursuit = self.pursuit
        seen, predicted, static = self._predicted_corners(t) if self._refind else ([], None, set())
        for i in static:
            # seen once, of an object with no velocity: where its appearance went (vision/appearance.py)
            if self._tracks[self._owner[i][0].name].filter.updates < 2:
                j = seen.index(i)
                moved = self._appearances.moved(image, self._last_t, i, predicted[j])
                if moved is not None:
                    predicted[j] = moved
        ids, corners = list(seen), [predicted] if seen else []
        predictions = {}  # each object's predicted pose, where one was asked for (Track.prediction: ~7 us)
        for model in self.markers.objects:
            track = self._tracks[model.name]
            if not self._refind:
                continue
            moving = track.filter.updates >= 2  # the filter has a velocity: its pose predicts a face better than a still copy
            if len(model.faces) == 1 and not (moving and model.faces[0].id in static):
                continue
            if model.name in pursuit.exited:
                continue  # it left the view: its faces are predicted on beyond the border
            # every bracelet's faces turning into view are looked for every frame: one looked for in
            # turn, a bracelet every fourth frame, missed 46 of the 65 square faces the default
            # detector found and movitd did not on bench_speed's scene (the projection: ~30 us a bracelet)
            p = predictions[model.name] = track.prediction(t)
            if p is None:
                continue
            new_ids, new_corners = facing_faces(self._outlines[model.name], p[0], p[1], k, dist, FACING_DEG,
                                                self.detector.lens)
            # of them, those turning into view and those seen once, which the pose predicts better than
            # a still copy; the rest are predicted from their corners' motion already
            use = [j for j, i in enumerate(new_ids) if i not in self._corners or moving and i in static]
            if not use:
                continue
            # the pose is of the middle row's instant
            skewed = self.shutter.skew(new_corners[use] if len(use) < len(new_ids) else new_corners, model.name)
            for j, quad in zip(use, skewed):
                i = new_ids[j]
                if i not in self._corners:  # turning into view
                    ids.append(i)
                    corners.append(quad[None])
                else:
                    corners[0][seen.index(i)] = quad
        predicted_all = np.concatenate(corners) if ids else None
        # faces no search can find this frame: turned nearly edge-on, or predicted partly outside
        # the frame (ArUco needs the whole face inside; on the bench scene whose wrists leave the
        # frame half the windows were for such faces)
        unfindable = set()
        beyond = set()  # of them, those predicted more than a grid cell outside (none of 263 on the bench was re-found)
        if ids:
            # (a dozen faces: plain floats cost less than numpy's calls)
            past = past_border_px(*quad_bounds(predicted_all), self.calibration.size)
            cells = self.detector.cells
            for i, (s, over) in enumerate(zip(quad_sides(predicted_all).tolist(), past)):
                if over > 0.0 or not min(s) >= MIN_FORESHORTENING * max(s):
                    unfindable.add(ids[i])
                    if over * cells > max(s):
                        beyond.add(i)
        return ids, predicted_all, seen, predictions, unfindable, beyond

    def _object_windows(self, t: int, ids: list[int], predicted_all: np.ndarray | None, seen: list[int],
                        predictions: dict[str, tuple], unfindable: set[int],
                        holding: set[int]) -> tuple[dict[str, Window], bool, bool]:
        """A window for each object none of whose faces the re-find holds: where its pose predicts it,
        around its faces' predicted corners, or around where it was seen without a pose. An object with
        none is lost, and the acquisition is after it (Pursuit, Search.focus). Also: whether the
        acquisition runs this frame, and whether an object was lost this frame."""
        k, dist = self.calibration.camera_matrix, self.calibration.dist_coeffs
        pursuit = self.pursuit
        windows: dict[str, Window] = {}
        acquire = False
        lost_now = False  # an object lost this frame (its exit is this frame's extra work)
        for model in self.markers.objects:
            track = self._tracks[model.name]
            # faces seen last frame and still findable (square enough, detect.MIN_FORESHORTENING, and inside)
            expected = [f.id for f in model.faces if f.id in self._corners and f.id in seen
                        and f.id not in unfindable]
            if any(f.id in holding for f in model.faces):
                # the faces re-found hold the pose; those not re-found are tried again from it next
                # frame (facing_faces) rather than searched for in a window now (on the bench scene
                # such windows were 43 of 59, and without them the limbs came out more accurate:
                # 2.26 mm mean instead of 2.29, the largest error on the normal scene 6.7 mm instead of 14.2)
                continue
            w = None
            # a window found none of its faces since it was last seen: it has left the view or turned away
            # (on the bench scene 7 of 16 windows were such, a wrist leaving the frame searched for
            # four frames in a row in growing windows); the acquisition looks where it was last
            if model.name not in pursuit.fruitless:
                # none re-found: where the faces it showed last frame were predicted
                around = corners_window(predicted_all[[ids.index(i) for i in expected]], FACE_WINDOW_PAD_FACES,
                                        self.calibration.size) if expected else None
                predicted_pose = predictions[model.name] if model.name in predictions else track.prediction(t)
                w = None if predicted_pose is None else object_window(
                    self._outlines[model.name], predicted_pose[0], predicted_pose[1], k, dist, predicted_pose[2],
                    self.calibration.size, self.detector.lens)
                if around is not None:
                    # none of the faces it showed last frame re-found: the window also covers where their
                    # corners were predicted (on a handheld camera's jerk the pose's prediction fell short of
                    # the reference's face on the real video, where the corners' parabola did not)
                    w = around if w is None else w.union(around)
                unposed = self._unposed.get(model.name)
                if w is None and unposed is not None and t - unposed[0] <= UNPOSED_MAX_NS:
                    # seen last frame without a pose (a reference not yet accepted, a face too oblique):
                    # look around where its faces were
                    w = detection_window(unposed[1], UNPOSED_PAD_FACES, self.calibration.size)
                    acquire = True
            if w is None:
                acquire = True
                if model.name not in pursuit.lost and track.filter.started:
                    # just lost: the acquisition looks where it was last (Search.focus); lost
                    # at the border, it left the view, and when every object not tracked did (one never
                    # found yet may be anywhere), only the border is searched for a while
                    x, y = self._image_point(track.filter.x)
                    face_px = float(k[0, 0]) * self._largest_face_mm[model.name] / max(track.filter.x[2], 1.0)
                    if self.search.left_view(x, y, face_px):
                        pursuit.exited.add(model.name)
                    out = model.name in pursuit.exited and all(
                        self._tracks[o.name].found_last or o.name in pursuit.exited for o in self.markers.objects)
                    pursuit.lost[model.name] = t
                    self.search.focus(x, y, face_px if out else None, model.name)
                    lost_now = True
            else:
                # a limb's window is searched halved (Window's own constructor: dataclasses.replace costs ~10 us)
                windows[model.name] = w if model.name not in self._bracelets else Window(
                    w.x0, w.y0, w.x1, w.y1, w.face_min_px, w.face_max_px, True)
                acquire = acquire or not track.found_last
        return windows, acquire, lost_now

    def _remember(self, image: np.ndarray, t: int, found: list[Detection], got: set[int], held: set[str]) -> None:
        """What the next frame's plan reads: each face's corners, the appearance of faces whose object
        has no velocity, the smallest face to expect (the acquisition's decimation), and the faces the
        bracelets' fits leave out this frame (fit_out)."""
        if self._refind:  # only the re-find reads last frames' corners
            self._remember_corners(found, t)
            # faces of objects that will have no velocity next frame (one sighting after a gap, or the first)
            self._appearances.remember(image, t, [(d.id, d.image) for d in found if not self._tracks[
                self._owner[d.id][0].name].alive(t)])
        if found:
            # the smallest configured face at the scale of the farthest marker found (its longest
            # side: a face seen obliquely is foreshortened across, not along, the turn)
            all_sides = quad_sides(np.array([d.image for d in found])).tolist()
            face_mm = self._face_mm
            self.search.smallest_face_px = min(max(s) / face_mm[d.id] for s, d in zip(all_sides, found)) * self._min_face_mm
            # faces a bracelet's fit leaves out beside others (Tracker._state): seen nearly edge-on
            # (detect.MIN_FORESHORTENING), or found only in their own window beside faces the re-find
            # confirmed (turned far or blurred: fitted too, they moved the normal scene's worst limb
            # error from 7.2 to 9.6 mm, bench/bench_accuracy.py)
            self.fit_out = {d.id for s, d in zip(all_sides, found) if min(s) < MIN_FORESHORTENING * max(s)
                             or d.id not in got and self._owner[d.id][0].name in held}
        else:
            self.fit_out = set()


    def _face_windows(self, ids: list[int], predicted: np.ndarray, got: set[int], held: set[str],
                      beyond: set[int]) -> list[Window]:
        """Windows around the faces of objects held by other faces that the re-find did not confirm
        (turned far, small, blurred), when predicted wholly inside the frame and large enough for
        ArUco: the tracker must find every face a full-frame detector would, not just enough of them
        to hold the pose (the pose fit leaves them out beside the confirmed ones, Tracker._state)."""
        missed = [j for j, i in enumerate(ids) if i not in got and j not in beyond and self._owner[i][0].name in held]
        if not missed:
            return []
        quads = predicted[missed]
        corners = quads.tolist()  # (a face or two: plain floats cost less than numpy's calls)
        inside = past_border_px(*quad_bounds(quads), self.calibration.size)
        sides = quad_sides(quads).tolist()
        keep = [k for k, (over, s) in enumerate(zip(inside, sides))
                if over <= 0.0 and max(s) >= ACQUIRE_MIN_FACE_PX and min(s) >= FACE_WINDOW_MIN_FORESHORTENING * max(s)]
        if not keep:
            return []
        windows = [points_window(corners[k], FACE_OWN_PAD_FACES, self.calibration.size) for k in keep]
        # sized by the face's longest side: its shortest is foreshortened, and would ask for the
        # small faces' two threshold passes where the one of a face that size finds it
        return [Window(w.x0, w.y0, w.x1, w.y1, max(sides[k]), max(sides[k]))
                for k, w in zip(keep, windows) if w is not None]

    def _image_point(self, p: list[float]) -> tuple[float, float]:
        """Where a camera-frame point (mm) is in the image: through the lens's table (cv2.projectPoints
        costs ~8 us a call for one point, the table ~3)."""
        k = self.calibration.camera_matrix
        z = max(p[2], 1.0)
        u = float(k[0, 0]) * p[0] / z + float(k[0, 1]) * p[1] / z + float(k[0, 2])
        v = float(k[1, 1]) * p[1] / z + float(k[1, 2])
        x, y = self.detector.lens.distort(np.array([u, v])).tolist()
        return x, y

    def _predicted_corners(self, t: int) -> tuple[list[int], np.ndarray, set[int]]:
        """Faces seen in the last frame and where their corners will be now, and those of them with no
        image velocity yet (seen one frame only: their last corners).

        Seen in three frames in a row, a face's corners are extrapolated on the parabola through
        them (constant image acceleration); in two, on their line. On the cluttered bench scene the
        parabola leaves a median 0.10 grid cells (0.5 % of faces beyond half a cell, which the
        re-find cannot catch), the line 0.22 (8 %): a crawling limb turns as it swings."""
        ids, static = [], set()
        # out = wa a + wb b + wc c over every face at once: each face's three weights in plain floats
        # (its oldest sightings its newest where it has fewer), the corners combined in five array calls
        a_s, b_s, c_s, wa, wb, wc = [], [], [], [], [], []
        for marker_id, seen in self._corners.items():
            t_last = seen[-1][0]
            if t_last != self._last_t or t <= t_last:
                continue
            gap = t - t_last
            c = seen[-1][1]
            # extrapolated no further than the sightings span (after a stall the parabola's weights
            # grow without bound): beyond, the line; beyond twice its step, the last corners
            if len(seen) == 3 and seen[0][0] < seen[1][0] < t_last and gap <= t_last - seen[0][0]:
                (ta, a), (tb, b), (tc, _) = seen
                la = (t - tb) * (t - tc) / ((ta - tb) * (ta - tc))
                lb = (t - ta) * (t - tc) / ((tb - ta) * (tb - tc))
                a_s.append(a), b_s.append(b), wa.append(la), wb.append(lb), wc.append(1.0 - la - lb)
            elif len(seen) >= 2 and seen[-2][0] < t_last and gap <= 2 * (t_last - seen[-2][0]):
                (tb, b), (tc, _) = seen[-2:]
                r = (t - tc) / (tc - tb)
                a_s.append(c), b_s.append(b), wa.append(0.0), wb.append(-r), wc.append(1.0 + r)
            else:
                a_s.append(c), b_s.append(c), wa.append(0.0), wb.append(0.0), wc.append(1.0)
                static.add(marker_id)
            c_s.append(c)
            ids.append(marker_id)
        if not ids:
            return ids, np.zeros((0, 4, 2)), static
        # the three terms in one product, summed in the order written (a reduce over three adds them left to right)
        sightings = np.array(a_s + b_s + c_s).reshape(3, len(ids), 4, 2)
        out = np.add.reduce(np.array((wa, wb, wc))[..., None, None] * sightings, axis=0)
        return ids, out, static

    def _remember_corners(self, found: list[Detection], t: int) -> None:
        """Each face's corners in up to three frames in a row (a frame without it starts it again)."""
        last = self._corners
        self._corners = {}
        for d in found:
            prev = last.get(d.id)
            # a history of strictly later frames only (a repeated timestamp starts it again)
            self._corners[d.id] = [(t, d.image)] if prev is None or prev[-1][0] != self._last_t or t <= prev[-1][0] \
                else prev[-2:] + [(t, d.image)]
        self._last_t = t
