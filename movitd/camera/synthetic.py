"""The simulated camera: a crawling infant rendered live, for running movitd without a Pi camera.

Behaves like the sensor it stands in for: frames at `camera.fps` (paced in real time unless
`camera.synthetic.realtime` is false), stamped mid-exposure on CLOCK_MONOTONIC, exposure and
gain clamped to what an OV5647 accepts and reported as applied. `Frame.seq` is the sensor's frame
index since open: a reader that falls behind gets the newest frame and sees the skipped ones as
a gap in seq, as on the Pi. Every frame carries the scene's true poses (`Frame.truth`, a
movitd.sim.SceneTruth) so tests and benches can score the pipeline.

Rendering a cluttered 1296x972 frame with motion blur costs about as much as tracking it, and on
a 2-core machine the two share the cores: a live-rendered demo shows rendering cost, not
tracking cost. So in real time the camera renders one motion cycle once into a frame cache bounded by
`camera.synthetic.cache_mb` (a thread renders ahead of the reader from open; a frame the reader
reaches first it renders itself) and replays it forward and back (a ping-pong loop: no jump at
the turn, only the motion reversing). The truth of a replayed frame is the truth of the scene
instant it shows. A change of exposure or gain makes the cached frames wrong: they are dropped
and the cycle is rendered again at the new setting the same way. `cache_mb: 0`,
`realtime: false` (benches, tests: every frame distinct), or a scene with events in time
(`hide_markers_s`, `scenario: reference-occluded`) renders every frame live. A camera closed and
opened again (a fault's reopen) keeps its scene and its cache, as a real sensor reopened shows the
same scene: rebuilding them cost every reopen the renderer's build (~100 MB of temporaries, whose
freed heap stayed in the process) and a refill.

The cache is a memfd mapping named `movitd-synthetic-frame-cache` (CACHE_NAME): /proc/PID/smaps shows
it by name, so a measurement of the daemon's memory can take the simulator's cache out (bench/soak.py).

Faults from outside (`camera.synthetic.faults_file`, for bench/soak.py; the Pi's camera has no
such hook): the file holds lines `stall_until T` and `gone_until T`, T in CLOCK_MONOTONIC
seconds. Until a stall's T a read waits, as a sensor that stops streaming does; until a gone's T
every open and read fails, as a camera whose cable is out. The file is read again when it changes.
"""

from __future__ import annotations

import dataclasses
import math
import mmap
import os
import threading
import time
from pathlib import Path

import numpy as np

from ..calibration import CameraCalibration
from ..config import Config
from ..exposure import limits_for
from ..heap import release_freed_memory
from ..sim.render import Renderer
from ..sim.scene import SceneTruth
from .base import CameraError, Frame


CACHE_NAME = "movitd-synthetic-frame-cache"  # smaps: /memfd:movitd-synthetic-frame-cache (deleted)


class FrameCache:
    """Rendered sensor frames of one exposure/gain setting, slot j showing scene time j / fps."""

    def __init__(self, slots: int, size: tuple[int, int]):
        self.size = size
        self.setting: tuple[int, float] | None = None
        self.generation = 0
        self._allocate(slots)

    def _allocate(self, slots: int) -> None:
        w, h = self.size
        # its own mapping, unmapped when the last view goes: the allocator's heap would keep a freed cache
        # (~20 MB at 640x480) and a reload's new one beside it; named, so smaps tells it from the daemon's
        fd = os.memfd_create(CACHE_NAME, os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, slots * h * w)
            buffer = mmap.mmap(fd, slots * h * w)
        finally:
            os.close(fd)  # the mapping keeps the memory; it goes with the mapping
        self.images = np.frombuffer(buffer, np.uint8).reshape(slots, h, w)
        self.images.fill(0)  # touched: the RSS is paid up front
        self.truths: list[SceneTruth | None] = [None] * slots

    @property
    def slots(self) -> int:
        return len(self.truths)

    @property
    def nbytes(self) -> int:
        return int(self.images.nbytes)

    @property
    def filled(self) -> int:
        return sum(t is not None for t in self.truths)

    def slot(self, index: int) -> int:
        """Sensor frame index -> slot of the ping-pong loop 0, 1, …, n−1, n−2, …, 1, 0, 1, …"""
        n = self.slots
        if n == 1:
            return 0
        j = index % (2 * n - 2)
        return j if j < n else 2 * n - 2 - j

    def invalidate(self, setting: tuple[int, float]) -> None:
        """Frames of another setting are wrong. Fresh buffers: frames already handed out stay intact."""
        self.setting = setting
        self.generation += 1
        self._allocate(self.slots)


class FaultsFile:
    """Deadlines written by a fault injector: `stall_until T`, `gone_until T` (CLOCK_MONOTONIC s)."""

    def __init__(self, path: Path):
        self.path = path
        self._stamp: tuple[int, int] | None = None
        self.deadlines: dict[str, float] = {}

    def until(self, kind: str) -> float:
        """The deadline of `kind` as last written, 0 when none (one stat per call: read on change only)."""
        try:
            st = os.stat(self.path)
        except OSError:
            self._stamp, self.deadlines = None, {}
            return 0.0
        if (st.st_mtime_ns, st.st_size) != self._stamp:
            self._stamp = (st.st_mtime_ns, st.st_size)
            try:
                lines = self.path.read_text().split("\n")
                self.deadlines = {k: float(v) for k, v in (line.split() for line in lines if line.strip())}
            except (OSError, ValueError):  # a file half written: the next call reads it again
                self._stamp = None
        return self.deadlines.get(kind, 0.0)


class SyntheticCamera:
    """A `Camera` (camera/base.py) whose sensor looks at movitd.sim's scene."""

    def __init__(self, cfg: Config, calibration: CameraCalibration, exposure_us: int):
        self.cfg = cfg
        size = tuple(cfg.camera.mode)
        self._calibration_in = calibration  # as given: what serves() compares a reload's with
        self.calibration = calibration if tuple(calibration.size) == size else calibration.scaled(size)
        self.fps = cfg.camera.fps
        self.realtime = cfg.camera.synthetic.realtime
        self._period_ns = int(round(1e9 / self.fps))
        self._limits = limits_for(cfg.camera)
        self._exposure_us, self._gain = self._clamp(exposure_us, cfg.camera.gain)
        self._renderer: Renderer | None = None
        self.cache: FrameCache | None = None
        self.cache_filled_s: float | None = None  # how long the last fill took (from open or invalidation)
        self._lock = threading.Lock()  # the renderer's buffers and the cache serve one thread at a time
        self._filler: threading.Thread | None = None
        self._closing = threading.Event()  # set while closed (and to stop the filler)
        self._closing.set()
        self._t_open_ns = 0
        self._index = -1  # sensor frame index of the last frame delivered
        sc = cfg.camera.synthetic
        self._faults = FaultsFile(sc.faults_file) if sc.faults_file is not None else None
        self.description = (f"synthetic {size[0]}x{size[1]} @ {self.fps:g} fps "
                            f"(seed {sc.seed}, {sc.age_group} months, {sc.scenario}, {sc.background}, "
                            f"{'real time' if self.realtime else 'as fast as read'})")

    def serves(self, cfg: Config, calibration: CameraCalibration) -> bool:
        """Whether a reload's config can go on with this camera, closed and opened again: the same scene
        through the same lens (the same camera section but for gain and exposure, which set_exposure
        changes, the same markers and calibration). Kept, a reload does not build the renderer again."""
        def scene(c: Config):
            return dataclasses.replace(c.camera, gain=0.0, exposure_us=None), c.markers
        return (scene(cfg) == scene(self.cfg) and calibration.size == self._calibration_in.size
                and calibration.source == self._calibration_in.source
                and np.array_equal(calibration.camera_matrix, self._calibration_in.camera_matrix)
                and np.array_equal(calibration.dist_coeffs, self._calibration_in.dist_coeffs))

    def _clamp(self, exposure_us: int, gain: float) -> tuple[int, float]:
        """The simulated sensor obeys the OV5647's limits, the very ones the exposure planner uses."""
        lim = self._limits
        exposure = int(min(max(int(round(exposure_us)), math.ceil(lim.min_us)), int(lim.max_us)))
        return exposure, float(min(max(gain, lim.min_gain), lim.max_gain))

    def cache_slots(self, renderer: Renderer) -> int:
        """Frames to cache: one motion cycle at the frame rate, within cache_mb; < 2 = no cache.

        A scene with events in time (hide_markers_s, the reference-occluded cycle) renders live: a
        loop over the first second or two would never reach them.
        """
        sc = self.cfg.camera.synthetic
        if not self.realtime or sc.cache_mb <= 0:
            return 0
        if sc.hide_markers_s is not None or renderer.scene.scenario.occluding:
            return 0
        w, h = self.calibration.size
        budget = int(sc.cache_mb * 2 ** 20 // (w * h))
        cycle_s = renderer.scene.sc.cycle_s / renderer.scene.time_scale  # one crawl, in camera seconds
        n = min(budget, max(int(math.ceil(cycle_s * self.fps)), 2))
        return n if n >= 2 else 0

    def _injected(self) -> None:
        """Faults from the faults file: a stall waits here, an outage fails."""
        if self._faults is None:
            return
        if time.monotonic() < self._faults.until("gone_until"):
            time.sleep(0.2)  # a vanished camera fails after a driver's timeout, not at once
            raise CameraError("simulated camera gone (faults file)")
        while not self._closing.is_set() and time.monotonic() < self._faults.until("stall_until"):
            time.sleep(0.02)

    def open(self) -> None:
        self._closing.clear()  # first: close() interrupts a stall met here too
        self._injected()
        if self._renderer is None:
            self._renderer = Renderer(self.cfg, self.calibration)
            slots = self.cache_slots(self._renderer)
            self.cache = FrameCache(slots, self.calibration.size) if slots else None
            release_freed_memory()  # the renderer's build temporaries
        if self.cache is not None and self.cache.setting != (self._exposure_us, self._gain):
            self._refill((self._exposure_us, self._gain))
        elif self.cache is not None and self.cache.filled < self.cache.slots:  # a close stopped the last fill
            self._fill_in_background()
        self._t_open_ns = time.monotonic_ns()
        self._index = -1

    @property
    def renderer(self) -> Renderer:
        if self._renderer is None or self._closing.is_set():
            raise CameraError("synthetic camera read before open()")
        return self._renderer

    def _refill(self, setting: tuple[int, float]) -> None:
        """Drop the cache's frames and render them again at `setting`, ahead of the reader, in a thread."""
        with self._lock:
            # not while the filler renders a slot: it would mark the new buffers' slot filled with
            # its render in the old ones (a black frame, seen once in a loaded test run)
            self.cache.invalidate(setting)
        self._fill_in_background()

    def _fill_in_background(self) -> None:
        self._filler = threading.Thread(target=self._fill_ahead, args=(self.cache, self.cache.generation),
                                        name="synthetic-cache", daemon=True)
        self._filler.start()

    def _fill_ahead(self, cache: FrameCache, generation: int) -> None:
        t0 = time.perf_counter()
        for j in range(cache.slots):
            with self._lock:
                if self._closing.is_set() or cache.generation != generation:
                    return
                if cache.truths[j] is None:
                    self._fill(cache, j)
            time.sleep(0.001)  # a lock is not fair: let a waiting reader in between two renders
        self.cache_filled_s = time.perf_counter() - t0
        release_freed_memory()  # the renders' temporaries

    def _fill(self, cache: FrameCache, j: int) -> SceneTruth:
        """Render cache slot j at the cache's setting (the caller holds the lock)."""
        exposure_us, gain = cache.setting
        _, truth = self.renderer.render(j * self._period_ns / 1e9, exposure_us, gain, out=cache.images[j])
        cache.truths[j] = truth
        return truth

    def read(self) -> Frame:
        self._injected()
        renderer = self.renderer
        exposure_us, gain = self._exposure_us, self._gain
        index = self._index + 1
        if self.realtime:
            # the sensor free-runs: a reader that falls behind gets the latest frame, not a backlog
            now = time.monotonic_ns()
            latest = (now - self._t_open_ns - exposure_us * 500) // self._period_ns  # last one fully exposed
            index = max(index, int(latest))
            ready_ns = self._t_open_ns + index * self._period_ns + exposure_us * 500  # its exposure ends
            delay = (ready_ns - now) / 1e9
            if delay > 0:
                time.sleep(delay)
        t_capture_ns = self._t_open_ns + index * self._period_ns
        cache = self.cache
        if cache is not None:
            if cache.setting != (exposure_us, gain):
                self._refill((exposure_us, gain))  # rendered at another setting: not these frames
            j = cache.slot(index)
            with self._lock:
                truth = cache.truths[j] or self._fill(cache, j)
                image = cache.images[j]
            image.flags.writeable = False  # a view into the cache: a consumer must not draw on it
            truth = dataclasses.replace(truth, t_ns=t_capture_ns)
        else:
            with self._lock:
                image, truth = renderer.render(index * self._period_ns / 1e9, exposure_us, gain, t_ns=t_capture_ns)
        self._index = index
        return Frame(image=image, seq=index, t_capture_ns=t_capture_ns, exposure_us=exposure_us, gain=gain,
                     truth=truth)

    def set_exposure(self, exposure_us: int, gain: float) -> None:
        """Applies from the next frame, clamped to the sensor's range (Frame reports what was used)."""
        self._exposure_us, self._gain = self._clamp(exposure_us, gain)

    def close(self) -> None:
        """Stops the cache filler; the scene and the cache stay for the next open (module docstring)."""
        self._closing.set()
        if self._filler is not None:
            self._filler.join(timeout=5.0)  # it stops after the frame it is rendering
            self._filler = None
