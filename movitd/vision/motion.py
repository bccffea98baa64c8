"""Where an object is going: a constant-velocity Kalman filter on its position in the camera frame.

The filter drives the search windows (tracking by prediction, pipeline.py) and gives each limb
its speed. A constant-velocity model has no steady-state lag under constant velocity, and at
40 fps a crawling hand (<= 304 mm/s, turning over in ~1 s) departs from constant velocity by
well under a millimetre per frame, so the prediction is good to a pixel or two. The filter is
per axis with a shared 2x2 covariance (the noise model is isotropic), in plain floats: it runs
for every object on every frame, and on the Pi a numpy call costs more than the arithmetic.

The blur limit is eq 3.8 turned round: an exposure t_exp blurs a marker moving at v by v·t_exp,
and the code stays readable while that is at most γ grid cells q, so v > γ·q / t_exp is too fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .edges import compiled

# white-noise acceleration (mm/s^2 per sqrt(Hz)): a crawling wrist reaches ~2 m/s^2
ACCEL_NOISE_MM_S2 = 3000.0
POSITION_NOISE_MM = 1.0  # a measured position's 1-sigma noise


def blur_speed_limit_mm_s(gamma: float, q_mm: float, exposure_us: float) -> float:
    """The fastest a face of grid cell q can move while the exposure blurs it by at most γ·q (eq 3.8)."""
    return gamma * q_mm / max(exposure_us * 1e-6, 1e-9)


@dataclass
class ConstantVelocity:
    """Position and velocity (mm, mm/s) of one object, updated from its measured positions."""

    accel_noise: float = ACCEL_NOISE_MM_S2
    position_noise: float = POSITION_NOISE_MM

    def __post_init__(self) -> None:
        self.t_ns: int | None = None
        self.x = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        # covariance of (position, velocity) along any one axis
        self.pxx = self.pxv = self.pvv = 0.0
        self.updates = 0

    @property
    def started(self) -> bool:
        return self.t_ns is not None

    def reset(self) -> None:
        self.__post_init__()

    def predict(self, t_ns: int) -> tuple[float, float, float]:
        """Where the object is expected at t (without changing the state)."""
        if self.t_ns is None:
            raise ValueError("the filter has no measurement yet")
        dt = (t_ns - self.t_ns) * 1e-9
        return (self.x[0] + self.v[0] * dt, self.x[1] + self.v[1] * dt, self.x[2] + self.v[2] * dt)

    @property
    def speed_mm_s(self) -> float | None:
        """Speed once two measurements have set the velocity; None before."""
        if self.updates < 2:
            return None
        return math.sqrt(self.v[0] ** 2 + self.v[1] ** 2 + self.v[2] ** 2)

    def update(self, t_ns: int, position: tuple[float, float, float] | list[float]) -> None:
        r = self.position_noise ** 2
        if self.t_ns is None:
            self.t_ns = t_ns
            self.x = [float(p) for p in position]
            self.v = [0.0, 0.0, 0.0]
            # velocity unknown: as wide as the speed budget's order of magnitude
            self.pxx, self.pxv, self.pvv = r, 0.0, 500.0 ** 2
            self.updates = 1
            return
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0.0:
            return  # the same instant again (or out of order): nothing new
        # predict: F = [[1, dt], [0, 1]], Q from white-noise acceleration
        q = self.accel_noise ** 2
        pxx = self.pxx + 2.0 * dt * self.pxv + dt * dt * self.pvv + q * dt ** 3 / 3.0
        pxv = self.pxv + dt * self.pvv + q * dt ** 2 / 2.0
        pvv = self.pvv + q * dt
        s = pxx + r
        kx, kv = pxx / s, pxv / s
        (x0, x1, x2), (v0, v1, v2) = self.x, self.v  # (three axes written out: a loop's indexing costs more here)
        p0, p1, p2 = x0 + v0 * dt, x1 + v1 * dt, x2 + v2 * dt
        i0, i1, i2 = float(position[0]) - p0, float(position[1]) - p1, float(position[2]) - p2
        self.x = [p0 + kx * i0, p1 + kx * i1, p2 + kx * i2]
        self.v = [v0 + kv * i0, v1 + kv * i1, v2 + kv * i2]
        self.pxx, self.pxv, self.pvv = (1.0 - kx) * pxx, (1.0 - kx) * pxv, pvv - kv * pxv
        self.t_ns = t_ns
        self.updates += 1


COAST_NS = 100_000_000  # an object unseen this long is left to the acquisition (a window would cover the frame)
PAD_MIN_MM = 3.0
FIRST_SPEED_MM_S = 500.0  # velocity unknown after one sighting: cover this speed
INNOVATION_MEMORY = 0.1  # weight of the newest prediction error in its running mean square
MAX_TURN_RAD = 0.35  # a rotation between sightings beyond this (20 deg) is no turn to extrapolate (a flip, a jump)


class Track:
    """One object's motion: its position filter, the last measured orientation, and how well it predicts.

    The rotation is predicted at the turn rate of the last two sightings: a bracelet turns a few
    degrees a frame, and a face seen once or turning into view is re-found from its predicted
    corners only within half a grid cell (on the bench scene, with the last rotation kept, 57 of
    98 such faces were further off and needed a window). A one-face object keeps its last rotation
    (`turns` False): its face's place does not hang on it, and on the real video the turn rate of a
    hand-held camera's jerks cost reference 601 three frames. The window's margin is
    three times the RMS prediction error seen so far (the filter's own covariance assumes the
    worst acceleration at every frame and would make windows twice as wide), growing with the
    square of the time since the last sighting.
    """

    def __init__(self, turns: bool = True) -> None:
        self.turns = turns  # predict the rotation from the turn rate (False: keep the last rotation)
        self.filter = ConstantVelocity()
        self.R = None
        self._turn = None  # body-frame turn rate (rotation vector, rad/s) from the last two sightings
        self.found_last = False
        self._msq = 0.0  # running mean square of the prediction error, mm^2
        self._dt_ns = 0  # the usual time between sightings

    def reset(self) -> None:
        self.__init__(self.turns)

    def seen(self, t_ns: int, R, t) -> None:
        f = self.filter
        t = t.tolist() if hasattr(t, "tolist") else [float(x) for x in t]  # plain floats from here on
        if f.t_ns is not None and t_ns - f.t_ns > COAST_NS:
            # back after a gap (a limb that left the view for a second): the velocity it had then says
            # nothing of now, and one update over the gap would make it up from the distance moved
            f.reset()
        if f.updates >= 2 and t_ns > f.t_ns:
            p = f.predict(t_ns)
            e2 = (t[0] - p[0]) ** 2 + (t[1] - p[1]) ** 2 + (t[2] - p[2]) ** 2
            self._msq = e2 if f.updates == 2 else (1.0 - INNOVATION_MEMORY) * self._msq + INNOVATION_MEMORY * e2
        self._turn = None
        # (a gap far shorter than the usual one, a timestamp glitch, would make any small step a fast turn)
        if (self.turns and self.R is not None and f.t_ns is not None and 0 < t_ns - f.t_ns <= COAST_NS
                and 2 * (t_ns - f.t_ns) >= self._dt_ns):
            step = _turn(self.R, R)
            if math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2) <= MAX_TURN_RAD:
                rate = 1e9 / (t_ns - f.t_ns)
                self._turn = (step[0] * rate, step[1] * rate, step[2] * rate)
        if f.t_ns is not None and t_ns > f.t_ns:
            self._dt_ns = t_ns - f.t_ns if self._dt_ns == 0 else min(self._dt_ns, t_ns - f.t_ns)
        f.update(t_ns, t)
        self.R = R
        self.found_last = True

    def missed(self) -> None:
        self.found_last = False

    def alive(self, t_ns: int) -> bool:
        return self.filter.t_ns is not None and t_ns - self.filter.t_ns <= COAST_NS

    def prediction(self, t_ns: int) -> tuple[object, tuple[float, float, float], float] | None:
        """(R, position, pad_mm): where to look for the object at t and how far around it, or None."""
        if not self.alive(t_ns):
            return None
        f = self.filter
        dt = max(t_ns - f.t_ns, 0)
        R = self.R
        if self._turn is not None and dt > 0:
            w = self._turn
            angle = math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2) * (dt * 1e-9)
            # extrapolated no further than one step may turn (a prediction 100 ms ahead, at the edge of COAST_NS)
            scale = dt * 1e-9 * (min(1.0, MAX_TURN_RAD / angle) if angle > 0 else 1.0)
            R = _turned(self.R, (w[0] * scale, w[1] * scale, w[2] * scale))
        if f.updates < 3:
            return R, f.predict(t_ns), PAD_MIN_MM + FIRST_SPEED_MM_S * dt * 1e-9
        steps = max(dt / max(self._dt_ns, 1), 1.0)
        pad = 3.0 * math.sqrt(self._msq) * steps * steps
        # never wider than the distance covered at FIRST_SPEED_MM_S: an object whose poses jump
        # (a flipped single face) would otherwise get a window as large as the frame
        return R, f.predict(t_ns), PAD_MIN_MM + min(pad, FIRST_SPEED_MM_S * dt * 1e-9)


# The turn's rotation vectors and matrices in one kernel call each where it is built, else in plain
# floats: cv2.Rodrigues costs ~6 us a call here (two a frame per bracelet), more than its arithmetic,
# and the floats with numpy's product ~10; on the Pi per-call overhead grows the most.

def _turn(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """The rotation vector of aᵀ b: the turn from orientation a to b, in a's frame."""
    if compiled is not None:
        w = np.empty(3)
        compiled.rotations(np.ascontiguousarray(a, np.float64), np.ascontiguousarray(b, np.float64), None, w, None)
        x, y, z = w.tolist()
        return x, y, z
    return _rotation_vector((a.T @ b).tolist())


def _turned(r: np.ndarray, w: tuple[float, float, float]) -> np.ndarray:
    """r exp([w]x): orientation r turned on by the rotation vector w (in r's frame)."""
    if compiled is not None:
        out = np.empty((3, 3))
        compiled.rotations(np.ascontiguousarray(r, np.float64), None, np.array(w, np.float64), None, out)
        return out
    return r @ _rotation_matrix(w)


def _rotation_vector(m: list[list[float]]) -> tuple[float, float, float]:
    """The rotation vector of a rotation matrix (nested lists), as cv2.Rodrigues gives it; a half turn
    (where the axis needs more care) comes out as a vector of length pi, which no turn rate uses."""
    c = 0.5 * (m[0][0] + m[1][1] + m[2][2] - 1.0)
    x, y, z = 0.5 * (m[2][1] - m[1][2]), 0.5 * (m[0][2] - m[2][0]), 0.5 * (m[1][0] - m[0][1])  # sin(angle) axis
    s = math.sqrt(x * x + y * y + z * z)
    angle = math.atan2(s, min(max(c, -1.0), 1.0))
    if s < 1e-12:
        return (x, y, z) if c > 0 else (math.pi, 0.0, 0.0)
    k = angle / s
    return x * k, y * k, z * k


def _rotation_matrix(w: tuple[float, float, float]) -> np.ndarray:
    """exp([w]x) (Rodrigues' formula), as cv2.Rodrigues gives it."""
    x, y, z = w
    th2 = x * x + y * y + z * z
    if th2 < 1e-24:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([[1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
                     [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
                     [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)]])
