"""Object poses from detected corners.

A flat marker (reference, single) has two plausible poses when it is small or seen head-on
(the planar ambiguity): IPPE_SQUARE gives both, and we keep the one that reprojects better,
unless the two are close in error, in which case the one nearer the previous frame's wins.
A bracelet is solved once over the corners of *all* its visible faces against its 3D model:
two faces at 72° to each other pin the pose down far better than either face alone.

All PnP runs in undistorted pixel coordinates (Detection.ideal) with the pinhole matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .detect import Detection
from .edges import FOCAL_CENTRE, compiled
from .geometry import Face, Pose, RigidModel, square_corners as _square
from .uncertainty import projection_jacobian

# the second IPPE solution must reproject this much worse before we ignore the previous frame
AMBIGUITY_RATIO = 2.0
# a face whose corners sit this far off the jointly fitted bracelet is a misdetection: drop it
FACE_OUTLIER_PX = 3.0
# one face seen more obliquely than this pins nothing down (foreshortened to < 1/3, the two IPPE
# solutions nearly alike): such a pose is not reported. With a second face in view it is fine.
MAX_SINGLE_FACE_VIEW_DEG = 70.0
# a bracelet refined from its last pose is taken as it is when no face sits further off than this
# (the full candidate search would end at the same minimum; a face past it may be a misdetection)
TRACKED_FIT_PX = 1.0
IPPE_TO_RMS = math.sqrt(2.0)  # cv2's IPPE error is the RMS per coordinate; _rms is per corner
# beyond this many seconds a previous pose says nothing about the current one
PRIOR_MAX_AGE_NS = 500_000_000


_UNSOLVED = object()  # PoseSolver._one_face, _search: no answer from the kernel, the Python path decides


@dataclass(frozen=True)
class ObjectPose:
    pose: Pose  # object -> camera
    reproj_px: float  # RMS over the corners used
    faces: tuple[int, ...]  # marker ids used
    info: np.ndarray | None = None  # JᵀJ of the fit at the pose, when it came from refine_lm (its covariance)
    corners: np.ndarray | None = None  # the object-frame corners of `faces` (4 per face), when the fit stacked them


def rvec_of(R: np.ndarray) -> np.ndarray:
    """Rodrigues vector of a rotation matrix (OpenCV's rvec)."""
    return cv2.Rodrigues(R)[0].ravel()


def rotation_of(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector."""
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]


def _residuals(obj: np.ndarray, img: np.ndarray, pose: Pose, k: np.ndarray) -> np.ndarray:
    """Pixel distance of every corner from where `pose` puts it."""
    if compiled is not None and k[0, 1] == 0.0:
        return refine_lm(obj, img, k, pose, NO_STEP)[1]  # the kernel's residuals at the pose itself (~1 us)
    proj, _ = cv2.projectPoints(obj, rvec_of(pose.R), pose.t, k, None)
    return np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)


def _rms(obj: np.ndarray, img: np.ndarray, pose: Pose, k: np.ndarray) -> float:
    r = _residuals(obj, img, pose, k)
    return math.sqrt(float(r @ r) / len(r))  # (np.mean's wrapper costs more than the arithmetic here)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation between two rotation matrices, in degrees."""
    c = (float(np.vdot(a, b)) - 1.0) / 2.0  # trace(aᵀb), without the product matrix
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


def view_angle_deg(face: Face, pose: Pose) -> float:
    """Angle between a face's outward normal and its line of sight to the camera, for an object pose."""
    normal = pose.R @ face.normal
    centre = pose.R @ face.centre + pose.t
    c = -float(normal @ centre) / math.sqrt(float(centre @ centre))  # (math: numpy's scalar calls cost more)
    return math.degrees(math.acos(min(max(c, -1.0), 1.0)))


def _disambiguate(scored: list[tuple[float, Pose]], prior: Pose | None) -> tuple[float, Pose]:
    """Best-reprojecting candidate, unless others nearly as good exist: then the one nearest the prior."""
    err0, best = scored[0]
    if prior is None or len(scored) < 2:
        return err0, best
    close = [s for s in scored if s[0] < AMBIGUITY_RATIO * max(err0, 0.05)]
    return min(close, key=lambda s: angle_deg(s[1].R, prior.R))


# LM from a seed within a pixel or two of the answer (IPPE's, or a tracked pose moved to where its
# motion model puts it) has converged after two iterations; each costs ~23 us in cv2 on one x86
# core, and OpenCV's default criteria run up to 20
NO_STEP = (cv2.TERM_CRITERIA_COUNT, 0, 0.0)  # refine_lm's residuals at the pose it is given
NEAR_SEED_LM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 2, 1e-10)
IPPE_SEED_LM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1, 1e-10)  # IPPE's pose is closer still
FULL_LM = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, float(np.finfo(np.float32).eps))


def refine_lm(obj: np.ndarray, img: np.ndarray, k: np.ndarray, pose: Pose,
              criteria: tuple = FULL_LM, info: np.ndarray | None = None,
              kc: np.ndarray | None = None) -> tuple[Pose, np.ndarray]:
    """Levenberg-Marquardt from `pose`; the refined pose and every corner's pixel distance from it.

    Where the compiled kernel is built, its Gauss-Newton does the same minimisation (the same
    optimum, tests/test_pose_tracked.py) at a tenth of the cost (5 us against 52-76 us for a
    bracelet's 8 corners: cv2's LM spends ~23 us an iteration, nearly all of it overhead).

    `info`, a (6, 6) array, receives JᵀJ at the refined pose (vision/uncertainty.py's perturbation
    model): the fit's covariance without a second Jacobian. `kc`: k.take(FOCAL_CENTRE), where the
    caller keeps it (the kernel's intrinsics)."""
    if compiled is not None and k[0, 1] == 0.0:
        R, t = np.array(pose.R, dtype=np.float64, order="C"), np.array(pose.t, dtype=np.float64).ravel()
        residuals = np.empty(len(obj))
        compiled.refine(np.ascontiguousarray(obj, np.float64), np.ascontiguousarray(img, np.float64),
                        k.take(FOCAL_CENTRE) if kc is None else kc, R, t, int(criteria[1]), residuals,
                        np.empty((6, 6)) if info is None else info)
        return Pose(R, t), residuals
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, None, rvec_of(pose.R).reshape(3, 1), pose.t.reshape(3, 1).copy(),
                                      criteria)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
    refined = Pose(rotation_of(rvec), tvec.ravel())
    if info is not None:
        j = projection_jacobian(obj, refined, k)
        info[:] = j.T @ j
    return refined, np.linalg.norm(proj.reshape(-1, 2) - img, axis=1)


def face_to_object(face: Face, marker_pose: Pose) -> Pose:
    """Marker pose in the camera -> pose of the object that carries it."""
    R = marker_pose.R @ face.rotation.T
    return Pose(R, marker_pose.t - R @ face.centre)


def ippe_candidates(size: float, ideal: np.ndarray, k: np.ndarray) -> list[tuple[float, Pose]]:
    """Both IPPE solutions for one square face (marker -> camera), best reprojection first.

    Where the kernel is built, its IPPE (cv2's formulas, 0.5 us against 24 us a call; the same
    poses and errors, tests/test_pose_tracked.py)."""
    if compiled is not None and k[0, 1] == 0.0:
        R, t, err = np.empty((1, 2, 3, 3)), np.empty((1, 2, 3)), np.empty((1, 2))
        compiled.ippe_square(np.ascontiguousarray(ideal, np.float64), k.take(FOCAL_CENTRE), float(size), R, t, err)
        cands = [(e, Pose(R[0, i], t[0, i])) for i, e in enumerate(err[0].tolist()) if math.isfinite(e)]
        if len(cands) == 2:
            return cands
    for flags in (cv2.SOLVEPNP_IPPE_SQUARE, cv2.SOLVEPNP_IPPE, cv2.SOLVEPNP_SQPNP):
        # both IPPEs return NaN on some exact squares (a noise-free square centred on the principal
        # point); SQPNP then gives the one solution
        _, rvecs, tvecs, errs = cv2.solvePnPGeneric(_square(size), ideal, k, None, flags=flags)
        cands = [(float(e), Pose(rotation_of(r), np.asarray(t, dtype=np.float64).ravel()))
                 for r, t, e in zip(rvecs, tvecs, np.asarray(errs).ravel())
                 if np.isfinite(r).all() and np.isfinite(t).all()]
        if cands:
            return sorted(cands, key=lambda c: c[0])
    return []


class PoseSolver:
    """Per-object pose estimation with a one-frame memory for disambiguation."""

    def __init__(self, camera_matrix: np.ndarray, method: str = "movit"):
        self.k = np.asarray(camera_matrix, dtype=np.float64)
        self._kc = self.k.take(FOCAL_CENTRE)  # the kernel's intrinsics
        self.method = method  # "movit" | "prototype" (SOLVEPNP_ITERATIVE, one face)
        self._prior: dict[str, tuple[Pose, int]] = {}
        # (object, face ids...) -> their object corners (4 per face), sizes, rotations, centres and normals
        self._stacked: dict[tuple, tuple[np.ndarray, ...]] = {}
        self._out = np.empty(3)  # _one_face's RMS and view angle, _search's and the face it dropped

    def reset(self) -> None:
        self._prior.clear()

    def _prior_for(self, name: str, t_ns: int) -> Pose | None:
        p = self._prior.get(name)
        if p is None or abs(t_ns - p[1]) > PRIOR_MAX_AGE_NS:
            return None
        return p[0]

    def solve(self, model: RigidModel, detections: list[Detection], t_ns: int,
              near: np.ndarray | None = None) -> ObjectPose | None:
        """The object's pose from its detected faces, or None when it cannot be trusted.

        `near`: where the object's motion model puts it now (camera frame, mm): a tracked bracelet's
        last pose is moved there before it seeds the fit."""
        if not detections:
            return None
        if self.method == "prototype":
            result = self._prototype(model, detections)
        elif len(model.faces) == 1:
            result = self._flat(model, detections[0], self._prior_for(model.name, t_ns))
        else:
            result = self._bracelet(model, detections, self._prior_for(model.name, t_ns), near)
        if result is not None:
            self._prior[model.name] = (result.pose, t_ns)
        return result

    def _ippe(self, size: float, det: Detection) -> list[tuple[float, Pose]]:
        return ippe_candidates(size, det.ideal, self.k)

    def marker_pose(self, size: float, det: Detection) -> Pose:
        """One marker's own pose, for the raw per-marker list (no disambiguation by history)."""
        return self._ippe(size, det)[0][1]

    def _flat(self, model: RigidModel, det: Detection, prior: Pose | None) -> ObjectPose | None:
        cands = self._ippe(model.faces[0].size, det)
        if not cands:
            return None
        err, best = _disambiguate(cands, prior)
        if best.t[2] <= 0 or view_angle_deg(model.faces[0], best) > MAX_SINGLE_FACE_VIEW_DEG:
            return None
        # the RMS corner *distance*, like every other fit's (cv2's IPPE error is per coordinate, √2 less)
        # No LM after IPPE here: on the real video it let a single cross to the other side of the
        # ambiguity (one more frame in which every single jumped, reference 701).
        return ObjectPose(best, IPPE_TO_RMS * err, (det.id,))

    def _bracelet(self, model: RigidModel, detections: list[Detection], prior: Pose | None,
                  near: np.ndarray | None = None) -> ObjectPose | None:
        faces = [model.face(d.id) for d in detections]
        obj = self._object_corners(model, faces)
        img = np.concatenate([d.ideal for d in detections])
        if prior is not None and len(faces) > 1:
            # tracked, and two faces settle the ambiguity: the last pose is already in the right basin,
            # so one short LM from it is the answer whenever it fits every face (no IPPE per face, no scoring)
            seed = prior if near is None else Pose(prior.R, np.asarray(near, np.float64))
            info = np.empty((6, 6))
            pose, residuals = refine_lm(obj, img, self.k, seed, NEAR_SEED_LM, info, self._kc)
            r = residuals.tolist()  # (a bracelet's 8-12 corners: plain floats cost less than numpy's calls)
            worst = ssr = 0.0
            for i in range(0, len(r), 4):
                a, b, c, d = r[i:i + 4]
                worst = max(worst, a + b + c + d)
                ssr += a * a + b * b + c * c + d * d
            if pose.t[2] > 0 and worst <= 4 * TRACKED_FIT_PX:
                return ObjectPose(pose, math.sqrt(ssr / len(r)), tuple(d.id for d in detections), info, obj)
        if compiled is not None and self.k[0, 1] == 0.0:
            # the candidate paths below, one kernel call each
            one = len(faces) == 1 and prior is not None
            solved = (self._one_face(model, faces[0], detections[0], obj, prior) if one
                      else self._search(model, faces, detections, obj, img, prior))
            if solved is not _UNSOLVED:
                return solved
        # candidates: both IPPE solutions of every face, carried to the bracelet frame, and the prior
        if len(faces) == 1:
            # one face: IPPE's own error is its fit over these very corners (per coordinate, so x sqrt 2)
            scored = [(IPPE_TO_RMS * e, face_to_object(faces[0], marker)) for e, marker in self._ippe(faces[0].size,
                                                                                                   detections[0])]
            if prior is not None:
                scored.append((_rms(obj, img, prior, self.k), prior))
            scored.sort(key=lambda s: s[0])
        else:
            cands: list[Pose] = [] if prior is None else [prior]
            for f, d in zip(faces, detections):
                cands.extend(face_to_object(f, marker) for _, marker in self._ippe(f.size, d))
            scored = sorted(((_rms(obj, img, c, self.k), c) for c in cands), key=lambda s: s[0])
        # with one face the planar ambiguity remains; with two or more the geometry settles it
        _, pose = _disambiguate(scored, prior if len(faces) == 1 else None)
        # one face: its own IPPE pose is within a fraction of a pixel; more: a seed from one face
        # may leave the others pixels off
        info = np.empty((6, 6))
        pose, residuals = refine_lm(obj, img, self.k, pose, NEAR_SEED_LM if len(faces) == 1 else FULL_LM, info, self._kc)
        used = list(range(len(faces)))
        if len(faces) > 1:
            # drop a face that disagrees with the others, then refit
            per_face = residuals.reshape(-1, 4).sum(axis=1) * 0.25
            worst = int(np.argmax(per_face))
            if per_face[worst] > FACE_OUTLIER_PX:
                used = [i for i in used if i != worst]
                obj = self._object_corners(model, [faces[i] for i in used])
                img = np.concatenate([detections[i].ideal for i in used])
                pose, residuals = refine_lm(obj, img, self.k, pose, FULL_LM, info, self._kc)
        err = math.sqrt(float(residuals @ residuals) / len(residuals))
        if pose.t[2] <= 0:
            return None
        if len(used) == 1 and view_angle_deg(faces[used[0]], pose) > MAX_SINGLE_FACE_VIEW_DEG:
            return None
        return ObjectPose(pose, err, tuple(detections[i].id for i in used), info, obj)

    def _one_face(self, model: RigidModel, face: Face, det: Detection, obj: np.ndarray,
                  prior: Pose) -> "ObjectPose | None | object":
        """The path below for one face of a tracked bracelet, in one kernel call: its IPPE poses carried
        to the bracelet and the prior scored over its corners, the disambiguation, the short LM and the
        view angle (the bracelet's solve 25 against 97 us, median on bench_speed's frames, where a bracelet
        shows one face in a third of its frames; tests/test_pose_tracked.py holds the two paths to each
        other). _UNSOLVED where IPPE gave no two finite poses: the Python path, whose cv2 fallbacks answer then."""
        _, _, rotation, centre, normal = self._stack(model, [face])
        R, t, info, out = np.empty((3, 3)), np.empty(3), np.empty((6, 6)), self._out[:2]
        if not compiled.one_face(np.ascontiguousarray(det.ideal, np.float64), self._kc, float(face.size), rotation,
                                 centre, normal, obj,
                                 np.ascontiguousarray(prior.R, np.float64), np.ascontiguousarray(prior.t, np.float64),
                                 AMBIGUITY_RATIO, int(NEAR_SEED_LM[1]), R, t, info, out):
            return _UNSOLVED
        err, view = out.tolist()
        if t[2] <= 0 or view > MAX_SINGLE_FACE_VIEW_DEG:
            return None
        return ObjectPose(Pose(R, t), err, (det.id,), info, obj)

    def _search(self, model: RigidModel, faces: list[Face], detections: list[Detection], obj: np.ndarray,
                img: np.ndarray, prior: Pose | None) -> "ObjectPose | None | object":
        """The candidate search below in one kernel call, for a bracelet whose prior did not hold or is
        gone (a wrist back in view, the frames that end its returns: the solve on one face 50 against 83
        us, on two 80 against 192, medians on bench_speed's frames): its faces' IPPE poses and the prior
        scored, the best refined, a face that disagrees dropped and the rest refined again
        (tests/test_pose_tracked.py holds the two paths to each other). _UNSOLVED where a face's IPPE
        gave no two finite poses: the Python path."""
        R, t, info, out = np.empty((3, 3)), np.empty(3), np.empty((6, 6)), self._out
        _, *faces_stacked = self._stack(model, faces)
        if not compiled.bracelet_search(np.ascontiguousarray(img, np.float64), self._kc, *faces_stacked, obj,
                                        None if prior is None else np.ascontiguousarray(prior.R, np.float64),
                                        None if prior is None else np.ascontiguousarray(prior.t, np.float64),
                                        int(NEAR_SEED_LM[1]), int(FULL_LM[1]), FACE_OUTLIER_PX, R, t, info, out):
            return _UNSOLVED
        err, view, dropped = out.tolist()
        used = [i for i in range(len(faces)) if i != int(dropped)]
        if len(used) < len(faces):
            obj = self._object_corners(model, [faces[i] for i in used])
        if t[2] <= 0 or (len(used) == 1 and view > MAX_SINGLE_FACE_VIEW_DEG):
            return None
        return ObjectPose(Pose(R, t), err, tuple(detections[i].id for i in used), info, obj)

    def _stack(self, model: RigidModel, faces: list[Face]) -> tuple[np.ndarray, ...]:
        """The faces' object-frame corners (4 per face), sizes, rotations, centres and normals, each stacked
        as the fits and the kernel read them, once per set of faces (a bracelet shows a few)."""
        key = (model.name, *(f.id for f in faces))
        arrays = self._stacked.get(key)
        if arrays is None:
            arrays = self._stacked[key] = (
                np.concatenate([f.corners for f in faces]), np.array([f.size for f in faces], np.float64),
                np.array([f.rotation for f in faces], np.float64), np.array([f.centre for f in faces], np.float64),
                np.array([f.normal for f in faces], np.float64))
            for a in arrays:
                a.flags.writeable = False  # shared by every fit of these faces
        return arrays

    def _object_corners(self, model: RigidModel, faces: list[Face]) -> np.ndarray:
        """The faces' object-frame corners stacked, 4 per face (_stack)."""
        return self._stack(model, faces)[0]

    def _prototype(self, model: RigidModel, detections: list[Detection]) -> ObjectPose | None:
        """The dissertation's method: SOLVEPNP_ITERATIVE on one marker (the largest in view)."""
        det = max(detections, key=lambda d: cv2.contourArea(d.ideal.astype(np.float32)))
        face = model.face(det.id)
        obj = _square(face.size)
        ok, rvec, tvec = cv2.solvePnP(obj, det.ideal, self.k, None, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            return None
        marker = Pose(rotation_of(rvec), tvec.ravel())
        pose = face_to_object(face, marker)
        return ObjectPose(pose, _rms(face.corners, det.ideal, pose, self.k), (det.id,))

