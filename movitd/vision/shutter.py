"""Rolling shutter: every face's corners carried to the instant of the frame's middle row.

The OV5647 exposes its rows one after another (22.6 ms from the first to the last at 1296x972,
against a 25 ms frame interval), so a marker moving in the image is seen skewed: its lower corners
later than its upper ones, and a face low in the frame later than one high in it. A limb at
1.3 m/s half a metre away moves ~3 px between a face's top and bottom rows; a hand-held camera
moved the real test video's reference ~50 px a frame, and the skew then turned its fitted
orientation so far that every position moved 20-50 mm at once (reference 901, frames 27-28).

Each corner is moved back along the face's image velocity (since its last sighting, in ideal
pixels) by its row's time from the middle row's, the instant `Frame.t_capture_ns` stands for. Then
every pose of the frame, the reference's and the limbs', is of one instant and of an unskewed face.
On the real video this cut the p95 position error about a chosen reference from 10.5-17.3 mm to
7.4-12.2 mm and the mean from 4.7-6.7 to 3.3-4.9 mm, over all six references (bench/bench_accuracy.py).
What is left is the change of velocity within one frame interval, which the corner noise covers.

A face seen for the first time has no velocity yet and is taken as it is.
"""

from __future__ import annotations

import numpy as np

from .detect import Detection

MAX_GAP_NS = 100_000_000  # a velocity from sightings further apart says little about this frame's motion


class RollingShutter:
    """Corrects each frame's detections from their image motion since the last frame.

    `row_time_s`: one row's exposure to the next's (camera.row_time_s); 0 a global shutter (nothing
    to correct), None unknown: the rows are taken to read out over the frame interval, as a
    streaming sensor nearly does (a webcam, a recording of one)."""

    def __init__(self, row_time_s: float | None, rows: int, objects: dict[int, str] | None = None):
        self.row_time_s = row_time_s
        self.rows = rows
        # marker id -> the object carrying it: a face new in view moves with the object's others
        self.objects = objects or {}
        self._mid = 0.5 * (rows - 1)
        # the last two frames (oldest first): their time, and each face's raw ideal corners and image rows
        self._history: list[tuple[int, dict[int, tuple[np.ndarray, np.ndarray]]]] = []

    def reset(self) -> None:
        self._history = []

    def correct(self, detections: list[Detection], t_ns: int) -> list[Detection]:
        """`detections` with their ideal corners as at the middle row's instant (the image corners, and
        the raw ideal ones kept for the next frames' motion, as measured)."""
        chain = []  # the frames before, newest first, each within MAX_GAP_NS of the one after it
        t_next = t_ns
        for t_k, faces in reversed(self._history):
            if not 0 < t_next - t_k <= MAX_GAP_NS:
                break
            chain.append((t_k, faces))
            t_next = t_k
        self._history = [h for h in self._history[-1:] if h[0] < t_ns] + [
            (t_ns, {d.id: (d.ideal, d.image[:, 1]) for d in detections})]
        if self.row_time_s == 0.0 or not chain or not detections:
            return detections
        row_time = self.row_time_s if self.row_time_s is not None else (t_ns - chain[0][0]) * 1e-9 / self.rows
        # each corner was seen at its own row's time, in this frame and the ones before: its path through
        # those sightings (a parabola through three, a line through two: a limb swings, and its speed
        # changes by ~10 % in a frame interval) taken at the middle row's instant
        depth = [0 if d.id not in chain[0][1] else 1 if len(chain) < 2 or d.id not in chain[1][1] else 2
                 for d in detections]
        out = list(detections)
        velocity: dict[str, list[np.ndarray]] = {}  # per object, its faces' image velocities (px/s)
        for seen in (2, 1):
            group = [i for i, k in enumerate(depth) if k == seen]
            if not group:
                continue
            ids = [detections[i].id for i in group]
            now = np.array([detections[i].ideal for i in group])
            sightings = [(now, (np.array([detections[i].image[:, 1] for i in group]) - self._mid) * row_time)]
            for t_k, faces in chain[:seen]:
                sightings.append((np.array([faces[i][0] for i in ids]),
                                  (t_k - t_ns) * 1e-9 + (np.array([faces[i][1] for i in ids]) - self._mid) * row_time))
            corrected = _at_zero([p for p, _ in sightings], [t for _, t in sightings])
            (_, lag), (then, lag_then) = sightings[:2]
            v = ((now - then) / (lag - lag_then)[..., None]).mean(axis=1)
            for j, i in enumerate(group):
                d = detections[i]
                out[i] = Detection(d.id, d.image, corrected[j], d.sigma_px)
                if d.id in self.objects:
                    velocity.setdefault(self.objects[d.id], []).append(v[j])
        # a face new in view has no motion of its own yet, but it moves with the faces of its object
        # that do: left skewed beside them, it bent a bracelet's fit by the skew (3-4 px on the bench)
        for i, d in enumerate(detections):
            v_obj = velocity.get(self.objects.get(d.id, ""))
            if depth[i] == 0 and v_obj is not None:
                shift = np.mean(v_obj, axis=0) * ((d.image[:, 1] - self._mid) * row_time)[:, None]
                out[i] = Detection(d.id, d.image, d.ideal - shift, d.sigma_px)
        return out


def _at_zero(points: list[np.ndarray], times: list[np.ndarray]) -> np.ndarray:
    """Each corner's Lagrange polynomial through its sightings `points` (n, 4, 2) at `times` (n, 4),
    at time 0."""
    out = np.zeros_like(points[0])
    for a, (p, ta) in enumerate(zip(points, times)):
        w = np.ones_like(ta)
        for b, tb in enumerate(times):
            if b != a:
                w *= tb / (tb - ta)  # (0 - tb) / (ta - tb)
        out += p * w[..., None]
    return out
