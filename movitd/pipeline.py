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
from .vision.detect import Detection, DetectorOptions, MarkerDetector
from .vision.edges import KernelInputError
from .vision.geometry import MarkerSet, Pose, RigidModel, in_reference_frame
from .vision.motion import Track, blur_speed_limit_mm_s
from .vision.pose import PoseSolver, rvec_of
from .vision.reference import ReferenceEstimate, ReferenceOptions, ReferenceTracker, view_moved
from .vision.planner import Planner
from .vision.shutter import RollingShutter
from .vision.uncertainty import calibration_floor_px, corner_sigma_px, object_sigmas_mm, pose_covariance


PREV_FRAME_MAX_NS = 100_000_000  # the frame before, for judging a held reference against the view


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
        # what each frame searches, and where (vision/planner.py)
        self.planner = Planner(markers, self._tracks, self.detector, calibration, self.shutter, options.refind,
                               options.acquire_decimate, options.acquire_tiles, options.acquire_behind)
        self._cam_prev: tuple[int | None, dict[str, tuple]] = (None, {})  # last frame's camera-frame positions
        # for the live view (markers and reference axes): the last processed frame's detections and
        # the reference pose its positions were taken in (None: no reference, or the prototype's)
        self.last_detections: list[Detection] = []
        self.last_reference_pose: Pose | None = None
        self.rejected_frames = 0  # frames dropped because the compiled kernel refused an input (process)

    def reset(self) -> None:
        """Forget the previous frame's poses (a new session, or a camera that was reopened)."""
        self.solver.reset()
        self.reference.reset()
        self.shutter.reset()
        for track in self._tracks.values():
            track.reset()
        self.planner.reset()
        self._cam_prev = (None, {})
        self.last_detections = []
        self.last_reference_pose = None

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
        found = (self.detector.detect(frame.image) if self.options.method == "prototype" or self.options.search == "full"
                 else self.planner.detect(frame.image, frame.t_capture_ns))
        detections = self.shutter.correct(found, frame.t_capture_ns)
        self.last_detections = detections
        by_object: dict[str, list[Detection]] = {}
        for det in detections:
            by_object.setdefault(self._owner[det.id][0].name, []).append(det)
        t = frame.t_capture_ns
        self.planner.sighted(by_object, t)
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

    def _moved(self, model: RigidModel, pose: Pose | None, t: int) -> None:
        track = self._tracks[model.name]
        if pose is None:
            track.missed()
        else:
            self.planner.posed(model.name)
            track.seen(t, pose.R, pose.t)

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
        fit_out = self.planner.fit_out
        if len(dets) > 1 and fit_out:
            # a face seen nearly edge-on bends a bracelet's fit more than it adds (detect.MIN_FORESHORTENING)
            square = [d for d in dets if d.id not in fit_out]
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
