"""The StatusBoard: what the live loop knows about itself, for the health endpoint (movitd/health/).

The tracking thread writes (`on_frame` once per frame, `on_dropped`; the capture thread `on_camera`),
the HTTP thread reads (`summary`, `health`, `live_view`). Writing must cost the loop next to nothing, so
`on_frame` only stores a handful of numbers into preallocated rings (no lock, no allocation
beyond the ints and floats themselves) and, a few times a second, copies the frame's pixels
into a spare buffer: the camera wants its buffer back when the loop releases the frame, and the
JPEG encoding and overlay drawing happen later on the reader's side. Readers tolerate a ring
being written while they read it (under the GIL every slot holds an old or a new value, both
valid); only the image hand-over takes a lock, for a pointer swap.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from . import __version__
from .calibration import CameraCalibration
from .camera.base import Frame
from .config import Config
from .protocol import config_digest
from .records import FrameRecord
from .stream import digest_source

WINDOW_S = 10.0  # tracked % is over this window
FPS_WINDOW_S = 2.0  # achieved frame rate is over this window
VIEW_PERIOD_S = 0.25  # at most this often a frame's pixels are kept for the live view
MAX_RING = 4096  # frames kept (10 s at up to ~400 fps)


@dataclass(frozen=True)
class LiveFrame:
    """The newest kept frame for the live view: pixels owned by the board, plus what was found in it.

    `detections` and `reference_pose` are whatever the loop passes (Tracker objects, never copied):
    anything with `.id` and `.image` (4x2 corners) and anything with `.R`, `.t`."""

    image: np.ndarray
    record: FrameRecord
    version: int
    t: float  # time.monotonic() when kept
    detections: Sequence[Any] | None = None
    reference_pose: Any | None = None


class _ImageSlots:
    """Triple buffer: the writer fills `spare` and swaps it with `latest`; the reader swaps `latest`
    with `reading`. Neither ever waits on the other's copy, and no buffer is allocated per frame."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._buffers: list[np.ndarray | None] = [None, None, None]  # latest, spare, reading
        self._latest: LiveFrame | None = None  # metadata of buffers[0]
        self._reading: LiveFrame | None = None  # what the reader holds (buffers[2])
        self._fresh = False

    def put(self, image: np.ndarray, make: Callable[[np.ndarray], LiveFrame]) -> None:
        spare = self._buffers[1]
        if spare is None or spare.shape != image.shape or spare.dtype != image.dtype:
            spare = np.empty(image.shape, image.dtype)  # first frame, or the camera mode changed
        np.copyto(spare, image)
        meta = make(spare)
        with self._lock:
            self._buffers[0], self._buffers[1] = spare, self._buffers[0]
            self._latest, self._fresh = meta, True

    def get(self) -> LiveFrame | None:
        """The newest kept frame; its pixels stay untouched until the next `get`."""
        with self._lock:
            if self._fresh:
                self._buffers[0], self._buffers[2] = self._buffers[2], self._buffers[0]
                self._reading, self._latest, self._fresh = self._latest, None, False
            return self._reading


class StatusBoard:
    def __init__(self, cfg: Config, calibration: CameraCalibration, clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg
        self.calibration = calibration
        self.clock = clock
        self.t_start = clock()
        self.version = __version__
        self.config_digest = config_digest(digest_source(cfg.markers))  # the markers' digest, the one HELLO carries
        # every key of the running config (camera, exposure, gain, outputs, ...): changes with any edit that took
        self.running_config = config_digest({k: v for k, v in dataclasses.asdict(cfg).items() if k != "source"})
        self.limbs = tuple(cfg.markers.bracelets)
        self.singles = tuple(cfg.markers.singles)
        self.objects = self.limbs + self.singles  # bit k+1 of a frame's mask
        n = int(min(MAX_RING, max(64, cfg.camera.fps * WINDOW_S * 1.5)))
        self._n = n
        self._t = [0.0] * n  # when each frame was handed to on_frame
        self._mask = [0] * n  # bit 0: reference valid; bit k+1: objects[k] valid
        self._ms = [0.0] * n  # processing ms
        self.frames = 0
        self.last_frame_t: float | None = None
        self.last_reference_t: float | None = None
        self.last_seen_t: dict[str, float | None] = {name: None for name in self.objects}
        self.last_record: FrameRecord | None = None
        self.exposure_us: int | None = None
        self.gain: float | None = None
        self.latency_ms: float | None = None
        self.camera_state = "starting"
        self.camera_detail = ""
        self.camera_since = self.t_start
        self.dropped = 0  # frames the hand-over queue dropped (the loop was busy)
        self.skipped = 0  # gaps in frame numbers: frames that never reached tracking (the dropped among them)
        self.rejected = 0  # frames tracking dropped: the compiled kernel refused one of their inputs (FrameRecord.rejected)
        self._last_seq: int | None = None
        self._last_view_t = -1e9
        self._view_version = 0
        self._slots = _ImageSlots()
        self.outputs: list[tuple[str, Any]] = []  # (name, sinks.base.Delivery) health requires
        self.reload: dict | None = None  # the last SIGHUP: accepted or refused, when, why

    def watch_outputs(self, outputs: list[tuple[str, Any]]) -> None:
        """The outputs that must deliver for "healthy" (Streamer.deliveries)."""
        self.outputs = list(outputs)

    def on_reload(self, accepted: bool, detail: str) -> None:
        """A SIGHUP's outcome, for `movitd status`: a refused config must not pass unseen."""
        self.reload = {"accepted": accepted, "detail": detail, "t": self.clock(), "wall": time.time()}

    # --- the tracking thread's calls ---

    def on_frame(self, frame: Frame, record: FrameRecord, process_ms: float,
                 detections: Sequence[Any] | None = None, reference_pose: Any | None = None) -> None:
        """One processed frame; call before `frame.release()`. O(1): a few stores, a pixel copy ≤ 4 Hz."""
        now = self.clock()
        i = self.frames % self._n
        mask = 1 if record.reference.valid else 0
        bit = 2
        for objects in (record.limbs, record.singles):
            for name, o in objects.items():
                if o.valid:
                    mask |= bit
                    self.last_seen_t[name] = now
                bit <<= 1
        self._t[i], self._mask[i], self._ms[i] = now, mask, process_ms
        if mask & 1:
            self.last_reference_t = now
        if self._last_seq is not None and record.seq > self._last_seq + 1:
            self.skipped += record.seq - self._last_seq - 1
        self._last_seq = record.seq
        self.rejected += record.rejected
        self.exposure_us, self.gain = frame.exposure_us, frame.gain
        if record.t_processed_ns:
            self.latency_ms = (record.t_processed_ns - record.t_capture_ns) / 1e6
        self.last_record = record
        self.last_frame_t = now
        self.frames += 1
        if now - self._last_view_t >= VIEW_PERIOD_S and frame.image is not None:
            self._last_view_t = now
            self._view_version += 1
            version = self._view_version
            self._slots.put(frame.image, lambda image: LiveFrame(image, record, version, now, detections,
                                                                 reference_pose))

    def on_camera(self, state: str, detail: str = "") -> None:
        """A camera event: streaming / failed / ended / stopped."""
        self.camera_state, self.camera_detail, self.camera_since = state, detail, self.clock()

    def on_dropped(self, total_dropped: int) -> None:
        """The hand-over queue's running total of frames it dropped."""
        self.dropped = int(total_dropped)

    # --- the readers' side ---

    def live_view(self) -> LiveFrame | None:
        """The newest frame kept for the live view (pixels owned by the board until the next call)."""
        return self._slots.get()

    def _window(self, now: float, seconds: float) -> tuple[list[float], list[int], list[float]]:
        """Times, masks and processing ms of the frames of the last `seconds`, oldest first."""
        frames, n = self.frames, self._n
        count = min(frames, n)
        t, mask, ms = list(self._t), list(self._mask), list(self._ms)  # one consistent-enough copy each
        start = now - seconds
        out_t: list[float] = []
        out_m: list[int] = []
        out_ms: list[float] = []
        for k in range(frames - count, frames):
            i = k % n
            if t[i] >= start:
                out_t.append(t[i])
                out_m.append(mask[i])
                out_ms.append(ms[i])
        return out_t, out_m, out_ms

    def health(self) -> tuple[bool, str]:
        """(healthy, reason): every required output delivers, frames flow, the reference was seen recently."""
        problems = self.output_problems()
        camera = self._camera_problem()
        if camera:
            problems.append(camera)
        return (False, "; ".join(problems)) if problems else (True, "ok")

    def output_problems(self, now: float | None = None) -> list[str]:
        """One line per required output that delivered nothing for health.output_timeout_s: which, since when, why."""
        now = self.clock() if now is None else now
        out = []
        for name, delivery in self.outputs:
            p = delivery.problem(self.cfg.health.output_timeout_s, now)
            if p is not None:
                since, why = p
                wall = time.strftime("%H:%M:%S", time.localtime(time.time() - (now - since)))
                what = "since start" if delivery.last_ok is None else f"since {wall}"
                out.append(f"output {name} delivered nothing {what} ({now - since:.1f} s): {why}")
        return out

    def _camera_problem(self) -> str:
        now = self.clock()
        if self.camera_state in ("failed", "ended", "stopped"):
            detail = f": {self.camera_detail}" if self.camera_detail else ""
            return f"camera {self.camera_state}{detail}"
        if self.last_frame_t is None:
            return f"no frame yet (camera {self.camera_state}, {now - self.t_start:.1f} s since start)"
        stale = now - self.last_frame_t
        if stale > self.cfg.camera.timeout_s:
            return f"no frame for {stale:.1f} s (camera {self.camera_state})"
        limit = self.cfg.health.reference_timeout_s
        if self.last_reference_t is None:
            return "reference marker not seen since start"
        ref_age = now - self.last_reference_t
        if ref_age > limit:
            return f"reference marker not seen for {ref_age:.1f} s (limit {limit:g} s)"
        return ""

    def outputs_summary(self, now: float) -> dict[str, dict]:
        """Per required output: delivering or not, for how long, why (the /status document's `outputs`)."""
        out = {}
        for name, d in self.outputs:
            p = d.problem(self.cfg.health.output_timeout_s, now)
            out[name] = {"required": True, "delivering": p is None,
                         "last_delivered_s": None if d.last_ok is None else round(now - d.last_ok, 3),
                         "since_s": None if p is None else round(now - p[0], 1),
                         "reason": "" if p is None else p[1]}
        return out

    def summary(self, streamer_stats: dict | None = None) -> dict:
        """The /status document (JSON-able)."""
        now = self.clock()
        t, masks, ms = self._window(now, WINDOW_S)
        n = len(masks)
        recent = [x for x in t if x >= now - FPS_WINDOW_S]
        fps = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) >= 2 and recent[-1] > recent[0] else 0.0

        def pct(bit: int) -> float | None:
            return round(100.0 * sum(1 for m in masks if m & bit) / n, 1) if n else None

        def age(t_seen: float | None) -> float | None:
            return None if t_seen is None else round(now - t_seen, 3)

        record = self.last_record
        objects: dict[str, dict] = {}
        for k, name in enumerate(self.objects):
            o = None if record is None else (record.limbs.get(name) or record.singles.get(name))
            objects[name] = {"valid": bool(o is not None and o.valid), "tracked_pct": pct(2 << k),
                             "last_seen_s": age(self.last_seen_t[name])}
        ref = record.reference if record is not None else None
        ok, reason = self.health()
        ms_sorted = sorted(ms)
        w, h = self.cfg.camera.mode
        return {
            "state": self._state(ok, record),
            "healthy": ok, "reason": reason,
            "uptime_s": round(now - self.t_start, 1),
            "version": self.version,
            "config_digest": self.config_digest,
            "running_config": self.running_config,
            "config_file": None if self.cfg.source is None else str(self.cfg.source),
            "frames": self.frames,
            "window_s": WINDOW_S,
            "frames_in_window": n,
            "camera": {
                "backend": self.cfg.camera.backend, "state": self.camera_state, "detail": self.camera_detail,
                "mode": [w, h], "fps": round(fps, 2), "fps_configured": self.cfg.camera.fps,
                "calibration": str(self.calibration.source),
                "exposure_us": self.exposure_us, "gain": None if self.gain is None else round(self.gain, 3),
                "dropped_frames": self.dropped, "skipped_frames": self.skipped, "rejected_frames": self.rejected,
                "last_frame_s": age(self.last_frame_t),
            },
            "reference": {
                "valid": bool(ref is not None and ref.valid), "held": bool(ref is not None and ref.held),
                "age_ms": None if ref is None else ref.age_ms,
                "reproj_px": None if ref is None or ref.reproj_px is None else round(ref.reproj_px, 3),
                "tracked_pct": pct(1), "last_seen_s": age(self.last_reference_t),
            },
            "limbs": {name: objects[name] for name in self.limbs},
            "singles": {name: objects[name] for name in self.singles},
            "processing_ms": {"p50": _quantile(ms_sorted, 0.5), "p95": _quantile(ms_sorted, 0.95),
                              "max": round(ms_sorted[-1], 2) if ms_sorted else None},
            "latency_ms": None if self.latency_ms is None else round(self.latency_ms, 2),
            "sinks": sink_counters(streamer_stats),
            "outputs": self.outputs_summary(now),
            "reload": None if self.reload is None else {
                "accepted": self.reload["accepted"], "detail": self.reload["detail"],
                "ago_s": round(now - self.reload["t"], 1),
                "at": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.reload["wall"]))},
            "streamer": None if streamer_stats is None else
            {k: v for k, v in streamer_stats.items() if k != "sinks"},
        }

    def _state(self, ok: bool, record: FrameRecord | None) -> str:
        """One word for a person: camera trouble first, then what the last frames say."""
        if self.camera_state in ("failed", "ended", "stopped"):
            return f"camera-{self.camera_state}"
        if self.output_problems():
            return "degraded"
        if record is None:
            return "starting"
        if not ok:
            return "stalled" if self.last_frame_t is not None and \
                self.clock() - self.last_frame_t > self.cfg.camera.timeout_s else "no-reference"
        if not any(o.valid for o in record.limbs.values()):
            return "nothing-tracked"
        return "tracking"


def _quantile(sorted_values: list[float], q: float) -> float | None:
    """Nearest-rank quantile; None for no data."""
    if not sorted_values:
        return None
    k = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return round(sorted_values[k], 2)


# sink counters differ by kind; these are the keys that mean "sent", "failed", "dropped" in each
_SENT = ("sent", "written")
_FAILED = ("errors", "write_timeouts", "unreachable", "refused")
# a file sink's "lost" is its errors plus its not_ready, both summed already: not counted again
_DROPPED = ("dropped_queue", "dropped_disconnected", "dropped_no_hello", "would_block", "not_ready")


def sink_counters(streamer_stats: dict | None) -> dict[str, dict]:
    """Per sink: sent / failed / dropped summed from the sink's own counters, which come along as `raw`."""
    out: dict[str, dict] = {}
    for name, raw in ((streamer_stats or {}).get("sinks") or {}).items():
        def total(keys: tuple[str, ...]) -> int:
            return int(sum(v for k, v in raw.items() if k in keys and isinstance(v, (int, float))
                           and not isinstance(v, bool)))
        out[name] = {"sent": total(_SENT), "failed": total(_FAILED), "dropped": total(_DROPPED), "raw": raw}
    return out
