"""A stand-in for `picamera2` 0.3.38 and the parts of Raspberry Pi's `libcamera` (0.5) movitd touches.

Each part copies the real library's behaviour where movitd depends on it, read from picamera2
0.3.38's source (`pip download --no-deps picamera2==0.3.38`) and Raspberry Pi's libcamera:

- Threads (picamera2.py `CameraManager.listen`/`handle_request`, previews/null_preview.py): a
  pipeline thread completes requests as the sensor's frames arrive, puts them on `_requests` and
  writes the notify pipe; the NullPreview event-loop thread `start()` starts reads the pipe and runs
  `process_requests`, which executes the job list. The caller only ever waits on a job's Future
  (job.py), so releases, timeouts and flushes race across threads as on the Pi. Sensor time runs
  at the configured frame duration (SensorTimestamp), wall time at `World.frame_wall_s` a frame.
- Locks (picamera2.py `_reset_flags`, request.py): `lock` (job list, completed_requests),
  `request_lock` (reference counts) and `_requestslock`, three plain non-re-entrant Locks.
- `stop()` with the event loop running is a job dispatched with `wait=True` behind any other
  (`dispatch_functions`): the real one waits forever behind a job no frame will complete. The fake
  waits `World.forever_s` of real time and then raises `WaitedForever`, a BaseException, so that
  no `except Exception` in the code under test can swallow the hang.
- Buffers (allocators/dmaallocator.py, request.py `_MappedBuffer`/`MappedArray`): DmaAllocator
  copied with a memfd standing in for each DMA-heap buffer (and one for the heap), mmap'd
  MAP_SHARED; `MappedArray.array` is `np.array(mmap, copy=False)`, a view exporting the mmap.
  `Picamera2.close()` does `del self.allocator`, whose `__del__` runs `cleanup()`: an mmap
  still exported raises BufferError there, and the fds are never closed, as on the Pi.
  A released request's buffer is given back to the "ISP", which may write it from then on: the
  fake scribbles 0xEE over it at once, so a view kept past `release()` shows garbage at once.
  The ISP writes through the fd (os.pwrite), not through a Python mapping.
- Frame status (picamera2.py `process_requests`, libcamera 0.5 FrameMetadata): the first
  `World.startup_frames` frames after start (AWB's convergence frames plus one mistrusted frame,
  ipa_base.cpp `start`) and frames in `World.error_frames` complete with a status other than
  Success and are released unseen. A stall longer than `World.frontend_timeout_s` is the
  pipeline's frontend timeout (pipeline_base.cpp `cameraTimeout`): the queued requests are cancelled
  and no frame comes until stop() and start().
- Controls (request.py `CompletedRequest.release`, ipa_base.cpp `prepareIsp`/`processStats`,
  cam_helper_ov5647.cpp's delays): `set_controls` rides on the next request re-queued; the IPA
  takes a request's controls when the request meets a sensor frame, the AGC pushes them at the
  next frame whose algorithms run (at more than 30 fps only every other frame:
  `controllerMinFrameDuration` = 1/30 s with its 10 % margin), and the sensor applies exposure and
  gain CONTROL_DELAY frames after the frame that follows. `control_log` records each change.
- Sensor (rpicam-hello --list-cameras, the OV5647 driver): exposure in whole rows, at least 4
  (93 us at 1296x972, 130 us at 2592x1944: `camera_controls` reports the configured mode's),
  gain in 1/16 steps rounded down (`CamHelperOv5647::gainCode`), the ISP's DigitalGain making up
  the rest.
- Tone (vc4/data/ov5647.json `rpi.contrast`, contrast.cpp `computeStretchCurve`): `World.tone =
  "pi"` maps linear light through the tuning file's gamma curve after the adaptive stretch
  (ce_enable 1: the 1st percentile pulled to 1.5 %, the median kept, the 95th pushed to 95 %,
  by at most lo_max/hi_max), from this frame's histogram; a `tuning` dict given to Picamera2 with
  `ce_enable: 0` leaves the plain gamma curve. `"linear"` is a straight line, for tests that
  check pixels.
- Configuration (picamera2.py `create_video_configuration`, `configure_`): Smpte170m below
  1280x720 and Rec709 from there up when `colour_space` is None (both limited range); `configure_`
  copies back only primaries and transfer (utils.colour_space_from_libcamera), libcamera's range
  is in `libcamera_config.at(0).color_space`; rows padded to 64 bytes (1296 -> 1344); a `raw`
  stream allocates its buffers unless `raw=None`.
- `Picamera2.__init__` opens its notify pipe before it looks for the camera; a failure then
  leaves `is_open` False and close() returns early, leaking the pipe. A failure after the camera
  was acquired leaves `is_open` True, but the camera was never added to the CameraManager, so
  close() raises KeyError in `_cm.cleanup` before it closes the pipe.
- `capture_request(wait=...)` that times out raises TimeoutError from `Job.get_result` and
  leaves the job queued: it takes the next frame, which nobody releases.
  `cancel_all_and_flush` cancels the queued jobs.
- Metadata as `IpaBase::reportMetadata` and `CameraData::fillRequestMetadata` fill it: what the
  sensor applied for that frame (ExposureTime, AnalogueGain, DigitalGain), SensorTimestamp (ns),
  FrameDuration, no sensor frame counter (libcamera's Request.sequence counts requests).

Install into `sys.modules` (as `picamera2` and `libcamera`) with `install(monkeypatch)`.
"""

from __future__ import annotations

import atexit
import copy
import mmap
import os
import selectors
import sys
import threading
import time
import types
from concurrent.futures import CancelledError, Future, TimeoutError  # noqa: F401  (re-exported by install())
from functools import partial
from typing import Any

import cv2
import numpy as np

# rpicam-hello --list-cameras on a Pi camera v1 (OV5647): mode size, fps, crop, row time in µs.
_MODES = [
    ((640, 480), 58.92, (16, 0, 2560, 1920), 33.673),
    ((1296, 972), 43.25, (0, 0, 2592, 1944), 23.216),
    ((1920, 1080), 30.62, (348, 434, 1928, 1080), 29.584),
    ((2592, 1944), 15.63, (0, 0, 2592, 1944), 32.503),
]
CONTROL_DELAY = 2  # cam_helper_ov5647.cpp: exposure and gain delays, in frames
CONTROLLER_MIN_FRAME_US = 1e6 / 30  # ipa_base.cpp: controllerMinFrameDuration
EXPOSURE_MIN_LINES = 4
# vc4/data/ov5647.json, rpi.contrast gamma_curve (16-bit in, 16-bit out)
GAMMA_CURVE = np.array([
    0, 0, 1024, 5040, 2048, 9338, 3072, 12356, 4096, 15312, 5120, 18051, 6144, 20790, 7168, 23193,
    8192, 25744, 9216, 27942, 10240, 30035, 11264, 32005, 12288, 33975, 13312, 35815, 14336, 37600,
    15360, 39168, 16384, 40642, 18432, 43379, 20480, 45749, 22528, 47753, 24576, 49621, 26624, 51253,
    28672, 52698, 30720, 53796, 32768, 54876, 36864, 57012, 40960, 58656, 45056, 59954, 49152, 61183,
    53248, 62355, 57344, 63419, 61440, 64476, 65535, 65535], float).reshape(-1, 2)
# contrast.cpp defaults (ov5647.json sets none of them)
CE = {"lo_histogram": 0.01, "lo_level": 0.015, "lo_max": 500, "hi_histogram": 0.95, "hi_level": 0.95, "hi_max": 2000}


class WaitedForever(BaseException):
    """The real call would block for ever here (a BaseException: no `except Exception` hides it)."""


class _CameraManager:
    """picamera2.py CameraManager's registry: `add` at the end of a complete __init__, `cleanup` in close."""

    def __init__(self) -> None:
        self.cameras: dict[int, Any] = {}
        self._lock = threading.Lock()

    def add(self, index, camera) -> None:
        with self._lock:
            self.cameras[index] = camera

    def cleanup(self, index) -> None:
        with self._lock:
            del self.cameras[index]  # KeyError for a camera whose __init__ failed after acquiring


_CM = _CameraManager()
_ACQUIRED: set[int] = set()  # camera numbers held by a live Picamera2 (libcamera's exclusive acquire)
_MMAPS: list[mmap.mmap] = []  # every buffer mapping made, for the tests' count of those left open


def open_mappings() -> int:
    """Buffer mmaps not closed: a view kept past its camera's close keeps one (and its fd) open."""
    return sum(not m.closed for m in _MMAPS)


# --- libcamera ----------------------------------------------------------------------------------
class ColorSpace:
    """libcamera.ColorSpace: four fields, the presets of libcamera's color_space.cpp."""

    class Primaries:
        Raw, Smpte170m, Rec709, Rec2020 = "Raw", "Smpte170m", "Rec709", "Rec2020"

    class TransferFunction:
        Linear, Srgb, Rec709 = "Linear", "Srgb", "Rec709"

    class YcbcrEncoding:
        Null, Rec601, Rec709, Rec2020 = "None", "Rec601", "Rec709", "Rec2020"

    class Range:
        Full, Limited = "Full", "Limited"

    def __init__(self, primaries, transferFunction=None, ycbcrEncoding=None, range=None):
        if isinstance(primaries, ColorSpace):  # the copy constructor picamera2's utils uses
            primaries, transferFunction, ycbcrEncoding, range = (
                primaries.primaries, primaries.transferFunction, primaries.ycbcrEncoding, primaries.range)
        self.primaries, self.transferFunction = primaries, transferFunction
        self.ycbcrEncoding, self.range = ycbcrEncoding, range

    @staticmethod
    def Raw():
        return ColorSpace("Raw", "Linear", "None", "Full")

    @staticmethod
    def Srgb():
        return ColorSpace("Rec709", "Srgb", "None", "Full")

    @staticmethod
    def Sycc():
        return ColorSpace("Rec709", "Srgb", "Rec601", "Full")

    @staticmethod
    def Smpte170m():
        return ColorSpace("Smpte170m", "Rec709", "Rec601", "Limited")

    @staticmethod
    def Rec709():
        return ColorSpace("Rec709", "Rec709", "Rec709", "Limited")

    def _fields(self):
        return (self.primaries, self.transferFunction, self.ycbcrEncoding, self.range)

    def __eq__(self, other):  # picamera2/__init__.py patches this in
        return isinstance(other, ColorSpace) and self._fields() == other._fields()

    def __hash__(self):
        return hash(self._fields())

    def __str__(self):
        for name in ("Raw", "Srgb", "Sycc", "Smpte170m", "Rec709"):
            if getattr(ColorSpace, name)() == self:
                return {"Srgb": "sRGB", "Sycc": "sYCC", "Smpte170m": "SMPTE170M"}.get(name, name)
        return "/".join(self._fields())

    __repr__ = __str__


class Transform:
    def __init__(self, hflip: int = 0, vflip: int = 0, transpose: int = 0) -> None:
        self.hflip, self.vflip, self.transpose = hflip, vflip, transpose


def _colour_space_from_libcamera(cs: ColorSpace) -> ColorSpace:
    """picamera2 utils.colour_space_from_libcamera: matched on primaries and transfer only."""
    for preset in (ColorSpace.Sycc(), ColorSpace.Smpte170m(), ColorSpace.Rec709()):
        if cs.primaries == preset.primaries and cs.transferFunction == preset.transferFunction:
            return preset
    return cs


class _StreamConfiguration:
    """What `libcamera_config.at(i)` returns after validate(): the values libcamera settled on."""

    def __init__(self, stream: dict, color_space: ColorSpace) -> None:
        self.size = types.SimpleNamespace(width=stream["size"][0], height=stream["size"][1])
        self.pixel_format, self.stride, self.frame_size = stream["format"], stream["stride"], stream["framesize"]
        self.color_space = color_space


class _CameraConfiguration:
    def __init__(self, streams: list[_StreamConfiguration]) -> None:
        self._streams = streams

    def at(self, i: int) -> _StreamConfiguration:
        return self._streams[i]


# --- the test's handle on the fake sensor ---------------------------------------------------------
class World:
    """Test-side control of the fake sensor: how many cameras, faults to inject, what was asked."""

    def __init__(self) -> None:
        self.cameras = 1
        self.instances: list[Picamera2] = []  # every Picamera2 whose __init__ completed
        self.constructed = 0  # every Picamera2.__init__ entered, complete or not
        self.info_calls = 0  # Picamera2.global_camera_info() calls
        self.stall = False  # no frames arrive (cable out)
        self.fail_on_open = 0  # the next N Picamera2() constructions fail to acquire the camera
        self.fail_after_acquire = 0  # the next N fail after acquiring (in __init__'s configurations)
        self.clock_ns = 10_000_000_000  # SensorTimestamp of the next frame (CLOCK_MONOTONIC)
        self.timeouts: list[Any] = []  # every wait=/timeout= given to capture_request / wait
        self.isp_colour_space: ColorSpace | None = None  # what libcamera's validate() turns any request into
        self.scene_gain = 1.0  # brightness of the simulated scene per unit of exposure x total gain
        self.scene: np.ndarray | None = None  # (h, w) uint8 reflectances; None: a gradient moving a step a frame
        self.tone = "pi"  # "pi": ov5647.json's tone curve (with its adaptive stretch unless tuned off); "linear"
        self.frame_wall_s = 0.002  # wall time between sensor frames
        self.startup_frames = 4  # frames completed with a Startup status after each start
        self.error_frames: set[int] = set()  # sensor frame numbers (since start) that complete with an error
        self.frontend_timeout_s = 1.0  # a stall this long: libcamera cancels the queued requests
        self.forever_s = 3.0  # how long a call the real library would never return from waits


WORLD = World()


class _Controls:
    """picamera2 Controls: only names libcamera advertises are accepted; remembers what was set."""

    def __init__(self, picam2: Picamera2, controls: dict | None = None) -> None:
        self._picam2 = picam2
        self.values: dict[str, Any] = {}
        self.set_controls(controls or {})

    def set_controls(self, controls: dict) -> None:
        for k, v in controls.items():
            if k == "FrameRate":
                k, v = "FrameDurationLimits", (int(1e6 / v), int(1e6 / v))
            if k not in self._picam2.camera_controls:
                raise RuntimeError(f"Control {k} is not advertised by libcamera")
            self.values[k] = v

    def make_dict(self) -> dict[str, Any]:
        return dict(self.values)


class Job:
    """job.py's Job: a Future, a list of functions tried once a frame, cancel()."""

    def __init__(self, functions, signal_function=None) -> None:
        self._functions = list(functions)
        self._future: Future = Future()
        self._future.set_running_or_notify_cancel()
        self._signal_function = signal_function
        self._result = None

    def execute(self) -> bool:
        assert self._functions, "Job already completed!"
        try:
            while self._functions:
                done, result = self._functions[0]()
                if not done:
                    break
                self._functions.pop(0)
            if not self._functions:
                self._result = result
        except Exception as e:
            self._future.set_exception(e)
            self._functions = []
        return not self._functions

    def signal(self) -> None:
        if not self._future.done():
            self._future.set_result(self._result)
        if self._signal_function:
            self._signal_function(self)

    def get_result(self, timeout=None):
        return self._future.result(timeout=timeout)

    def cancel(self) -> None:
        self._future.set_exception(CancelledError())

    def done(self) -> bool:
        return self._future.done()


# --- buffers: allocators/dmaallocator.py with memfds for the DMA heap ---------------------------
class _FrameBuffer:
    class Plane:
        def __init__(self) -> None:
            self.fd, self.offset, self.length = -1, 0, 0

    def __init__(self, planes) -> None:
        self.planes = planes


class _DmaHeap:
    """dma_heap.py's DmaHeap: one fd for the heap, one per buffer allocated from it."""

    def __init__(self) -> None:
        self.fd = os.memfd_create("dma_heap", os.MFD_CLOEXEC)

    def alloc(self, name: str, size: int) -> int:
        fd = os.memfd_create(name, os.MFD_CLOEXEC)
        os.ftruncate(fd, size)
        return fd

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class DmaAllocator:
    """allocators/dmaallocator.py, line for line where it matters (cleanup's mmap.close())."""

    def __init__(self) -> None:
        self.dmaHeap = _DmaHeap()
        self.mapped_buffers: dict[_FrameBuffer, mmap.mmap] = {}
        self.mapped_buffers_used: dict[int, bool] = {}
        self.frame_buffers: dict[str, list[_FrameBuffer]] = {}
        self.open_fds: list[int] = []
        self.libcamera_fds: list[int] = []
        self.sync = self.DmaSync

    def allocate(self, streams: dict[str, dict], buffer_count: int) -> None:
        self.libcamera_fds = []
        self.cleanup()
        for fd in self.open_fds:
            os.close(fd)
        self.frame_buffers = {}
        self.open_fds = []
        for name, s in streams.items():
            fb = []
            for i in range(buffer_count):
                fd = self.dmaHeap.alloc(f"picamera2-{i}", s["framesize"])
                self.open_fds.append(fd)
                plane = _FrameBuffer.Plane()
                plane.fd, plane.length = fd, s["framesize"]
                self.libcamera_fds.append(fd)
                self.mapped_buffers_used[fd] = False
                fb.append(_FrameBuffer([plane]))
                memory = mmap.mmap(fd, s["framesize"], mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE)
                _MMAPS.append(memory)
                self.mapped_buffers[fb[-1]] = memory
            self.frame_buffers[name] = fb

    def buffers(self, stream):
        return self.frame_buffers[stream]

    def acquire(self, buffers) -> None:
        for buffer in buffers.values():
            self.mapped_buffers_used[buffer.planes[0].fd] = True

    def release(self, buffers) -> None:
        for buffer in buffers.values():
            self.mapped_buffers_used[buffer.planes[0].fd] = False
        self.cleanup()

    def cleanup(self) -> None:
        for k, v in self.mapped_buffers.items():
            fd = k.planes[0].fd
            if not self.mapped_buffers_used[fd] and fd not in self.libcamera_fds:
                v.close()  # BufferError while a numpy view of it lives: the rest is skipped
                del self.mapped_buffers_used[fd]
        for k in [k for k, v in self.mapped_buffers.items() if v.closed]:
            del self.mapped_buffers[k]

    def close(self) -> None:
        self.libcamera_fds = []
        self.cleanup()
        for fd in self.open_fds:
            os.close(fd)
        self.frame_buffers = {}
        self.open_fds = []
        if self.dmaHeap is not None:
            self.dmaHeap.close()

    def __del__(self):
        self.close()

    class DmaSync:
        def __init__(self, allocator, fb, write) -> None:
            self.allocator, self.__fb, self.__write = allocator, fb, write

        def __enter__(self):
            it = self.allocator.mapped_buffers.get(self.__fb, None)
            if it is None:
                raise RuntimeError("failed to find buffer in DmaSync")
            return it  # (the real one also issues DMA_BUF_IOCTL_SYNC)

        def __exit__(self, *exc) -> None:
            pass


class _Request:
    """A libcamera.Request: its buffers, the controls it carries, metadata once completed."""

    def __init__(self, buffers: dict[str, _FrameBuffer], cookie: int) -> None:
        self.buffers = buffers
        self.cookie = cookie
        self.controls: dict[str, Any] = {}
        self.metadata: dict[str, Any] = {}
        self.status = "Pending"  # Request.Status: Pending, Complete, Cancelled
        self.frame_status = "Success"  # FrameMetadata.Status of its buffers: Success, Error, Startup

    def reuse(self) -> None:
        self.controls, self.metadata, self.status, self.frame_status = {}, {}, "Pending", "Success"

    def set_control(self, name: str, value: Any) -> None:
        self.controls[name] = value


class _Camera:
    """libcamera.Camera for one Picamera2: the request queue, the sensor, the IPA's control pipeline.

    Its thread is the pipeline's: each sensor frame takes the oldest queued request (none queued:
    the frame is dropped, as `CameraData::handleStreamBuffer` recycles it), fills it, and hands it
    on as CameraManager.handle_request does (`_requests`, then a byte on the notify pipe).
    """

    def __init__(self, picam2: Picamera2) -> None:
        self.picam2 = picam2
        self.running = False
        self.thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._scribble: dict[int, bytes] = {}

    # --- what picamera2 calls ------------------------------------------------------------------
    def acquire(self) -> None:
        _ACQUIRED.add(self.picam2.camera_idx)

    def release(self) -> None:
        _ACQUIRED.discard(self.picam2.camera_idx)

    def start(self, controls: dict) -> None:
        p = self.picam2
        self.queue: list[_Request] = []
        self.k = 0  # sensor frames since start
        self.completed = 0  # requests completed since start
        self.dead = False  # after a frontend timeout: nothing until stop() and start()
        self.state = p._sensor_state({}, controls)  # IPA start(): the first frame already has them
        self.fixed = dict(self.state)  # what the AGC holds fixed (applyControls)
        self.pushed = dict(self.state)
        self.scheduled: list[tuple[int, dict]] = []  # (sensor frame, sensor state from then on)
        self.last_run_ns: int | None = None
        self.running = True
        self.streaming = threading.Event()  # set once start_() returns: a sensor's first frame comes well after
        self.thread = threading.Thread(target=self._run, name="fake-libcamera", daemon=True)
        self.thread.start()

    def stop(self) -> None:
        with self._cond:
            self.running = False
            self._cond.notify_all()
        self.streaming.set()
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join()
        with self._cond:
            for r in self.queue:
                r.status = "Cancelled"  # completed as cancelled: handle_request skips them
            self.queue = []

    def queue_request(self, request: _Request) -> None:
        with self._cond:
            if not self.running:
                raise RuntimeError("Failed to queue request: camera not running")
            self.queue.append(request)
        for fb in request.buffers.values():  # the ISP may write here from now on
            plane = fb.planes[0]
            blank = self._scribble.get(plane.length)
            if blank is None:
                blank = self._scribble[plane.length] = b"\xee" * plane.length
            os.pwrite(plane.fd, blank, 0)

    def wait_frames(self, n: int, timeout: float = 5.0) -> None:
        with self._cond:
            target = self.k + n
            if not self._cond.wait_for(lambda: self.k >= target or not self.running, timeout):
                raise AssertionError(f"the sensor did not deliver {n} frames in {timeout} s")

    # --- the pipeline thread -------------------------------------------------------------------
    def _run(self) -> None:
        self.streaming.wait()
        stalled_since = None
        while True:
            with self._cond:
                self._cond.wait_for(lambda: not self.running, WORLD.frame_wall_s)
                if not self.running:
                    return
            if WORLD.stall or self.dead:
                stalled_since = stalled_since or time.monotonic()
                if not self.dead and time.monotonic() - stalled_since > WORLD.frontend_timeout_s:
                    with self._cond:  # pipeline_base.cpp cameraTimeout: outstanding requests cancelled
                        for r in self.queue:
                            r.status = "Cancelled"
                        self.queue, self.dead = [], True
                continue
            stalled_since = None
            self._frame()

    def _frame(self) -> None:
        p = self.picam2
        with self._cond:
            k = self.k
            self.k += 1
            for at, state in [s for s in self.scheduled if s[0] <= k]:
                self.state = state  # the sensor applies what was written CONTROL_DELAY frames ago
            self.scheduled = [s for s in self.scheduled if s[0] > k]
            ts = WORLD.clock_ns
            frame_us = p._frame_us(self.state)
            WORLD.clock_ns += int(frame_us * 1000)
            request = self.queue.pop(0) if self.queue else None
            self._cond.notify_all()
        if request is None:
            return  # no request waiting: the frame is recycled and nobody sees it (nor does the IPA)
        # IpaBase::prepareIsp: the request's controls first, the algorithms only when due
        self.fixed = p._sensor_state(self.fixed, request.controls)
        if self.last_run_ns is None or (ts - self.last_run_ns) >= 0.9 * CONTROLLER_MIN_FRAME_US * 1000:
            self.last_run_ns = ts
            if self.fixed != self.pushed:
                self.pushed = dict(self.fixed)
                at = k + 1 + CONTROL_DELAY  # written at the next frame start, applied CONTROL_DELAY later
                with self._cond:
                    self.scheduled.append((at, dict(self.fixed)))
                p.control_log.append({"dequeued": k, "pushed": k, "applied": at,
                                      "controls": dict(request.controls)})
        elif request.controls:
            p.control_log.append({"dequeued": k, "pushed": None, "applied": None, "controls": dict(request.controls)})
        p._fill(request, ts, frame_us, self.state, k)
        if self.completed < WORLD.startup_frames:
            request.frame_status = "Startup"
        elif k in WORLD.error_frames:
            request.frame_status = "Error"
        self.completed += 1
        request.status = "Complete"
        completed = CompletedRequest(request, p)  # CameraManager.handle_request
        with p._requestslock:
            p._requests.append(completed)
        try:
            os.write(p.notifyme_w, b"\x00")
        except (BlockingIOError, OSError):
            pass  # a wake-up is pending already (or the pipe is gone at close)


class _NullPreview:
    """previews/null_preview.py: the event loop that runs process_requests when the pipe says so."""

    def __init__(self) -> None:
        self._abort = threading.Event()

    def start(self, picam2: Picamera2) -> None:
        self.picam2 = picam2
        picam2.attach_preview(self)
        self.thread = threading.Thread(target=self._thread_func, args=(picam2,), name="fake-nullpreview", daemon=True)
        self.thread.start()

    def _thread_func(self, picam2: Picamera2) -> None:
        sel = selectors.DefaultSelector()
        sel.register(picam2.notifyme_r, selectors.EVENT_READ)
        while not self._abort.is_set():
            for _ in sel.select(0.02):  # (the real one selects for 0.2 s: close() then takes that long)
                picam2.notifymeread.read()
                picam2.process_requests(self)
        sel.close()

    def render_request(self, request) -> None:
        pass

    def stop(self) -> None:
        self._abort.set()
        self.thread.join()
        self.picam2.detach_preview()


class Picamera2:
    def __init__(self, camera_num=0, verbose_console=None, tuning=None, allocator=None):
        WORLD.constructed += 1
        self.tuning = tuning
        self.notifyme_r, self.notifyme_w = os.pipe2(os.O_NONBLOCK)
        self.notifymeread = os.fdopen(self.notifyme_r, "rb")
        self._preview = None
        self.is_open = False
        if camera_num >= len(self.global_camera_info()):
            raise RuntimeError(
                f'No camera number {camera_num} found - use "rpicam-hello --list-cameras" to check connected cameras')
        self.camera_idx = camera_num
        self.request_lock = threading.Lock()  # global lock used by requests
        self._requestslock = threading.Lock()
        self._requests: list[CompletedRequest] = []
        self._reset_flags()
        try:
            if WORLD.fail_on_open > 0 or camera_num in _ACQUIRED:
                WORLD.fail_on_open = max(0, WORLD.fail_on_open - 1)
                raise RuntimeError("Failed to acquire camera: Device or resource busy")
            self.camera = _Camera(self)
            self.camera.acquire()
            self.is_open = True
            if WORLD.fail_after_acquire > 0:  # e.g. create_preview_configuration failing
                WORLD.fail_after_acquire -= 1
                raise RuntimeError("Bad sensor configuration")
        except Exception as e:
            raise RuntimeError("Camera __init__ sequence did not complete.") from e
        _CM.add(camera_num, self)
        atexit.register(self.close)
        self.allocator = DmaAllocator() if allocator is None else allocator
        WORLD.instances.append(self)

    def _reset_flags(self) -> None:
        self.camera = None
        self.camera_config: dict[str, Any] = {}
        self.libcamera_config: Any = {}
        self.started = False
        self.stop_count = 0
        self.configure_count = 0
        self._job_list: list[Job] = []
        self.completed_requests: list[CompletedRequest] = []
        self.lock = threading.Lock()  # protects the _job_list and completed_requests fields
        self._event_loop_running = False
        self.controls = _Controls(self)
        self.sensor_modes_: list[dict] = []
        self._max_queue_len = 1
        self._outstanding: list[CompletedRequest] = []  # the fake's own: ref_count > 0
        self.log: list[tuple[str, Any]] = []  # the fake's own: (call, argument) in order, for the tests
        self.control_log: list[dict] = []  # the fake's own: each control change's way to the sensor
        self._mode_size, self._line_us = (2592, 1944), 32.503
        self.frames = 0

    def __del__(self):
        try:
            self.close()
        except Exception as e:  # Python prints it as "Exception ignored in __del__"; the fake keeps it
            WORLD.__dict__.setdefault("del_errors", []).append(repr(e))

    @staticmethod
    def global_camera_info() -> list[dict[str, Any]]:
        WORLD.info_calls += 1
        return [{"Model": "ov5647", "Location": 2, "Rotation": 0, "Num": i,
                 "Id": f"/base/soc/i2c0mux/i2c@1/ov5647@3{6 + i}"} for i in range(WORLD.cameras)]

    @staticmethod
    def load_tuning_file(tuning_file, dir=None) -> dict[str, Any]:
        """The stock vc4 ov5647.json, as far as the fake models it (only rpi.contrast)."""
        if tuning_file != "ov5647.json":
            raise RuntimeError("Tuning file not found")
        return {"version": 2.0, "target": "bcm2835", "algorithms": [
            {"rpi.black_level": {"black_level": 1024}},
            {"rpi.contrast": {"ce_enable": 1, "gamma_curve": [int(v) for v in GAMMA_CURVE.ravel()]}}]}

    @staticmethod
    def find_tuning_algo(tuning, name) -> dict:
        if tuning.get("version", 1) == 1:
            return tuning[name]
        return next(algo for algo in tuning["algorithms"] if name in algo)[name]

    # --- what libcamera advertises for the OV5647 ----------------------------------------------
    @property
    def camera_properties(self) -> dict[str, Any]:
        return {"Model": "ov5647", "PixelArraySize": (2592, 1944), "ColorFilterArrangement": 2,
                "Location": 2, "Rotation": 0}

    @property
    def camera_controls(self) -> dict[str, tuple[Any, Any, Any]]:
        min_exposure = int(EXPOSURE_MIN_LINES * self._line_us)  # the configured mode's: 92 us at 1296x972
        return {"AeEnable": (False, True, True), "ExposureTimeMode": (0, 1, 0), "AnalogueGainMode": (0, 1, 0),
                "AwbEnable": (False, True, None), "ExposureTime": (min_exposure, 969249, 20000),
                "AnalogueGain": (1.0, 63.9375, 1.0), "FrameDurationLimits": (16971, 970729, 33333),
                "NoiseReductionMode": (0, 4, 0), "ColourGains": (0.0, 32.0, None),
                "ScalerCrop": ((0, 0, 64, 64), (0, 0, 2592, 1944), None),
                "Brightness": (-1.0, 1.0, 0.0), "Contrast": (0.0, 32.0, 1.0)}

    @property
    def sensor_modes(self) -> list[dict[str, Any]]:
        """Like the real one: the first read reconfigures the camera once per mode."""
        if self.sensor_modes_:
            return self.sensor_modes_
        if self.started:
            raise RuntimeError("Camera must be stopped before configuring")
        self.sensor_modes_ = []
        for size, fps, crop, line_us in _MODES:
            self.configure_count += 1
            self.sensor_modes_.append({
                "format": "SGBRG10_CSI2P", "unpacked": "SGBRG16", "bit_depth": 10,
                "size": size, "fps": fps, "crop_limits": crop,
                "exposure_limits": (int(EXPOSURE_MIN_LINES * line_us), 969249)})
        self.camera_config = {}
        return self.sensor_modes_

    # --- configuration ---------------------------------------------------------------------------
    def create_video_configuration(self, main={}, lores=None, raw={}, transform=Transform(), colour_space=None,
                                   buffer_count=6, controls={}, display="main", encode="main", queue=True,
                                   sensor={}, use_case="video") -> dict[str, Any]:
        if self.camera is None:
            raise RuntimeError("Camera not opened")
        main = _stream({"format": "XBGR8888", "size": (1280, 720), "preserve_ar": True}, main)
        main["size"] = (main["size"][0] - main["size"][0] % 2, main["size"][1] - main["size"][1] % 2)
        lores = _stream({"format": "YUV420", "size": main["size"], "preserve_ar": False}, lores)
        if lores is not None:
            lores["size"] = (lores["size"][0] - lores["size"][0] % 2, lores["size"][1] - lores["size"][1] % 2)
        raw = _stream({"format": "SGBRG10_CSI2P", "size": main["size"]}, raw,
                      ["bit_depth", "crop_limits", "exposure_limits", "fps", "unpacked"])
        if colour_space is None:  # picamera2.py: by the video resolution
            if main["size"][0] < 1280 or main["size"][1] < 720:
                colour_space = ColorSpace.Smpte170m()
            else:
                colour_space = ColorSpace.Rec709()
        controls = {"NoiseReductionMode": 1, "FrameDurationLimits": (33333, 33333)} | controls
        config = {"use_case": use_case, "transform": transform, "colour_space": colour_space,
                  "buffer_count": buffer_count, "queue": queue, "main": main, "lores": lores, "raw": raw,
                  "controls": controls, "sensor": sensor}
        for name in (display, encode):
            if name is not None and config.get(name) is None:
                raise RuntimeError(f"Display stream {name} was not defined")
        config["display"], config["encode"] = display, encode
        return config

    def configure(self, camera_config=None) -> None:
        if self.started:
            raise RuntimeError("Camera must be stopped before configuring")
        config = dict(camera_config)
        if not isinstance(config["colour_space"], ColorSpace):
            raise RuntimeError("Colour space has incorrect type")
        sensor = config.get("sensor") or {}
        wanted = tuple(sensor.get("output_size", config["main"]["size"]))
        size, _, _, line_us = min(_MODES, key=lambda m: abs(m[0][0] - wanted[0]) + abs(m[0][1] - wanted[1]))
        streams = {}
        for name in ("main", "lores", "raw"):
            if config.get(name) is None:
                continue
            s = dict(config[name])
            if name == "raw":  # the sensor's packed 10-bit frame, in the mode's size
                s["size"] = size
                s["stride"] = -(-size[0] * 5 // 4 // 32) * 32
                s["framesize"] = s["stride"] * size[1]
                config[name] = streams[name] = s
                continue
            if s["format"] not in ("YUV420", "YVU420", "XBGR8888", "XRGB8888", "RGB888", "BGR888"):
                raise RuntimeError("Bad format " + s["format"] + " in stream " + name)
            w, h = s["size"]
            if w % 2 or h % 2:
                raise RuntimeError("width and height should be even")
            bpp = {"YUV420": 1, "YVU420": 1, "RGB888": 3, "BGR888": 3}.get(s["format"], 4)
            s["stride"] = -(-w * bpp // 64) * 64
            s["framesize"] = s["stride"] * h * 3 // 2 if bpp == 1 else s["stride"] * h
            config[name] = streams[name] = s
        if "lores" in streams and (streams["lores"]["size"][0] > streams["main"]["size"][0]
                                   or streams["lores"]["size"][1] > streams["main"]["size"][1]):
            raise RuntimeError("lores stream dimensions may not exceed main stream")
        chosen = WORLD.isp_colour_space or config["colour_space"]  # libcamera validate() may adjust it
        self.libcamera_config = _CameraConfiguration([_StreamConfiguration(s, chosen) for s in streams.values()])
        config["colour_space"] = _colour_space_from_libcamera(chosen)
        config["sensor"] = {"bit_depth": sensor.get("bit_depth", 10), "output_size": size}
        self._mode_size, self._line_us = size, line_us
        self._range = chosen.range
        self._max_queue_len = 1 if config["queue"] and config["buffer_count"] > 1 else 0
        self.allocator.allocate(streams, config["buffer_count"])
        self.camera_config = config
        self.controls = _Controls(self, config["controls"])
        self.configure_count += 1
        self.log.append(("configure", config))

    def camera_configuration(self) -> dict[str, Any]:
        return self.camera_config

    def stream_configuration(self, name="main") -> dict[str, Any]:
        return self.camera_config[name]

    def set_controls(self, controls) -> None:
        """Delivered with the next request that gets submitted (re-queued), as the real one says."""
        self.controls.set_controls(controls)
        self.log.append(("set_controls", dict(controls)))

    # --- running ---------------------------------------------------------------------------------
    def attach_preview(self, preview) -> None:
        if self._preview:
            raise RuntimeError("Preview is already running")
        self._preview = preview
        self._event_loop_running = True

    def detach_preview(self) -> None:
        self._preview = None
        self._event_loop_running = False

    def start_preview(self, preview=None, **kwargs) -> None:
        _NullPreview().start(self)

    def stop_preview(self) -> None:
        if self._preview is None:
            raise RuntimeError("No preview specified.")
        self._preview.stop()

    def start(self, config=None, show_preview=False) -> None:
        if not self.camera_config and config is None:
            config = "preview"
        if config is not None:
            self.configure(config)
        if not self.camera_config:
            raise RuntimeError("Camera has not been configured")
        if show_preview is not None and not self._event_loop_running:
            self.start_preview(show_preview)
        self.start_()

    def start_(self) -> None:
        if not self.camera_config:
            raise RuntimeError("Camera has not been configured")
        if self.started:
            return
        controls = self.controls.make_dict()
        self.controls = _Controls(self)
        self.camera.start(controls)
        for i in range(self.camera_config["buffer_count"]):
            buffers = {name: self.allocator.buffers(name)[i] for name in self.allocator.frame_buffers}
            self.camera.queue_request(_Request(buffers, self.camera_idx))
        self.started = True
        self.camera.streaming.set()
        self.log.append(("start", dict(self.camera.state)))

    def stop(self) -> None:
        if not self.started:
            return
        if self._preview is not None and self._event_loop_running:
            job = self.dispatch_functions([self.stop_], wait=False, immediate=True)
            try:
                job.get_result(timeout=WORLD.forever_s)
            except TimeoutError:
                raise WaitedForever("stop() waits for ever behind a job no frame will complete") from None
        else:
            self.stop_()

    def stop_(self, request=None):
        if self.started:
            self.stop_count += 1
            self.camera.stop()
            self.started = False
            with self._requestslock:
                unseen, self._requests = self._requests, []
            for r in unseen:
                r.release()
            while self.completed_requests:
                self.completed_requests.pop(0).release()
            self.log.append(("stop", None))
        return (True, None)

    def close(self) -> None:
        atexit.unregister(self.close)
        if self._preview:
            self.stop_preview()
        if not self.is_open:
            return
        self.stop()
        self.camera.release()
        _CM.cleanup(self.camera_idx)
        self.is_open = False
        self.camera = None
        self.camera_config = {}
        self.libcamera_config = {}
        self.notifymeread.close()
        os.close(self.notifyme_w)
        del self.allocator  # DmaAllocator.__del__ -> close() -> cleanup()
        self.allocator = DmaAllocator()
        self.log.append(("close", None))

    def cancel_all_and_flush(self) -> None:
        with self.lock:
            for job in self._job_list:
                job.cancel()
            self._job_list = []
        self.log.append(("cancel_all_and_flush", None))

    # --- requests --------------------------------------------------------------------------------
    def dispatch_functions(self, functions, wait, signal_function=None, immediate=False):
        if wait is None:
            wait = signal_function is None
        timeout = None if wait is True else wait
        with self.lock:
            only_job = not self._job_list
            job = Job(functions, signal_function)
            self._job_list.append(job)
            if only_job and (self.completed_requests or immediate):
                os.write(self.notifyme_w, b"\x00")  # _run_process_requests
        if not wait:
            return job
        return self._result(job, timeout)

    def _result(self, job: Job, timeout):
        if timeout is None:
            try:
                return job.get_result(timeout=WORLD.forever_s)
            except TimeoutError:
                raise WaitedForever("a wait without a timeout that no frame will end") from None
        return job.get_result(timeout=timeout)

    def capture_request(self, wait=None, signal_function=None, flush=None):
        WORLD.timeouts.append(wait)
        if flush is True:
            flush = time.monotonic_ns()
        functions = [partial(self.wait_for_timestamp_, flush), self.capture_request_]
        return self.dispatch_functions(functions, wait, signal_function)

    def wait(self, job: Job, timeout=None):
        WORLD.timeouts.append(timeout)
        return self._result(job, timeout)

    def wait_for_timestamp_(self, timestamp_ns):
        if not timestamp_ns:
            return (True, None)
        while self.completed_requests:
            md = self.completed_requests[0].get_metadata()
            if md["SensorTimestamp"] - 1000 * md["ExposureTime"] >= timestamp_ns:
                return (True, None)
            self.completed_requests.pop(0).release()
        return (False, None)

    def capture_request_(self):
        if not self.completed_requests:
            return (False, None)
        return (True, self.completed_requests.pop(0))

    def process_requests(self, display) -> None:
        """picamera2.process_requests, less the callbacks and encoders."""
        with self._requestslock:
            new_requests, self._requests = self._requests, []
        requests = []
        for req in new_requests:  # discard "startup frames", or frames with errors
            if req.request.frame_status == "Success":
                requests.append(req)
            else:
                req.release()
        self.frames += len(requests)
        finished = []
        with self.lock:
            for req in requests:
                req.acquire()
            self.completed_requests += requests
            display_request = None
            if requests:
                display_request = requests[-1]
                display_request.acquire()
            while self._job_list:
                if self._job_list[0].execute():
                    finished.append(self._job_list.pop(0))
                else:
                    break
            for req in requests:
                req.release()
            while len(self.completed_requests) > self._max_queue_len:
                self.completed_requests.pop(0).release()
        if display_request is not None:
            display_request.release()
        for job in finished:
            job.signal()

    # --- the fake's own, for tests ---------------------------------------------------------------
    @property
    def held(self) -> list[CompletedRequest]:
        """Requests handed out (to the application, or to a job nobody collects), not yet released."""
        with self.lock, self._requestslock, self.request_lock:
            return [r for r in self._outstanding if r not in self.completed_requests and r not in self._requests]

    def wait_frames(self, n: int) -> None:
        """Block until the sensor has produced `n` more frames (the tracker was busy meanwhile)."""
        self.camera.wait_frames(n)

    # --- the sensor ------------------------------------------------------------------------------
    def _frame_us(self, state: dict) -> float:
        lines = int(state.get("frame_us", 33333) / self._line_us)
        return max(lines, self._mode_size[1] + 24) * self._line_us

    def _sensor_state(self, state: dict, controls: dict) -> dict:
        """What the sensor runs with once these controls reach it (from `state`)."""
        state = dict(state or {"ExposureTime": 20000, "AnalogueGain": 1.0, "frame_us": 33333})
        state.update({k: v for k, v in controls.items() if k in ("ExposureTime", "AnalogueGain")})
        if "FrameDurationLimits" in controls:
            state["frame_us"] = controls["FrameDurationLimits"][0]
        return state

    def _contrast(self) -> dict | None:
        """rpi.contrast of the tuning given (the stock file's when none): None when it cannot be read."""
        tuning = self.tuning if isinstance(self.tuning, dict) else self.load_tuning_file("ov5647.json")
        try:
            return self.find_tuning_algo(tuning, "rpi.contrast")
        except (KeyError, StopIteration):
            return None

    def _tone(self, codes: np.ndarray, counts: np.ndarray, level: float) -> np.ndarray:
        """The Y of each reflectance code 0..255 at this level of light (1.0: code 255 at full scale)."""
        lin = np.clip(codes / 255.0 * level, 0.0, 1.0) * 65535
        if WORLD.tone == "linear":
            return np.clip(np.rint(codes * level), 0, 255)
        contrast = self._contrast() or {}
        curve = np.array(contrast.get("gamma_curve", GAMMA_CURVE.ravel()), float).reshape(-1, 2)
        if contrast.get("ce_enable", 1):
            order = np.argsort(lin)
            cum = np.cumsum(counts[order]) / max(counts.sum(), 1)

            def quantile(q: float) -> float:
                return float(lin[order][min(np.searchsorted(cum, q), len(lin) - 1)])
            cfg = {k: contrast.get(k, v) for k, v in CE.items()}
            level_lo, level_hi = cfg["lo_level"] * 65536, cfg["hi_level"] * 65536
            hist_lo = max(level_lo, min(65535.0, quantile(cfg["lo_histogram"]), level_lo + cfg["lo_max"]))
            mid = quantile(0.5)
            hist_hi = min(level_hi, max(0.0, quantile(cfg["hi_histogram"]), level_hi - cfg["hi_max"]))
            knots = [(0.0, 0.0)]
            for x, y in ((hist_lo, level_lo), (mid, mid), (hist_hi, level_hi), (65535.0, 65535.0)):
                if x > knots[-1][0] + 1e-6:  # Pwl::append drops a point not to the right of the last
                    knots.append((x, y))
            kx, ky = np.array(knots).T
            lin = np.interp(lin, kx, ky)
        return np.rint(np.interp(lin, curve[:, 0], curve[:, 1]) / 65535 * 255)

    def _fill(self, request: _Request, ts: int, frame_us: float, state: dict, k: int) -> None:
        line = self._line_us
        want_exposure, want_gain = state["ExposureTime"], state["AnalogueGain"]
        max_lines = int(frame_us / line) - 4
        exposure = min(max(EXPOSURE_MIN_LINES, int(want_exposure / line)), max_lines) * line
        gain = min(max(16, int(want_gain * 16)), 1023) / 16
        digital = max(1.0, want_exposure * want_gain / (exposure * gain))
        level = WORLD.scene_gain * exposure * gain * digital / 4780 / 2  # 1.0 at 4.78 ms and gain 2
        s = self.camera_config["main"]
        (w, h), stride = s["size"], s["stride"]
        shift = 0
        if WORLD.scene is not None:
            scene = np.asarray(WORLD.scene, np.uint8)
            assert scene.shape == (h, w), f"World.scene is {scene.shape}, the stream {(h, w)}"
        else:  # a gradient, a step a frame: frame k has (x + y + k) % 256 at 1296x972
            if getattr(self, "_gradient", None) is None or self._gradient.shape != (h, w):
                x = np.arange(w) * 1296 // w
                y = np.arange(h) * 972 // h
                self._gradient = ((x[None, :] + y[:, None]) % 256).astype(np.uint8)
            scene, shift = self._gradient, k % 256
        counts = np.roll(np.bincount(scene[::8, ::8].ravel(), minlength=256), shift)
        lut = self._tone(np.arange(256, dtype=float), counts, level)
        if self._range == ColorSpace.Range.Limited:
            lut = 16 + lut * (219 / 255)
        lut = np.roll(np.rint(lut).astype(np.uint8), -shift)  # code c + k looked up at c
        out = getattr(self, "_out", None)
        if out is None or out.size != s["framesize"]:
            out = self._out = np.full(s["framesize"], 0xEE, np.uint8)  # padding bytes: a stride bug shows as 0xEE
            out[stride * h:] = 128
        rows = out[: stride * h].reshape(h, stride)
        if stride == w:
            cv2.LUT(scene, lut, dst=rows)
        else:
            rows[:, :w] = cv2.LUT(scene, lut)
        os.pwrite(request.buffers["main"].planes[0].fd, out, 0)  # the ISP writes through DMA
        request.metadata = {
            "SensorTimestamp": ts, "FrameWallClock": (ts + 1_700_000_000_000_000_000) // 1000,
            "ExposureTime": int(exposure), "AnalogueGain": gain, "DigitalGain": digital,
            "FrameDuration": int(frame_us), "AeState": 0, "Lux": 400.0, "ColourGains": (1.5, 1.8),
            "ColourTemperature": 4500, "SensorBlackLevels": (4096, 4096, 4096, 4096), "FocusFoM": 1000,
            "ColourCorrectionMatrix": (1.7, -0.5, -0.2, -0.3, 1.6, -0.3, 0.0, -0.6, 1.6),
            "ScalerCrop": (0, 0, 2592, 1944)}


def _stream(initial: dict, updates, ignore=()) -> dict | None:
    if updates is None:
        return None
    valid = ("format", "size", "stride", "preserve_ar")
    for key, value in updates.items():
        if key in valid:
            initial[key] = value
        elif key not in ignore:
            raise ValueError(f"Bad key {key!r}: valid stream configuration keys are {valid}")
    return initial


class _MappedBuffer:
    def __init__(self, request: CompletedRequest, stream: str, write: bool = True) -> None:
        assert request.request is not None
        self.__fb = request.request.buffers[stream]
        self.__allocator = request.picam2.allocator
        self.__sync = self.__allocator.sync(self.__allocator, self.__fb, write)

    def __enter__(self) -> mmap.mmap:
        self.__mm = self.__sync.__enter__()
        return self.__mm

    def __exit__(self, *exc) -> None:
        self.__sync.__exit__(*exc)


class CompletedRequest:
    """request.py's CompletedRequest: reference counted; at zero, re-queued with the pending controls."""

    def __init__(self, request: _Request, picam2: Picamera2) -> None:
        self.request: _Request | None = request
        self.ref_count = 1
        self.lock = picam2.request_lock
        self.picam2 = picam2
        self.stop_count = picam2.stop_count
        self.configure_count = picam2.configure_count
        self.config = picam2.camera_config.copy()
        with self.lock:
            self.syncs = [picam2.allocator.sync(picam2.allocator, b, False) for b in request.buffers.values()]
            picam2.allocator.acquire(request.buffers)
            [sync.__enter__() for sync in self.syncs]
            picam2._outstanding.append(self)

    def acquire(self) -> None:
        with self.lock:
            if self.ref_count == 0:
                raise RuntimeError("CompletedRequest: acquiring lock with ref_count 0")
            self.ref_count += 1

    def release(self) -> None:
        with self.lock:
            self.ref_count -= 1
            if self.ref_count < 0:
                raise RuntimeError("CompletedRequest: lock now has negative ref_count")
            elif self.ref_count == 0:
                picam2 = self.picam2
                if picam2.camera and self.stop_count == picam2.stop_count and picam2.started:
                    self.request.reuse()
                    for k, v in picam2.controls.make_dict().items():
                        self.request.set_control(k, v)
                    picam2.controls = _Controls(picam2)
                    picam2.camera.queue_request(self.request)
                [sync.__exit__() for sync in self.syncs]
                picam2.allocator.release(self.request.buffers)
                picam2._outstanding.remove(self)
                self.request = None
                self.config = {}

    def make_buffer(self, name: str) -> np.ndarray:
        if self.config.get(name) is None:
            raise RuntimeError(f"Stream {name!r} is not defined")
        with _MappedBuffer(self, name, write=False) as b:
            return np.array(b, dtype=np.uint8)  # a copy

    def get_metadata(self) -> dict[str, Any]:
        assert self.request is not None
        return dict(self.request.metadata)

    def make_array(self, name: str) -> np.ndarray:
        with MappedArray(self, name) as m:
            return np.copy(m.array)


class MappedArray:
    """The zero-copy view: `np.array(mmap, copy=False)`, valid while the request is held."""

    def __init__(self, request: CompletedRequest, stream: str, reshape: bool = True, write: bool = True) -> None:
        self.__request, self.__stream, self.__reshape = request, stream, reshape
        self.__buffer = _MappedBuffer(request, stream, write=write)
        self.__array = None

    def __enter__(self) -> MappedArray:
        b = self.__buffer.__enter__()
        array = np.array(b, copy=False, dtype=np.uint8)
        if self.__reshape:
            config = self.__request.config[self.__stream]
            w, h = config["size"]
            array = array.reshape((h * 3 // 2, config["stride"]))  # YUV420 in _make_array_shared
        self.__array = array
        return self

    def __exit__(self, *exc) -> None:
        if self.__array is not None:  # AttributeError the second time: the real one deletes it
            del self.__array
        self.__buffer.__exit__(*exc)

    @property
    def array(self):
        return self.__array


def install(monkeypatch) -> World:
    """Put this module in place of `picamera2` and `libcamera` for one test; a fresh World each time."""
    global WORLD
    WORLD = World()
    _ACQUIRED.clear()
    for leftover in _CM.cameras.values():  # a camera an earlier test left open: no close at exit
        atexit.unregister(leftover.close)
    _CM.cameras.clear()
    _MMAPS[:] = [m for m in _MMAPS if not m.closed]
    module = types.ModuleType("picamera2")
    for name in ("Picamera2", "CompletedRequest", "MappedArray", "TimeoutError", "CancelledError"):
        setattr(module, name, globals()[name])
    libcamera = types.ModuleType("libcamera")
    libcamera.ColorSpace, libcamera.Transform = ColorSpace, Transform
    monkeypatch.setitem(sys.modules, "picamera2", module)
    monkeypatch.setitem(sys.modules, "libcamera", libcamera)
    return WORLD


NUMPY_MISMATCH = ("numpy.dtype size changed, may indicate binary incompatibility. "
                  "Expected 96 from C header, got 88 from PyObject")


def install_numpy_mismatch(monkeypatch, tmp_path) -> None:
    """Raspberry Pi OS's picamera2 importing its simplejpeg (built for numpy 1.24) under numpy 2.

    The import chain and the message are the ones in picamera2 issues #1088 and #1211:
    picamera2/__init__ -> picamera2.py -> encoders -> jpeg_encoder -> simplejpeg._jpeg raises.
    """
    (tmp_path / "picamera2").mkdir()
    (tmp_path / "picamera2" / "__init__.py").write_text("import simplejpeg\n")
    (tmp_path / "simplejpeg").mkdir()
    (tmp_path / "simplejpeg" / "__init__.py").write_text(f"raise ValueError({NUMPY_MISMATCH!r})\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in ("picamera2", "simplejpeg"):
        monkeypatch.delitem(sys.modules, name, raising=False)
