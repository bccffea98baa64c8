"""The camera's own thread: read frames as the sensor delivers them, hand over only the newest.

Tracking must never fall behind the sensor: the hand-over queue is bounded and drops the *oldest*
frame (giving its buffer back to the camera). A camera that fails is closed, reported and
reopened with exponential back-off; the tracking loop just sees no frames meanwhile.
"""

from __future__ import annotations

import collections
import logging
import threading
from dataclasses import dataclass
from typing import Callable

from .backoff import Backoff
from .camera.base import Camera, CameraError, EndOfStream, Frame

log = logging.getLogger(__name__)


class FrameQueue:
    """A bounded queue of frames that drops (and releases) the oldest when full."""

    def __init__(self, depth: int = 2):
        self._frames: collections.deque[Frame] = collections.deque()
        self._depth = depth
        self._cond = threading.Condition()
        self.dropped = 0
        self.closed = False

    def put(self, frame: Frame) -> None:
        with self._cond:
            while len(self._frames) >= self._depth:
                self._frames.popleft().release()
                self.dropped += 1
            self._frames.append(frame)
            self._cond.notify()

    def clear(self) -> None:
        """Give back every queued frame (their camera is about to close)."""
        with self._cond:
            while self._frames:
                self._frames.popleft().release()

    def get(self, timeout: float) -> Frame | None:
        """The oldest queued frame, or None after `timeout` s (or when closed and empty)."""
        with self._cond:
            if not self._frames and not self.closed:
                self._cond.wait(timeout)
            if not self._frames:
                return None
            frame = self._frames.popleft()
            self._cond.notify_all()  # wait_empty() may be waiting for this
            return frame

    def wait_empty(self, timeout: float) -> bool:
        """Block until the consumer has taken every queued frame (or `timeout` s); True if it has."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._frames or self.closed, timeout)

    def close(self) -> None:
        with self._cond:
            self.closed = True
            while self._frames:
                self._frames.popleft().release()
            self._cond.notify_all()


@dataclass
class CaptureStats:
    frames: int = 0
    failures: int = 0
    reopens: int = 0
    last_error: str = ""
    state: str = "starting"  # starting | streaming | failed | ended | stopped


class Capture:
    """Runs `camera` in a thread until stopped or the source ends."""

    def __init__(self, camera: Camera, queue: FrameQueue,
                 on_state: Callable[[str, str], None] = lambda state, detail: None,
                 backoff_s: tuple[float, float] = (0.5, 10.0)):
        self.camera = camera
        self.queue = queue
        self.stats = CaptureStats()
        self._on_state = on_state
        self._backoff = Backoff(*backoff_s)
        self._stop = threading.Event()
        self.drain_timeout_s = 2.0  # at the end of a recording, how long the last frames wait for the tracker
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        self._stop.set()
        self._thread.join(timeout)
        self.queue.close()

    def join(self, timeout: float) -> bool:
        """After stop(): wait up to `timeout` more for the thread to end (a read held by a stall); True once it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _set_state(self, state: str, detail: str = "") -> None:
        if state != self.stats.state:
            self.stats.state = state
            self._on_state(state, detail)

    def _run(self) -> None:
        next_seq = 0
        ended = False
        while not self._stop.is_set():
            try:
                self.camera.open()
                log.info("camera open: %s", self.camera.description)
                self._set_state("streaming", self.camera.description)
                self._backoff.reset()
                offset = None  # frame numbers go on across reopens: one session, one sequence
                while not self._stop.is_set():
                    frame = self.camera.read()
                    if offset is None:
                        # a camera that numbers from 0 again after a reopen is moved on to the next number;
                        # one that goes on with its own numbers (a recording resumed) keeps them, gaps and all
                        offset = next_seq - frame.seq if frame.seq < next_seq else 0
                    frame.seq += offset
                    next_seq = frame.seq + 1
                    self.stats.frames += 1
                    self.queue.put(frame)
            except EndOfStream:
                ended = True
                break
            except Exception as e:  # CameraError, OSError, or a driver's own: all mean "reopen"
                if not isinstance(e, (CameraError, OSError)):
                    log.exception("unexpected camera error")
                self.stats.failures += 1
                self.stats.last_error = str(e)
                log.error("camera failed: %s; reopening in %.1f s", e, self._backoff.delay_s)
                self._set_state("failed", str(e))
            finally:
                # queued frames may be views into buffers the camera takes back: at the end of a
                # recording let the tracker have them first, after a failure they are stale anyway
                if not (ended and self.queue.wait_empty(self.drain_timeout_s)):
                    self.queue.clear()
                self._close_quietly()
            if self._stop.wait(self._backoff.next()):
                break
            self.stats.reopens += 1
        if ended:
            self._set_state("ended", "end of recording")
        else:
            self._set_state("stopped")
        self.queue.close()

    def _close_quietly(self) -> None:
        try:
            self.camera.close()
        except Exception as e:  # a half-dead camera may fail to close; it must not stop the retry
            log.warning("camera close failed: %s", e)

