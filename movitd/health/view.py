"""The live camera view for setting up: a kept frame, scaled down, with what tracking found drawn on it.

Runs on the HTTP thread, never on the tracking thread, and only when someone looks: the server
renders at most `max_fps` times a second and hands every other request the cached JPEG.
What is drawn: every detected marker's outline and id (when the loop passes detections), the
reference marker's axes (when it passes the reference pose: x red, y green, z blue, one marker
size long), and each limb at its bracelet origin with its name, coloured by whether the robot
can use it. Limbs are placed from `ObjectState.cam_pos_mm` through the lens model.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import cv2
import numpy as np

from ..calibration import CameraCalibration
from ..config import Config
from ..status import LiveFrame, StatusBoard

MAX_WIDTH = 800  # px of the JPEG; the page scales it to the window
JPEG_QUALITY = 75

# BGR
_GOOD = (80, 220, 80)
_NO_REF = (0, 200, 255)
_REFERENCE = (255, 200, 0)
_OTHER = (200, 200, 200)
_AXES = ((0, 0, 255), (0, 255, 0), (255, 64, 64))
_LIMB_COLOURS = ((255, 128, 255), (255, 255, 0), (128, 255, 255), (128, 128, 255), (255, 180, 120))


class Overlay:
    """Draws one LiveFrame; knows the marker layout (which id belongs to whom) and the lens."""

    def __init__(self, cfg: Config, calibration: CameraCalibration):
        self.calibration = calibration
        self.k = np.asarray(calibration.camera_matrix, dtype=np.float64)
        self.dist = np.asarray(calibration.dist_coeffs, dtype=np.float64)
        ref = cfg.markers.reference
        self.reference_ids = set(getattr(ref, "marker_ids", (ref.id,)))
        self.axis_mm = float(ref.size_mm)
        self.owner: dict[int, str] = {}
        names = list(cfg.markers.bracelets) + list(cfg.markers.singles)
        self.colour = {name: _LIMB_COLOURS[i % len(_LIMB_COLOURS)] for i, name in enumerate(names)}
        for name, br in cfg.markers.bracelets.items():
            self.owner.update({i: name for i in br.ids})
        for name, single in cfg.markers.singles.items():
            self.owner[single.id] = name

    def _project(self, points_mm: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, scale: float) -> np.ndarray:
        px, _ = cv2.projectPoints(points_mm.reshape(-1, 1, 3), rvec, tvec, self.k, self.dist)
        return px.reshape(-1, 2) * scale

    def draw(self, live: LiveFrame) -> np.ndarray:
        """A BGR image at most MAX_WIDTH wide with the overlay."""
        gray = live.image
        h, w = gray.shape[:2]
        scale = min(1.0, MAX_WIDTH / w)
        small = cv2.resize(gray, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA) \
            if scale < 1.0 else gray
        img = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR) if small.ndim == 2 else small.copy()
        font, lw = cv2.FONT_HERSHEY_SIMPLEX, 1
        for det in live.detections or ():
            corners = np.asarray(det.image, dtype=np.float64).reshape(4, 2) * scale
            colour = _REFERENCE if det.id in self.reference_ids else self.colour.get(self.owner.get(det.id), _OTHER)
            cv2.polylines(img, [np.round(corners).astype(np.int32)], True, colour, lw + 1, cv2.LINE_AA)
            cv2.circle(img, tuple(int(round(c)) for c in corners[0]), 3, colour, -1, cv2.LINE_AA)  # corner 0
            c = corners.mean(axis=0)
            cv2.putText(img, str(det.id), (int(c[0]) - 6, int(c[1]) + 5), font, 0.45, colour, lw, cv2.LINE_AA)
        pose = live.reference_pose
        if pose is not None:
            rvec = cv2.Rodrigues(np.asarray(pose.R, dtype=np.float64))[0]
            tvec = np.asarray(pose.t, dtype=np.float64).reshape(3, 1)
            if tvec[2, 0] > 0:
                L = self.axis_mm
                pts = self._project(np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]], dtype=np.float64),
                                    rvec, tvec, scale)
                o = tuple(int(round(v)) for v in pts[0])
                for axis, colour, label in zip(pts[1:], _AXES, "xyz"):
                    end = tuple(int(round(v)) for v in axis)
                    cv2.arrowedLine(img, o, end, colour, 2, cv2.LINE_AA, tipLength=0.15)
                    cv2.putText(img, label, end, font, 0.5, colour, lw, cv2.LINE_AA)
        record = live.record
        zero = np.zeros((3, 1))
        legend = [(f"frame {record.seq}  exp {record.exposure_us} us  gain {record.gain:.2f}  "
                   f"ref {'ok' if record.reference.valid else 'NOT SEEN'}",
                   _GOOD if record.reference.valid else _NO_REF)]
        labels = []  # drawn after the legend, clear of it: the numbers box must not hide a limb's name
        for objects in (record.limbs, record.singles):
            for name, o in objects.items():
                if o.cam_pos_mm is not None and o.cam_pos_mm[2] > 0:
                    colour = _GOOD if o.valid else _NO_REF
                    p = self._project(np.asarray(o.cam_pos_mm, dtype=np.float64), zero, zero, scale)[0]
                    at = (int(round(p[0])), int(round(p[1])))
                    cv2.drawMarker(img, at, colour, cv2.MARKER_CROSS, 14, 2, cv2.LINE_AA)
                    labels.append((name, at, colour))
                if o.valid and o.pos_mm is not None:
                    x, y, z = o.pos_mm
                    legend.append((f"{name}: {x:.0f} {y:.0f} {z:.0f} mm", _GOOD))
                elif o.cam_pos_mm is not None:
                    legend.append((f"{name}: seen, no reference", _NO_REF))
                else:
                    legend.append((f"{name}: not seen", _OTHER))
        y = 18
        legend_w = 0
        for text, colour in legend:
            legend_w = max(legend_w, _label(img, text, (8, y), colour))
            y += 18
        legend_box = (0, 0, 8 + legend_w + 4, y - 18 + 8)
        for name, at, colour in labels:
            (tw, th), _ = cv2.getTextSize(name, font, 0.5, 1)
            _label(img, name, place_label(at, (tw, th), legend_box, img.shape[1::-1]), colour)
        return img


def place_label(at: tuple[int, int], size: tuple[int, int], avoid: tuple[int, int, int, int],
                frame: tuple[int, int]) -> tuple[int, int]:
    """Where a marker's name goes: right of its cross (left at the frame's right edge), moved below
    `avoid` (x0, y0, x1, y1: the numbers box) when it would fall on it."""
    tw, th = size
    x = at[0] + 8 if at[0] + 8 + tw < frame[0] else at[0] - 8 - tw  # keep it in the picture
    y = at[1] - 8
    x0, y0, x1, y1 = avoid
    if x - 2 < x1 and x + tw + 2 > x0 and y - th - 3 < y1 and y + 3 > y0:
        y = y1 + th + 4
    return x, y


def _label(img: np.ndarray, text: str, at: tuple[int, int], colour: tuple[int, int, int]) -> int:
    """Text on a dark box, readable on any floor (an outline drawn thicker would be wider: Hershey
    glyphs advance with the thickness). Returns the text's width."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (w, h), base = cv2.getTextSize(text, font, 0.5, 1)
    x, y = at
    cv2.rectangle(img, (x - 2, y - h - 3), (x + w + 2, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, (x, y), font, 0.5, colour, 1, cv2.LINE_AA)
    return w


class LiveView:
    """The JPEG the page shows: rendered from the board's newest kept frame, at most `max_fps` a second."""

    def __init__(self, board: StatusBoard, max_fps: float = 4.0, clock: Callable[[], float] = time.monotonic):
        self.board = board
        self.overlay = Overlay(board.cfg, board.calibration)
        self.min_period_s = 1.0 / max_fps
        self.clock = clock
        self._lock = threading.Lock()
        self._jpeg: bytes | None = None
        self._version = -1
        self._rendered_t = -1e9
        self.renders = 0
        self.render_ms_last: float | None = None
        self.render_cpu_s = 0.0  # this thread's CPU in OpenCV drawing and encoding, the lock released

    def jpeg(self) -> bytes | None:
        """The newest view as JPEG bytes, or None before the first frame."""
        with self._lock:
            now = self.clock()
            if self._jpeg is not None and now - self._rendered_t < self.min_period_s:
                return self._jpeg
            live = self.board.live_view()
            if live is None or live.version == self._version:
                return self._jpeg
            t0, c0 = time.perf_counter(), time.thread_time()
            ok, buf = cv2.imencode(".jpg", self.overlay.draw(live), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            self.render_ms_last = (time.perf_counter() - t0) * 1e3
            self.render_cpu_s += time.thread_time() - c0
            if ok:
                self._jpeg, self._version, self._rendered_t = buf.tobytes(), live.version, now
                self.renders += 1
            return self._jpeg
