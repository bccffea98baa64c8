"""One frame in, one FrameRecord out: detect -> PnP per object -> reference transform (eqs 3.1-3.3).

The same Tracker runs live (service.py) and offline (offline.py), so a recorded session
reprocessed later gives what the robot would have seen.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .calibration import CameraCalibration
from .camera.base import Frame
from .records import NOT_SEEN, FrameRecord, MarkerPose, ObjectState, ReferenceState
from .vision.appearance import Appearances
from .vision.detect import MIN_FORESHORTENING, Detection, DetectorOptions, MarkerDetector
from .vision.edges import KernelInputError, past_border_px, quad_sides
from .vision.geometry import MarkerSet, Pose, RigidModel, in_reference_frame
from .vision.motion import Track, blur_speed_limit_mm_s
from .vision.pose import PoseSolver, rvec_of
from .vision.reference import ReferenceEstimate, ReferenceOptions, ReferenceTracker, view_moved
from .vision.search import (ACQUIRE_MIN_FACE_PX, Acquisition, Outline, Pursuit, Search, SearchPlan, Window,
                            corners_window, detection_window, facing_faces, merge_windows, object_window)
from .vision.shutter import RollingShutter
from .vision.uncertainty import calibration_floor_px, corner_sigma_px, object_sigmas_mm, pose_covariance


UNPOSED_MAX_NS = 60_000_000  # an unposed sighting guides the next frame or two (40 fps)
UNPOSED_PAD_FACES = 1.5
PREV_FRAME_MAX_NS = 100_000_000  # the frame before, for judging a held reference against the view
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


class FrameSizeError(ValueError):
    """Frames of another size than the calibration: a set-up mistake, not a bad frame."""


@dataclass(frozen=True)
class TrackerOptions:
    method: str = "movit"  # "movit" | "prototype" (the dissertation's: defaults, ITERATIVE, one face)
    with_markers: bool = False  # add raw per-marker camera-frame poses to each record
    search: str = "predict"  # "predict" (windows from each object's motion, vision/search.py) | "full" (every frame)
    blur_gamma: float = 0.5  # motion.blur_gamma: blur allowed in one exposure, in grid cells (too_fast)
    # a lost limb is searched for over this many frames at 1296x972, in proportion to the frame's area
    # elsewhere (one tile of the frame each, every other frame the tile where it was last, vision/search.py).
    # 24 cost 0.6x as much a tile (the tile's ArUco grows with its pixels), but the sweep's 48 frames cost the
    # dim-fast-small scenes tracking (96.2 % against 98.3 %, bench/bench_accuracy.py)
    acquire_tiles: int = 12
    acquire_decimate: int = 2
    # re-find every face seen last frame from its predicted corners (a coarse wide edge pass, two of
    # the usual width and the code check, for all faces in one batch, no ArUco) before any window
    # search; False: a window with ArUco around every object (slower, the same accuracy)
    refind: bool = True
    # the camera's rolling shutter, one row to the next (camera.row_time_s: 0 a global shutter, None
    # unknown, a webcam's): every face's corners are carried to the middle row's instant (vision/shutter.py).
    # 0 unless told: frames are taken as they come
    row_time_s: float | None = 0.0
    # the acquisition's sweep over the tiles on a thread of its own (vision/behind.py): the live daemon's.
    # False: inline, the same result every run (movitd track, the tests, the benches' default)
    acquire_behind: bool = False


class Tracker:
    def __init__(self, markers: MarkerSet, dictionary: str, calibration: CameraCalibration,
                 options: TrackerOptions = TrackerOptions()):
        self.markers = markers
        self.options = options
        self.calibration = calibration
        detector_options = DetectorOptions(aruco_defaults=options.method == "prototype")
        owner = markers.owner()
        # the reference's faces, which every position hangs on, must also pass the square-fit check
        # when re-found (clutter touches its border), or their window with the full corner checks runs
        self.detector = MarkerDetector(dictionary, set(owner), calibration, detector_options,
                                       square_checked=markers.reference.ids)
        self.solver = PoseSolver(calibration.camera_matrix, method=options.method)
        self._floor_px = calibration_floor_px(calibration.rms_px)  # sigma_mm only, never a decision
        self.reference = ReferenceTracker(markers.reference, calibration.camera_matrix,
                                          ReferenceOptions(floor_px=self._floor_px))
        # the dissertation's method takes the frame as it comes
        self.shutter = RollingShutter(0.0 if options.method == "prototype" else options.row_time_s, calibration.size[1],
                                      {marker_id: model.name for marker_id, (model, _) in owner.items()})
        self._owner = owner  # marker id -> (object, face)
        self._tracks = {m.name: Track(turns=len(m.faces) > 1) for m in markers.objects}
        self._outlines = {m.name: Outline.of(m) for m in markers.objects}
        self._unposed: dict[str, tuple[int, list[Detection]]] = {}  # seen last frame, but with no pose to predict from
        self.search = Search(self.detector, calibration.size, options.acquire_decimate, options.acquire_tiles,
                             options.acquire_behind)
        self._corners: dict[int, list[tuple[int, np.ndarray]]] = {}  # marker id -> its last (t, corners), oldest first
        self._appearances = Appearances(self.detector.cells)  # faces seen once whose object has no velocity
        self._last_t: int | None = None
        self._bracelets = frozenset(m.name for m in markers.bracelets)
        self.pursuit = Pursuit()  # which objects the acquisition is after, and how
        self._fit_out: set[int] = set()  # this frame's faces a bracelet's fit leaves out beside others (_detect)
        self._cam_prev: tuple[int | None, dict[str, tuple]] = (None, {})  # last frame's camera-frame positions
        self._min_face_mm = min(f.size for m in markers.objects for f in m.faces)
        self._largest_face_mm = {m.name: max(f.size for f in m.faces) for m in markers.objects}
        # faces re-found from their predictions: all of them
        self._refind_ids = frozenset(f.id for m in markers.objects for f in m.faces)
        # for the live view (markers and reference axes): the last processed frame's detections and
        # the reference pose its positions were taken in (None: no reference, or the prototype's)
        self.last_detections: list[Detection] = []
        self.last_reference_pose: Pose | None = None
        self.last_plan = SearchPlan()  # what the last frame searched (the benches', the tests')
        self._face_mm = {marker_id: face.size for marker_id, (_, face) in owner.items()}  # black-square size, mm
        self.rejected_frames = 0  # frames dropped because the compiled kernel refused an input (process)

    def reset(self) -> None:
        """Forget the previous frame's poses (a new session, or a camera that was reopened)."""
        self.solver.reset()
        self.reference.reset()
        self.shutter.reset()
        for track in self._tracks.values():
            track.reset()
        self.search.reset()
        self._corners.clear()
        self._appearances.clear()
        self._unposed.clear()
        self.pursuit.reset()
        self._last_t = None
        self._cam_prev = (None, {})
        self.last_detections = []
        self.last_reference_pose = None
        self.last_plan = SearchPlan()

    def process(self, frame: Frame) -> FrameRecord:
        """The frame's record. A frame one of whose inputs the compiled kernel refuses (a NaN or a size
        its arithmetic cannot take: a prediction gone wrong) is dropped rather than crash the loop: its
        record sees nothing and says `rejected`, `rejected_frames` counts it, and tracking starts
        afresh from the next frame (the state the frame left half-updated is not trusted)."""
        try:
            return self._process(frame)
        except KernelInputError:
            self.rejected_frames += 1
            self.reset()
            return FrameRecord(seq=frame.seq, t_capture_ns=frame.t_capture_ns, exposure_us=frame.exposure_us,
                               gain=frame.gain, reference=ReferenceState(False),
                               limbs={m.name: NOT_SEEN for m in self.markers.bracelets},
                               singles={m.name: NOT_SEEN for m in self.markers.singles},
                               t_processed_ns=time.monotonic_ns(), rejected=True)

    def _process(self, frame: Frame) -> FrameRecord:
        if frame.image.shape[1::-1] != tuple(self.calibration.size):
            w, h = frame.image.shape[1], frame.image.shape[0]
            cw, ch = self.calibration.size
            sx, sy = w / cw, h / ch
            advice = (f"set camera.mode to [{w}, {h}] (a calibration of the same field of view is scaled to it)"
                      if abs(sx - sy) <= 0.01 * max(sx, sy) else
                      f"these frames have another aspect ratio ({w / h:.3f} against {cw / ch:.3f}), so no camera.mode "
                      f"scales the calibration to them: calibrate this camera at {w}x{h} (movitd calibrate-camera) "
                      f"and set camera.calibration and camera.mode [{w}, {h}]")
            raise FrameSizeError(f"the camera delivers {w}x{h} frames but the calibration is for {cw}x{ch}: {advice}")
        detections = self.shutter.correct(self._detect(frame.image, frame.t_capture_ns), frame.t_capture_ns)
        self.last_detections = detections
        by_object: dict[str, list[Detection]] = {}
        for det in detections:
            by_object.setdefault(self._owner[det.id][0].name, []).append(det)
        t = frame.t_capture_ns
        self._unposed = {name: (t, dets) for name, dets in by_object.items()}
        ref_model = self.markers.reference
        ref = self._reference(ref_model, by_object.get(ref_model.name, []), t)
        self.last_reference_pose = ref.pose if ref is not None else None
        self._moved(ref_model, ref.pose if ref is not None and not ref.held else None, t)
        reference = (ReferenceState(True, ref.reproj_px, ref.held, ref.age_ms) if ref is not None
                     else ReferenceState(False))
        limbs, singles = self._states(by_object, ref, t, frame.exposure_us)
        cam = {name: o.cam_pos_mm for objs in (limbs, singles) for name, o in objs.items() if o.cam_pos_mm}
        if (ref is not None and ref.held and self._cam_prev[0] is not None and t - self._cam_prev[0] <= PREV_FRAME_MAX_NS
                and view_moved(self._cam_prev[1], cam, self.reference.options.hold_shift_mm)):
            # the held reference would move every position by what the view moved: no positions this frame
            ref, reference = None, ReferenceState(False)
            self.last_reference_pose = None  # the live view draws no reference axes the positions did not use
            limbs = {k: _unreferenced(o) for k, o in limbs.items()}
            singles = {k: _unreferenced(o) for k, o in singles.items()}
        self._cam_prev = (t, cam)
        return FrameRecord(
            seq=frame.seq, t_capture_ns=t, exposure_us=frame.exposure_us, gain=frame.gain,
            reference=reference, limbs=limbs, singles=singles,
            markers=self._marker_poses(detections) if self.options.with_markers else None,
            t_processed_ns=time.monotonic_ns())

    def _reference(self, model: RigidModel, dets: list[Detection], t: int) -> ReferenceEstimate | None:
        """movitd: the reference over time (vision/reference.py); the prototype: this frame's fit alone."""
        if self.options.method != "prototype":
            return self.reference.update(dets, t)
        found = self.solver.solve(model, dets, t)
        if found is None:
            return None
        corners = np.concatenate([model.face(i).corners for i in found.faces])
        cov = pose_covariance(corners, found.pose, self.solver.k, corner_sigma_px([], found.reproj_px, len(corners)))
        return ReferenceEstimate(found.pose, cov, found.reproj_px, found.faces)

    def _detect(self, image, t: int) -> list[Detection]:
        """Tracking by prediction (vision/search.py): every face of a tracked object re-found from its
        predicted corners in one batch (last frame's faces from their image motion, faces turning
        into view from the predicted pose); a window where an object will be when none of its
        faces is re-found (faces re-found hold its pose, and the others are tried again from it next
        frame); one acquisition tile while any object is lost; a second look when the reference is
        not where it should be."""
        if self.options.method == "prototype" or self.options.search == "full":
            return self.detector.detect(image)
        k, dist = self.calibration.camera_matrix, self.calibration.dist_coeffs
        pursuit = self.pursuit
        seen, predicted, static = self._predicted_corners(t, self._refind_ids) if self.options.refind else ([], None, set())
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
            if not self.options.refind or model.faces[0].id not in self._refind_ids:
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
            new_corners = self.shutter.skew(new_corners, model.name)  # the pose is of the middle row's instant
            for j, i in enumerate(new_ids):
                if i not in self._corners:  # turning into view
                    ids.append(i)
                    corners.append(new_corners[j:j + 1])
                elif moving and i in static:
                    corners[0][seen.index(i)] = new_corners[j]
        predicted_all = np.concatenate(corners) if ids else None
        # faces no search can find this frame: turned nearly edge-on, or predicted partly outside
        # the frame (ArUco needs the whole face inside; on the bench scene whose wrists leave the
        # frame half the windows were for such faces)
        unfindable = set()
        beyond = set()  # of them, those predicted more than a grid cell outside (none of 263 on the bench was re-found)
        if ids:
            # (a dozen faces: plain floats cost less than numpy's calls)
            past = past_border_px(predicted_all.min(axis=1).tolist(), predicted_all.max(axis=1).tolist(),
                                  self.calibration.size)
            cells = self.detector.cells
            for i, (s, over) in enumerate(zip(quad_sides(predicted_all).tolist(), past)):
                if over > 0.0 or not min(s) >= MIN_FORESHORTENING * max(s):
                    unfindable.add(ids[i])
                    if over * cells > max(s):
                        beyond.add(i)
        keep = [i for i in range(len(ids)) if i not in beyond]
        direct = self.detector.track(image, predicted_all[keep] if beyond else predicted_all,
                                     [ids[i] for i in keep]) if keep else []
        got = {d.id for d in direct}
        # a face turned far (detect.MIN_FORESHORTENING) is re-found for the record but holds no object:
        # one only such faces hold is searched for in its window, as if none of its faces were re-found
        holding = {d.id for d, s in zip(direct, quad_sides(np.array([d.image for d in direct])).tolist())
                   if min(s) >= MIN_FORESHORTENING * max(s)} if direct else set()
        held = {self._owner[i][0].name for i in holding}  # objects the re-find holds
        windows: dict[str, Window] = {}
        face_windows = self._face_windows(ids, predicted_all, got, held, beyond) if ids else []
        acquire = whole = False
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
                    # just lost: every other acquisition looks where it was last (Search.focus); lost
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
        by_id = {d.id: d for d in direct}
        acquisition = Acquisition()
        ref_name = self.markers.reference.name
        if (acquire and not windows and self.search.behind is None
                and pursuit.resting(t, ref_name, self._tracks[ref_name].found_last)):
            acquire = False  # every object searched for has stayed away a while: this frame rests (not behind)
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
        if self.options.refind:  # only the re-find reads last frames' corners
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
            # faces a bracelet's fit leaves out beside others (_state): seen nearly edge-on
            # (detect.MIN_FORESHORTENING), or found only in their own window beside faces the re-find
            # confirmed (turned far or blurred: fitted too, they moved the normal scene's worst limb
            # error from 7.2 to 9.6 mm, bench/bench_accuracy.py)
            self._fit_out = {d.id for s, d in zip(all_sides, found) if min(s) < MIN_FORESHORTENING * max(s)
                             or d.id not in got and self._owner[d.id][0].name in held}
        else:
            self._fit_out = set()
        return found

    def _face_windows(self, ids: list[int], predicted: np.ndarray, got: set[int], held: set[str],
                      beyond: set[int]) -> list[Window]:
        """Windows around the faces of objects held by other faces that the re-find did not confirm
        (turned far, small, blurred), when predicted wholly inside the frame and large enough for
        ArUco: the tracker must find every face a full-frame detector would, not just enough of them
        to hold the pose (the pose fit leaves them out beside the confirmed ones, _state)."""
        missed = [j for j, i in enumerate(ids) if i not in got and j not in beyond and self._owner[i][0].name in held]
        if not missed:
            return []
        quads = predicted[missed]
        inside = past_border_px(quads.min(axis=1).tolist(), quads.max(axis=1).tolist(), self.calibration.size)
        sides = quad_sides(quads).tolist()
        keep = [k for k, (over, s) in enumerate(zip(inside, sides))
                if over <= 0.0 and max(s) >= ACQUIRE_MIN_FACE_PX and min(s) >= FACE_WINDOW_MIN_FORESHORTENING * max(s)]
        if not keep:
            return []
        windows = [corners_window(quads[k:k + 1], FACE_OWN_PAD_FACES, self.calibration.size) for k in keep]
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

    def _predicted_corners(self, t: int, among: set[int] | frozenset[int]) -> tuple[list[int], np.ndarray, set[int]]:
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
            if t_last != self._last_t or t <= t_last or marker_id not in among:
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
        out = np.array(wa)[:, None, None] * np.array(a_s)
        out += np.array(wb)[:, None, None] * np.array(b_s)
        out += np.array(wc)[:, None, None] * np.array(c_s)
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

    def _moved(self, model: RigidModel, pose: Pose | None, t: int) -> None:
        track = self._tracks[model.name]
        if pose is None:
            track.missed()
        else:
            if self.pursuit.seen(model.name):
                self.search.focus(None)
            else:
                self.search.unfocus(model.name)
            track.seen(t, pose.R, pose.t)
            self._unposed.pop(model.name, None)

    def _motion(self, model: RigidModel, exposure_us: int) -> tuple[float | None, bool]:
        """Speed (camera frame, what blurs the image) and whether it exceeds the exposure's limit (eq 3.8)."""
        speed = self._tracks[model.name].filter.speed_mm_s
        if speed is None:
            return None, False
        return speed, speed > blur_speed_limit_mm_s(self.options.blur_gamma, model.q_mm, exposure_us)

    def _states(self, by_object: dict[str, list[Detection]], ref: ReferenceEstimate | None, t: int,
                exposure_us: int) -> tuple[dict[str, ObjectState], dict[str, ObjectState]]:
        """Every limb's and single's state; their sigma_mm in one batch (uncertainty.object_sigmas_mm)."""
        states: dict[str, ObjectState | _Positioned] = {}
        for model in self.markers.bracelets + self.markers.singles:
            states[model.name] = self._state(model, by_object, ref, t, exposure_us)
        positioned = [(name, s) for name, s in states.items() if isinstance(s, _Positioned)]
        if positioned:
            # in the reference's frame (eq 3.3), every object in one product
            for (_, s), pos in zip(positioned, in_reference_frame(ref.pose, [s.cam for _, s in positioned]).tolist()):
                s.pos = tuple(pos)
            sigmas = object_sigmas_mm([s.corners for _, s in positioned], [s.pose for _, s in positioned],
                                      [s.sigma_px for _, s in positioned], ref.pose, ref.cov, self.solver.k,
                                      [s.info for _, s in positioned])
            for (name, s), sigma in zip(positioned, sigmas):
                states[name] = ObjectState(True, s.pos, s.faces, s.reproj_px, s.cam, sigma_mm=float(sigma) if math.isfinite(sigma) else None,
                                           speed_mm_s=s.speed, too_fast=s.too_fast)
        return ({m.name: states[m.name] for m in self.markers.bracelets},
                {m.name: states[m.name] for m in self.markers.singles})

    def _state(self, model: RigidModel, by_object: dict[str, list[Detection]], ref: ReferenceEstimate | None,
               t: int, exposure_us: int) -> "ObjectState | _Positioned":
        dets = by_object.get(model.name, [])
        if len(dets) > 1 and self._fit_out:
            # a face seen nearly edge-on bends a bracelet's fit more than it adds (detect.MIN_FORESHORTENING)
            square = [d for d in dets if d.id not in self._fit_out]
            if square and len(square) < len(dets):
                dets = square
        track = self._tracks[model.name]
        near = track.filter.predict(t) if track.filter.updates >= 2 and track.alive(t) else None
        found = self.solver.solve(model, dets, t, near)
        self._moved(model, found.pose if found is not None else None, t)
        if found is None:
            return NOT_SEEN
        cam = tuple(found.pose.t.tolist())  # (floats, one call)
        speed, too_fast = self._motion(model, exposure_us)
        if ref is None:
            # seen, but with no reference there is no position the robot can use
            return ObjectState(False, None, found.faces, found.reproj_px, cam, speed_mm_s=speed, too_fast=too_fast)
        corners = found.corners if found.corners is not None else np.concatenate([model.face(i).corners
                                                                                  for i in found.faces])
        sigma_px = corner_sigma_px([d.sigma_px for d in dets if d.id in found.faces], found.reproj_px, len(corners),
                                   floor_px=self._floor_px)
        return _Positioned(None, found.faces, found.reproj_px, cam, speed, too_fast, found.pose, corners, sigma_px,
                           found.info)

    def _marker_poses(self, detections: list[Detection]) -> tuple[MarkerPose, ...]:
        out = []
        for det in detections:
            _, face = self._owner[det.id]
            pose = self.solver.marker_pose(face.size, det)
            out.append(MarkerPose(det.id, tuple((float(u), float(v)) for u, v in det.image),
                                  tuple(float(x) for x in rvec_of(pose.R)), tuple(float(x) for x in pose.t)))
        return tuple(out)


@dataclass(slots=True)
class _Positioned:
    """A valid object's state before its position in the reference's frame and its sigma_mm (_states:
    every object's at once), and what they take."""

    pos: tuple[float, float, float] | None
    faces: tuple[int, ...]
    reproj_px: float
    cam: tuple[float, float, float]
    speed: float | None
    too_fast: bool
    pose: Pose
    corners: np.ndarray
    sigma_px: float
    info: np.ndarray | None  # the fit's JᵀJ (PoseSolver), when it has one


def _unreferenced(o: ObjectState) -> ObjectState:
    """Seen, but with no reference to put it in: what the robot gets is `valid: false`."""
    if o.pos_mm is None:
        return o
    return ObjectState(False, None, o.faces, o.reproj_px, o.cam_pos_mm, speed_mm_s=o.speed_mm_s, too_fast=o.too_fast)
