"""One frame in, one FrameRecord out: detect -> PnP per object -> reference transform (eqs 3.1-3.3).

The same Tracker runs live (service.py) and offline (offline.py), so a recorded session
reprocessed later gives what the robot would have seen.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from .calibration import CameraCalibration
from .camera.base import Frame
from .records import NOT_SEEN, FrameRecord, MarkerPose, ObjectState, ReferenceState
from .vision.detect import Detection, DetectorOptions, MarkerDetector
from .vision.geometry import MarkerSet, RigidModel, in_reference_frame
from .vision.pose import ObjectPose, PoseSolver, rvec_of


class FrameSizeError(ValueError):
    """Frames of another size than the calibration: a set-up mistake, not a bad frame."""


@dataclass(frozen=True)
class TrackerOptions:
    method: str = "movit"  # "movit" | "prototype" (the dissertation's: defaults, ITERATIVE, one face)
    with_markers: bool = False  # add raw per-marker camera-frame poses to each record


class Tracker:
    def __init__(self, markers: MarkerSet, dictionary: str, calibration: CameraCalibration,
                 options: TrackerOptions = TrackerOptions()):
        self.markers = markers
        self.options = options
        self.calibration = calibration
        detector_options = DetectorOptions(aruco_defaults=options.method == "prototype")
        owner = markers.owner()
        self.detector = MarkerDetector(dictionary, set(owner), calibration, detector_options)
        self.solver = PoseSolver(calibration.camera_matrix, method=options.method)
        self._owner = owner  # marker id -> (object, face)

    def reset(self) -> None:
        """Forget the previous frame's poses (a new session, or a camera that was reopened)."""
        self.solver.reset()

    def process(self, frame: Frame) -> FrameRecord:
        if frame.image.shape[1::-1] != tuple(self.calibration.size):
            w, h = frame.image.shape[1], frame.image.shape[0]
            raise FrameSizeError(
                f"the camera delivers {w}x{h} frames but the calibration is for "
                f"{self.calibration.size[0]}x{self.calibration.size[1]}: set camera.mode to [{w}, {h}] "
                f"(a calibration of the same field of view is scaled to it)")
        detections = self.detector.detect(frame.image)
        by_object: dict[str, list[Detection]] = {}
        for det in detections:
            by_object.setdefault(self._owner[det.id][0].name, []).append(det)
        t = frame.t_capture_ns
        ref_model = self.markers.reference
        ref = self.solver.solve(ref_model, by_object.get(ref_model.name, []), t)
        reference = ReferenceState(True, ref.reproj_px) if ref is not None else ReferenceState(False)
        limbs = {m.name: self._state(m, by_object, ref, t) for m in self.markers.bracelets}
        singles = {m.name: self._state(m, by_object, ref, t) for m in self.markers.singles}
        return FrameRecord(
            seq=frame.seq, t_capture_ns=t, exposure_us=frame.exposure_us, gain=frame.gain,
            reference=reference, limbs=limbs, singles=singles,
            markers=self._marker_poses(detections) if self.options.with_markers else None,
            t_processed_ns=time.monotonic_ns())

    def _state(self, model: RigidModel, by_object: dict[str, list[Detection]], ref: ObjectPose | None,
               t: int) -> ObjectState:
        found = self.solver.solve(model, by_object.get(model.name, []), t)
        if found is None:
            return NOT_SEEN
        cam = tuple(float(x) for x in found.pose.t)
        if ref is None:
            # seen, but with no reference there is no position the robot can use
            return ObjectState(False, None, found.faces, found.reproj_px, cam)
        pos = tuple(float(x) for x in in_reference_frame(ref.pose, found.pose.t))
        return ObjectState(True, pos, found.faces, found.reproj_px, cam)

    def _marker_poses(self, detections: list[Detection]) -> tuple[MarkerPose, ...]:
        out = []
        for det in detections:
            _, face = self._owner[det.id]
            pose = self.solver.marker_pose(face.size, det)
            out.append(MarkerPose(det.id, tuple((float(u), float(v)) for u, v in det.image),
                                  tuple(float(x) for x in rvec_of(pose.R)), tuple(float(x) for x in pose.t)))
        return tuple(out)
