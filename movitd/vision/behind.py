"""The acquisition's sweep on a thread of its own: the tracking loop never waits for it.

While a limb stays hidden inside the view (under the body, behind the other limb) the sweep over
the frame's tiles is most of a frame's cost: ArUco over a tile, every frame, for as long as the
limb stays away. Here it runs beside the tracking loop instead, over a copy of the newest frame's
tiles (the frame's own buffer goes back to the camera once the frame is processed), with its own
ArUco detector. OpenCV releases the GIL inside detectMarkers, so on the Pi 3 it has a core of its
own. What it finds is only where to look: the tracking loop looks there again in its current frame,
in a small window (vision/search.py), so every position still comes from the frame it is reported
for. The thread ends after IDLE_EXIT_S without work and starts again on the next job: a session
whose limbs are all tracked runs none, and a tracker that is dropped leaves no thread behind.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from .detect import MarkerDetector

IDLE_EXIT_S = 1.0


class BehindSearch:
    """ArUco over a job's crops on a worker thread; finds are taken by the tracking thread."""

    def __init__(self, detector: MarkerDetector, find):
        self._detector = detector.for_thread()
        self._find = find  # the acquisition's step (search.boxed_quads): quads in frame pixels, ids
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._job: tuple | None = None
        self._busy = False
        self._thread: threading.Thread | None = None
        self._frame: np.ndarray | None = None  # the sweeps' copy of the frame, kept from one to the next
        self._finds: list[tuple[np.ndarray, list[int]]] = []
        self._done: list[tuple[int, bool]] = []  # (decimation, found anything) of each finished job
        self.cpu_s = 0.0  # the worker's CPU time so far (the bench's)
        self.jobs = 0

    @property
    def busy(self) -> bool:
        return self._busy

    def submit(self, gray: np.ndarray, boxes: list[tuple[int, int, int, int]], d: int,
               perimeter: tuple[float, float], thresholds: str) -> bool:
        """Start a sweep over `boxes` of `gray` (copied now) unless one is under way; whether it started.

        The frame is copied once, into a buffer the sweeps reuse (none is under way while the next is
        submitted), and the crops are views of it: not a copy a tile, since the tiles (which cover the
        frame) overlap, and new memory each sweep is paged in again on the tracking thread."""
        with self._lock:
            if self._busy:
                return False
            if self._frame is None or self._frame.shape != gray.shape or self._frame.dtype != gray.dtype:
                self._frame = np.empty_like(gray)
            np.copyto(self._frame, gray)
            crops = [(x0, y0, self._frame[y0:y1, x0:x1]) for x0, y0, x1, y1 in boxes]
            self._job, self._busy = (crops, d, perimeter, thresholds), True
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="movitd-acquire", daemon=True)
                self._thread.start()
            self._wake.notify()
        return True

    def take(self) -> tuple[list[tuple[np.ndarray, list[int]]], list[tuple[int, bool]]]:
        """What the worker found since the last call (quads in frame pixels, ids), and the sweeps it finished."""
        with self._lock:
            finds, self._finds = self._finds, []
            done, self._done = self._done, []
        return finds, done

    def _run(self) -> None:
        while True:
            with self._lock:
                while self._job is None:
                    if not self._wake.wait(IDLE_EXIT_S) and self._job is None:
                        self._thread = None
                        return
                (crops, d, perimeter, thresholds), self._job = self._job, None
            t0 = time.thread_time()
            anything = False
            for x0, y0, crop in crops:
                q, ids = self._find(self._detector, crop, x0, y0, d, perimeter, thresholds)
                if ids:
                    anything = True
                    with self._lock:
                        self._finds.append((q, ids))
            with self._lock:
                self._done.append((d, anything))
                self._busy = False
                self.cpu_s += time.thread_time() - t0
                self.jobs += 1
