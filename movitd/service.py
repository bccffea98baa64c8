"""The live loop behind `movitd run` (commands/run.py). Camera thread -> newest frame -> Tracker -> Streamer -> sinks.

Data flows one way. The loop owns nothing but wiring and the status line; every part it calls
reports its own failures and recovers, so the only ways out are a signal, the end of a recorded
source, or a set-up that cannot work at all (exit code 2: a config mistake before anything
starts, or frames of another size than the calibration).
"""

from __future__ import annotations

import logging
import queue
import time
from dataclasses import dataclass, field

from . import calibration as calib
from .camera import make_camera
from .capture import Capture, FrameQueue
from .config import Config
from .exposure import plan_exposure
from .pipeline import FrameSizeError, Tracker
from .records import FrameRecord, Tally
from .stream import Streamer
from .vision.geometry import marker_set

log = logging.getLogger("movitd")


@dataclass
class LoopStats:
    """Counts since the last status line (the session's frame total is kept apart)."""

    tally: Tally = field(default_factory=Tally)
    process_ms_total: float = 0.0
    latency_ms_last: float = 0.0

    def add(self, record: FrameRecord, process_ms: float) -> None:
        self.tally.add(record)
        self.process_ms_total += process_ms
        self.latency_ms_last = (record.t_processed_ns - record.t_capture_ns) / 1e6

    def line(self, seconds: float) -> str:
        t = self.tally
        tracked = " ".join(f"{name}={t.percent(c):.0f}%" for name, c in t.tracked.items())
        return (f"{t.frames / max(seconds, 1e-9):.1f} fps, {self.process_ms_total / max(t.frames, 1):.1f} ms/frame, "
                f"latency {self.latency_ms_last:.1f} ms, reference {t.percent(t.reference):.0f}%, {tracked}")


def tracking_state(record: FrameRecord) -> str:
    """The STATUS a frame implies: what the robot can use from it."""
    if not record.reference.valid:
        return "no-reference"
    if not any(o.valid for o in record.limbs.values()):
        return "nothing-tracked"
    return "tracking"


class StateDebounce:
    """A tracking state must hold for `frames` frames before it is announced: no STATUS per blink."""

    def __init__(self, frames: int = 5):
        self.frames = frames
        self.announced: str | None = None
        self._candidate: str | None = None
        self._count = 0

    def update(self, state: str) -> str | None:
        """The state to announce now, or None."""
        if state == self.announced:
            self._candidate, self._count = None, 0
            return None
        if state != self._candidate:
            self._candidate, self._count = state, 0
        self._count += 1
        if self._count >= self.frames:
            self.announced, self._candidate, self._count = state, None, 0
            return state
        return None

    def reset(self) -> None:
        """The camera state took over the STATUS (lost, reopened): start afresh."""
        self.announced, self._candidate, self._count = None, None, 0


class Service:
    def __init__(self, cfg: Config, streamer: Streamer | None = None):
        self.cfg = cfg
        self.calibration = calib.for_camera(cfg.camera.calibration, cfg.camera.mode)
        self.markers = marker_set(cfg.markers)
        self.exposure = plan_exposure(cfg, self.markers)
        for warning in self.exposure.warnings:
            log.warning("exposure: %s", warning)
        self.tracker = Tracker(self.markers, cfg.markers.dictionary, self.calibration)
        self.streamer = streamer if streamer is not None else Streamer(cfg)
        self.queue = FrameQueue(depth=1)  # always the newest frame: latency over completeness
        self.camera = make_camera(cfg, self.calibration, self.exposure.exposure_us)
        self.camera.set_exposure(self.exposure.exposure_us, self.exposure.gain)  # the plan's gain, clipped
        self.capture = Capture(self.camera, self.queue, on_state=self._camera_state)
        self.frames = 0  # processed this session
        self.interval = LoopStats()  # since the last status line
        self._stopping = False  # a plain flag: set from signal handlers, which must take no lock
        self._tracking = StateDebounce()
        self._camera_events: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()

    def _camera_state(self, state: str, detail: str) -> None:
        # called from the capture thread: only record it, the loop reports it
        self._camera_events.put((state, detail))

    def stop(self) -> None:
        """Ask the loop to finish (safe from a signal handler; the loop looks at least every 0.1 s)."""
        self._stopping = True

    def run(self, max_frames: int | None = None) -> int:
        """Track until stopped; returns the process exit code."""
        log.info("movitd starting: camera %s, exposure %d us (budget %.0f us), gain %.2f, %d outputs",
                 self.camera.description, self.exposure.exposure_us, self.exposure.budget_us,
                 self.exposure.gain, len(self.cfg.outputs))
        self.streamer.start()
        self.capture.start()
        exit_code = 0
        last_status = time.monotonic()
        try:
            while not self._stopping:
                self._report_camera_events()
                frame = self.queue.get(timeout=0.1)
                if frame is not None:
                    try:
                        t0 = time.perf_counter()
                        record = self.tracker.process(frame)
                        self.frames += 1
                        self.interval.add(record, (time.perf_counter() - t0) * 1e3)
                        self.streamer.frame(record)
                        announce = self._tracking.update(tracking_state(record))
                        if announce is not None:
                            self.streamer.status(announce, "")
                    except FrameSizeError as e:
                        log.error("%s", e)
                        self.streamer.status("bad-frame-size", str(e))
                        exit_code = 2
                        break
                    except Exception:  # one bad frame must not end a therapy session
                        log.exception("frame %d could not be processed", frame.seq)
                    finally:
                        frame.release()
                    if max_frames is not None and self.frames >= max_frames:
                        break
                elif not self.capture.running:
                    break  # the recording ended (or the camera thread stopped)
                self.streamer.tick()
                now = time.monotonic()
                if now - last_status >= self.cfg.status.interval_s:
                    self._status_line(now, last_status)
                    last_status = now
        finally:
            self.capture.stop()
            self._report_camera_events()
            self.streamer.close()
            log.info("movitd stopped after %d frames", self.frames)
        return exit_code

    def _report_camera_events(self) -> None:
        while not self._camera_events.empty():
            state, detail = self._camera_events.get()
            if state == "streaming":
                # frames again: the tracker's memory of the last poses is stale, and the next
                # frames decide between tracking / no-reference / nothing-tracked
                self.tracker.reset()
                self._tracking.reset()
                continue
            self._tracking.reset()
            self.streamer.status({"failed": "camera-lost", "ended": "source-ended",
                                  "stopped": "stopped"}.get(state, state), detail)

    def _status_line(self, now: float, since: float) -> None:
        log.info("%s, dropped %d, camera %s", self.interval.line(now - since), self.queue.dropped,
                 self.capture.stats.state)
        self.interval = LoopStats()
