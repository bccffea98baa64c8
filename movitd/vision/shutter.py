"""Rolling shutter: every face's corners carried to the instant of the frame's middle row.

The OV5647 exposes its rows one after another (22.6 ms from the first to the last at 1296x972,
against a 25 ms frame interval), so a marker moving in the image is seen skewed: its lower corners
later than its upper ones, and a face low in the frame later than one high in it. A limb at
1.3 m/s half a metre away moves ~3 px between a face's top and bottom rows; a hand-held camera
moved the real test video's reference ~50 px a frame, and the skew then turned its fitted
orientation so far that every position moved 20-50 mm at once (reference 901, frames 27-28).

Each corner was seen at its own row's time, in this frame and in the last two: its path through
those sightings (in ideal pixels; a parabola through three, a line through two) is taken at the
middle row's instant, the one `Frame.t_capture_ns` stands for. Then every pose of the frame, the
reference's and the limbs', is of one instant and of an unskewed face. On the real video this cut
the p95 position error about a chosen reference from 10.5-17.3 mm to 7.6-11.8 mm and the mean from
4.7-6.7 to 3.4-5.1 mm, over all six references (bench/bench_accuracy.py).

A face seen for the first time moves with its object's other faces, when they were seen before; one
alone is taken as it is, as is a face that barely moves (the correction would only add the earlier
sightings' noise: the parabola's weights amplify it up to ~2x for the top rows), and an id seen twice
in a frame (which of the two is which is not known).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .detect import Detection
from .edges import compiled

MAX_GAP_NS = 100_000_000  # a velocity from sightings further apart says little about this frame's motion
# a face whose correction would move no corner further than this (px) is taken as it is
NEGLIGIBLE_PX = 0.1
SKEW_MIN_PX = 0.5  # a predicted face moved less than this by the skew is looked for where it is predicted
INTERVALS = 8  # an unknown readout is the shortest of the last frame intervals (a dropped frame doubles one)


class RollingShutter:
    """Corrects each frame's detections from their image motion over the last frames.

    `row_time_s`: one row's exposure to the next's (camera.row_time_s); 0 a global shutter (nothing
    to correct), None unknown: the rows are taken to read out over the frame interval, as a
    streaming sensor nearly does (a webcam, a recording of one). `objects`: marker id -> the object
    carrying it (a face new in view moves with its object's other faces)."""

    def __init__(self, row_time_s: float | None, rows: int, objects: dict[int, str] | None = None):
        self.row_time_s = row_time_s
        self.rows = rows
        self.objects = objects or {}
        self._mid = 0.5 * (rows - 1)
        # the last two frames, oldest first: (time, marker id -> its row, raw ideal corners (m, 4, 2),
        # their image rows (m, 4)), stacked as they came
        self._history: list[tuple[int, dict[int, int], np.ndarray, np.ndarray]] = []
        self.velocity: dict[str, np.ndarray] = {}  # each object's image velocity at the last frame, px/s
        self._intervals: deque[float] = deque(maxlen=INTERVALS)  # the last frame intervals, s

    def reset(self) -> None:
        self._history = []
        self.velocity = {}
        self._intervals.clear()

    def _row_time(self) -> float:
        """The row time, or for an unknown one the shortest recent frame interval over the rows."""
        if self.row_time_s is not None:
            return self.row_time_s
        return min(self._intervals) / self.rows if self._intervals else 0.0

    def correct(self, detections: list[Detection], t_ns: int) -> list[Detection]:
        """`detections` with their ideal corners as at the middle row's instant (the image corners, and
        the raw ideal ones kept for the next frames' motion, as measured)."""
        self.velocity = {}
        if self.row_time_s == 0.0 or not detections:
            self._history = []
            return detections
        chain = []  # the frames before, newest first, each within MAX_GAP_NS of the one after it
        t_next = t_ns
        for h in reversed(self._history):
            if not 0 < t_next - h[0] <= MAX_GAP_NS:
                break
            chain.append(h)
            t_next = h[0]
        ids = [d.id for d in detections]
        now = np.array([d.ideal for d in detections])
        rows = np.array([d.image for d in detections])[:, :, 1].copy()  # (one stack, not a slice a face)
        index = {i: j for j, i in enumerate(ids)}
        if len(index) < len(ids):  # an id seen twice: neither copy is followed
            for i in {i for i in ids if ids.count(i) > 1}:
                index.pop(i)
        self._history = chain[:1] + [(t_ns, index, now, rows)]
        if not chain:
            return detections
        self._intervals.append((t_ns - chain[0][0]) * 1e-9)
        row_time = self._row_time()
        # each corner was seen at its own row's time in this frame and the ones before: its path
        # through those sightings (a parabola through three, a line through two: a limb swings, and
        # its speed changes by ~10 % in a frame interval) taken at the middle row's instant, time 0
        t1, at1, ideal1, rows1 = chain[0]
        k1 = np.array([at1.get(i, -1) if i in index else -1 for i in ids], np.int64)
        before = (k1 >= 0).tolist()  # seen in the last frame (followed)
        if not any(before):
            return detections
        if len(chain) > 1:
            t2, at2, ideal2, rows2 = chain[1]
            k2 = np.array([at2.get(i, -1) for i in ids], np.int64)
        else:
            t2, ideal2, rows2, k2 = t1, ideal1, rows1, np.full(len(ids), -1, np.int64)
        corrected, velocity, gain = np.empty_like(now), np.empty((len(ids), 2)), np.empty(len(ids))
        args = (now, rows, ideal1, rows1, k1, (t_ns - t1) * 1e-9, ideal2, rows2, k2, (t_ns - t2) * 1e-9, self._mid,
                row_time, corrected, velocity, gain)
        (compiled.deskew if compiled is not None else _deskew)(*args)
        # a face that barely moves keeps its corners (and its noise); in plain floats, a dozen faces
        vel, gains, mid = velocity.tolist(), gain.tolist(), self._mid
        flags = [b and math.hypot(v[0], v[1]) * max(max(rs) - mid, mid - min(rs)) * row_time >= NEGLIGIBLE_PX
                 for b, v, rs in zip(before, vel, rows.tolist())]
        # a corner carried forward from the sightings before carries their noise too (the weights'
        # gain: up to ~2 for the parabola's corners at the top of the frame, under 1 at its bottom)
        out = [Detection(d.id, d.image, corrected[j], None if d.sigma_px is None else d.sigma_px * gains[j])
               if flags[j] else d for j, d in enumerate(detections)]
        # each object's image velocity (its faces' mean): a face new in view moves with the object's
        # others (left skewed beside them, it bent a bracelet's fit by the skew: 3-4 px on the bench), and
        # next frame's faces predicted from its pose are seen skewed by it (skew())
        by_object: dict[str, list[int]] = {}
        for j, marker_id in enumerate(ids):
            name = self.objects.get(marker_id)
            if before[j] and name is not None:
                by_object.setdefault(name, []).append(j)
        self.velocity = {}
        for name, rows_of in by_object.items():
            vx = vy = 0.0
            for j in rows_of:
                vx += vel[j][0]
                vy += vel[j][1]
            self.velocity[name] = np.array([vx / len(rows_of), vy / len(rows_of)])
        if not all(flags) and self.velocity:
            for j, marker_id in enumerate(ids):
                v = None if before[j] or marker_id not in index else self.velocity.get(self.objects.get(marker_id, ""))
                if v is not None:
                    d = detections[j]
                    out[j] = Detection(d.id, d.image, d.ideal - v * ((rows[j] - self._mid) * row_time)[:, None], d.sigma_px)
        return out

    def skew(self, corners: np.ndarray, name: str) -> np.ndarray:
        """Corners (k, 4, 2) predicted for the middle row's instant (from an object's pose) where the
        frame will show them: moved on by the object's last image velocity for their rows' times (not
        when that is under SKEW_MIN_PX at the frame's edge: the re-find's wide pass catches far more)."""
        v = self.velocity.get(name)
        if v is None or self.row_time_s == 0.0:
            return corners
        row_time = self._row_time()
        if math.hypot(float(v[0]), float(v[1])) * self._mid * row_time < SKEW_MIN_PX:
            return corners
        return corners + v * ((corners[..., 1:2] - self._mid) * row_time)


def _deskew(now: np.ndarray, rows: np.ndarray, ideal1: np.ndarray, rows1: np.ndarray, k1: np.ndarray, dt1: float,
            ideal2: np.ndarray, rows2: np.ndarray, k2: np.ndarray, dt2: float, mid: float, row_time: float,
            out: np.ndarray, velocity: np.ndarray, gain: np.ndarray) -> None:
    """The kernel's deskew in numpy: each corner's path through its sightings (a parabola through
    three, the line through two), each at its own row's time, at the middle row's instant (time 0);
    k1, k2: each face's row in the frames dt1 and dt2 s before (-1: not seen there); `velocity` each
    face's over its last two sightings (0 for one not seen before); `gain` the weights' noise gain."""
    # a face's row in a frame before, where it is one of that frame's (the kernel's test: an earlier
    # frame with no faces, or a row past its last, is no sighting, not an IndexError)
    two = (k1 >= 0) & (k1 < len(ideal1))
    three = two & (k2 >= 0) & (k2 < len(ideal2))
    if not two.any():
        out[:] = now
        velocity[:] = 0.0
        gain[:] = 1.0
        return
    t0 = (rows - mid) * row_time
    p1, t1 = ideal1[np.where(two, k1, 0)], -dt1 + (rows1[np.where(two, k1, 0)] - mid) * row_time
    if len(ideal2):
        p2, t2 = ideal2[np.where(three, k2, 0)], -dt2 + (rows2[np.where(three, k2, 0)] - mid) * row_time
    else:  # no third sighting of any face: the parabola's terms are not used
        p2, t2 = p1, t1 - 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        w_line = t0 / (t0 - t1)
        line = now + w_line[..., None] * (p1 - now)
        w0 = t1 * t2 / ((t1 - t0) * (t2 - t0))
        w1 = t0 * t2 / ((t0 - t1) * (t2 - t1))
        w2 = t0 * t1 / ((t0 - t2) * (t1 - t2))
        parabola = w0[..., None] * now + w1[..., None] * p1 + w2[..., None] * p2
        v = ((now - p1) / (t0 - t1)[..., None]).mean(axis=1)
        squares = np.where(three[:, None], w0 * w0 + w1 * w1 + w2 * w2, np.where(two[:, None], (1.0 - w_line) ** 2 + w_line ** 2, 1.0))
    out[:] = np.where(three[:, None, None], parabola, np.where(two[:, None, None], line, now))
    velocity[:] = np.where(two[:, None], v, 0.0)
    gain[:] = np.sqrt(squares.mean(axis=1))
