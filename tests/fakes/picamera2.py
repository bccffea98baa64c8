"""A stand-in for `picamera2` 0.3.38 and the bits of `libcamera` (0.5) that movitd touches.

Read from picamera2 0.3.38's own source (`pip download --no-deps picamera2==0.3.38`) and from
Raspberry Pi's libcamera (src/ipa/rpi/common/ipa_base.cpp, src/libcamera/pipeline/rpi/), and
copied where movitd's behaviour depends on it:

- `Picamera2.__init__` (picamera2.py) opens its notify pipe with `os.pipe2` *before* it asks
  `global_camera_info()` whether the camera exists, or acquires it; when either fails it raises,
  `is_open` stays False, and `close()` (also run by `__del__`) returns early without closing the
  pipe. Real fds here: the write end leaks, the read end (an `os.fdopen` file) goes with the
  garbage collector, exactly as on the Pi.
- `create_video_configuration` (picamera2.py) picks `ColorSpace.Smpte170m()` below 1280x720 and
  `ColorSpace.Rec709()` from 1280x720 up when `colour_space` is None; both are limited range, and
  then the Y plane holds 16..235 (`_frame` below). `configure_` writes back the colour space
  via `utils.colour_space_from_libcamera`, which matches on primaries and transfer function only;
  the range libcamera really chose is in `libcamera_config.at(0).color_space`.
- `configure_` fills each stream's `stride` and `framesize` from libcamera: the bcm2835 ISP pads
  rows to 64 bytes (1296-wide Y rows are 1344 bytes apart).
- The request loop: `start_` queues `buffer_count` requests; each sensor frame completes the
  oldest queued one (no request queued: the frame is dropped, as `CameraData::handleStreamBuffer`
  recycles it); `process_requests` keeps at most one completed request waiting and runs the job
  list in order; `capture_request` is `dispatch_functions([wait_for_timestamp_, capture_request_])`.
  A `wait=` that runs out raises `TimeoutError` from `Job.get_result` (job.py) and **leaves the
  job queued**: it takes the next frame, which nobody releases, and a later `stop()` (dispatched
  with `wait=True` behind it) waits for it. `cancel_all_and_flush` cancels the queued jobs.
  Sensor time is simulated: frames happen when someone waits for one (or `elapse(n)`), except
  that a wait with every buffer held blocks in real time until another thread releases one.
- `CompletedRequest.release` (request.py): reference counted, a negative count raises; at zero,
  if the camera still runs (same `stop_count`), the request is re-queued **carrying the controls
  set since the last re-queue** (`picam2.controls`, then reset). The sensor applies them
  `CONTROL_DELAY` frames after that request is dequeued (the OV5647 helper's exposure and gain
  delays are 2 frames): a `set_controls` shows in the metadata several frames later, never on
  the next frame.
- `MappedArray.__exit__` deletes its array attribute, so a second `__exit__` raises
  AttributeError; `MappedArray.array` is a view of the request's own buffer (no copy).
- Metadata as `IpaBase::reportMetadata` and `CameraData::fillRequestMetadata` fill it in
  libcamera 0.5: `SensorTimestamp` (ns), `FrameWallClock` (µs), `ExposureTime` (whole rows),
  `AnalogueGain` (1/16 steps, rounded down like `CamHelperOv5647::gainCode`), `DigitalGain`
  (what the ISP adds to make up the rounding), `FrameDuration`, `AeState` (Idle when exposure
  and gain are manual), `Lux`, `ColourGains`, `ColourTemperature`, `SensorBlackLevels`,
  `FocusFoM`, `ColourCorrectionMatrix`, `ScalerCrop`. No `AeLocked` (gone in 0.5), and no
  sensor frame counter: libcamera's Request.sequence counts requests, not sensor frames.

Install into `sys.modules` (as `picamera2` and `libcamera`) with `install(monkeypatch)`.
"""

from __future__ import annotations

import collections
import os
import sys
import threading
import time
import types
from concurrent.futures import CancelledError, Future, TimeoutError  # noqa: F401  (re-exported by install(), as picamera2 does)
from functools import partial
from typing import Any

import numpy as np

# rpicam-hello --list-cameras on a Pi camera v1 (OV5647): mode size, fps, crop, row time in µs.
_MODES = [
    ((640, 480), 58.92, (16, 0, 2560, 1920), 33.673),
    ((1296, 972), 43.25, (0, 0, 2592, 1944), 23.216),
    ((1920, 1080), 30.62, (348, 434, 1928, 1080), 29.584),
    ((2592, 1944), 15.63, (0, 0, 2592, 1944), 32.503),
]
CONTROL_DELAY = 2  # frames from a request's dequeue to the sensor using its controls (ov5647 helper)
_ACQUIRED: set[int] = set()  # camera numbers held by a live Picamera2 (libcamera's exclusive acquire)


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
        self.stall = False  # no frames arrive (cable out, "frontend has timed out")
        self.fail_on_open = 0  # the next N Picamera2() constructions fail to acquire the camera
        self.clock_ns = 10_000_000_000  # SensorTimestamp of the next frame (CLOCK_MONOTONIC)
        self.timeouts: list[Any] = []  # every wait=/timeout= given to capture_request / wait
        self.isp_colour_space: ColorSpace | None = None  # what libcamera's validate() turns any request into
        self.scene_gain = 1.0  # brightness of the simulated scene per unit of exposure x total gain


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
    """job.py's Job, line for line where it matters: a Future, a list of functions, cancel()."""

    def __init__(self, functions, signal_function=None) -> None:
        self._functions = list(functions)
        self._future: Future = Future()
        self._future.set_running_or_notify_cancel()
        self._result = None

    def execute(self) -> bool:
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

    def get_result(self, timeout=None):
        return self._future.result(timeout=timeout)

    def cancel(self) -> None:
        self._future.set_exception(CancelledError())

    def done(self) -> bool:
        return self._future.done()


class _Request:
    """A libcamera.Request with its buffers (allocated once per configure, like the DMA heap's)."""

    def __init__(self, buffers: dict[str, np.ndarray]) -> None:
        self.buffers = buffers
        self.controls: dict[str, Any] = {}
        self.metadata: dict[str, Any] = {}


class Picamera2:
    def __init__(self, camera_num=0, verbose_console=None, tuning=None, allocator=None):
        WORLD.constructed += 1
        self.notifyme_r, self.notifyme_w = os.pipe2(os.O_NONBLOCK)
        self.notifymeread = os.fdopen(self.notifyme_r, "rb")
        self._preview = None
        self.is_open = False
        if camera_num >= len(self.global_camera_info()):
            raise RuntimeError(
                f'No camera number {camera_num} found - use "rpicam-hello --list-cameras" to check connected cameras')
        if WORLD.fail_on_open > 0 or camera_num in _ACQUIRED:
            # libcamera: "Failed to acquire camera: Device or resource busy", re-raised by __init__.
            WORLD.fail_on_open = max(0, WORLD.fail_on_open - 1)
            raise RuntimeError("Camera __init__ sequence did not complete.")
        _ACQUIRED.add(camera_num)
        self.camera_idx = camera_num
        self.camera = object()  # libcamera.Camera; None once closed
        self.lock = threading.RLock()  # picamera2's self.lock and request_lock, as one
        self.camera_config: dict[str, Any] = {}
        self.libcamera_config: Any = {}
        self.started = False
        self.stop_count = 0
        self.configure_count = 0
        self.log: list[tuple[str, Any]] = []  # (call, argument) in order, for the tests
        self.controls = _Controls(self)
        self.completed_requests: list[CompletedRequest] = []
        self._job_list: list[Job] = []
        self._outstanding: list[CompletedRequest] = []  # ref_count > 0
        self._queue: collections.deque[_Request] = collections.deque()  # queued to libcamera
        self._scheduled: list[tuple[int, dict]] = []  # (sensor frame, controls) in flight to the sensor
        self._released = threading.Condition(self.lock)
        self.sensor_frames = 0  # frames the sensor produced since start, dropped ones included
        self.sensor_modes_: list[dict] | None = None
        self.is_open = True
        WORLD.instances.append(self)

    def __del__(self):
        try:
            self.close()
        except Exception:  # what Python prints as "Exception ignored in __del__"
            pass

    @staticmethod
    def global_camera_info() -> list[dict[str, Any]]:
        WORLD.info_calls += 1
        return [{"Model": "ov5647", "Location": 2, "Rotation": 0, "Num": i,
                 "Id": f"/base/soc/i2c0mux/i2c@1/ov5647@3{6 + i}"} for i in range(WORLD.cameras)]

    # --- what libcamera advertises for the OV5647 ----------------------------------------------
    @property
    def camera_properties(self) -> dict[str, Any]:
        return {"Model": "ov5647", "PixelArraySize": (2592, 1944), "ColorFilterArrangement": 2,
                "Location": 2, "Rotation": 0}

    @property
    def camera_controls(self) -> dict[str, tuple[Any, Any, Any]]:
        return {"AeEnable": (False, True, True), "ExposureTimeMode": (0, 1, 0), "AnalogueGainMode": (0, 1, 0),
                "AwbEnable": (False, True, None), "ExposureTime": (130, 969249, 20000),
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
                "exposure_limits": (int(4 * line_us), 969249)})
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
        streams = {}
        for name in ("main", "lores"):
            if config.get(name) is None:
                continue
            s = dict(config[name])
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
        sensor = config.get("sensor") or {}
        wanted = tuple(sensor.get("output_size", config["main"]["size"]))
        size, _, _, line_us = min(_MODES, key=lambda m: abs(m[0][0] - wanted[0]) + abs(m[0][1] - wanted[1]))
        config["sensor"] = {"bit_depth": sensor.get("bit_depth", 10), "output_size": size}
        self._mode_size, self._line_us = size, line_us
        self._range = chosen.range
        self.camera_config = config
        self.controls = _Controls(self, config["controls"])
        self._buffers = [{n: np.zeros(s["framesize"], np.uint8) for n, s in streams.items()}
                         for _ in range(config["buffer_count"])]
        self.configure_count += 1
        self.log.append(("configure", config))

    def camera_configuration(self) -> dict[str, Any]:
        return self.camera_config

    def stream_configuration(self, name="main") -> dict[str, Any]:
        return self.camera_config[name]

    def set_controls(self, controls) -> None:
        """Delivered with the next request that gets submitted (re-queued), as the real one says."""
        with self.lock:
            self.controls.set_controls(controls)
        self.log.append(("set_controls", dict(controls)))

    # --- running ---------------------------------------------------------------------------------
    def start(self, config=None, show_preview=False) -> None:
        if config is not None:
            self.configure(config)
        if not self.camera_config:
            raise RuntimeError("Camera has not been configured")
        if show_preview is not None and self._preview is None:
            self._preview = "NullPreview"  # start_preview(False): the event loop thread
        if self.started:
            return
        with self.lock:
            self.applied = self._sensor_state(self.controls.make_dict())  # camera.start(controls)
            self.controls = _Controls(self)
            self._queue = collections.deque(_Request(b) for b in self._buffers)
            self._scheduled = []
            self.sensor_frames = 0
            self.started = True
        self.log.append(("start", dict(self.applied)))

    def stop(self) -> None:
        """With the event loop running, stop is a job queued behind any other (dispatch_functions)."""
        if not self.started:
            return
        if self._preview is not None:
            job = self._dispatch([self.stop_], immediate=True)
            self._run_until(job, None, what="stop()")
        else:
            self.stop_()

    def stop_(self, request=None):
        with self.lock:
            if self.started:
                self.stop_count += 1
                self._queue.clear()  # libcamera cancels the queued requests
                self.started = False
                while self.completed_requests:
                    self.completed_requests.pop(0).release()
                self.log.append(("stop", None))
        return (True, None)

    def close(self) -> None:
        if self._preview:
            self._preview = None  # stop_preview(): the event loop ends, stop() now runs directly
        if not self.is_open:
            return
        self.stop()
        _ACQUIRED.discard(self.camera_idx)
        self.is_open = False
        self.camera = None
        self.camera_config = {}
        self.notifymeread.close()
        os.close(self.notifyme_w)
        self.log.append(("close", None))

    def cancel_all_and_flush(self) -> None:
        with self.lock:
            for job in self._job_list:
                job.cancel()
            self._job_list = []
        self.log.append(("cancel_all_and_flush", None))

    # --- requests --------------------------------------------------------------------------------
    def capture_request(self, wait=None, signal_function=None, flush=None):
        WORLD.timeouts.append(wait)
        if flush is True:
            flush = time.monotonic_ns()
        job = self._dispatch([partial(self._wait_for_timestamp_, flush), self._capture_request_])
        if wait is False or (wait is None and signal_function is not None):
            return job
        return self.wait(job, None if wait in (None, True) else wait, record=False)

    def wait(self, job: Job, timeout=None, record=True):
        if record:
            WORLD.timeouts.append(timeout)
        self._run_until(job, timeout, what="capture_request()")
        return job.get_result(timeout=0)

    def elapse(self, frames: int) -> None:
        """The sensor delivers `frames` frames while nobody asks (the tracker is busy elsewhere)."""
        for _ in range(frames):
            self._sensor_frame()

    @property
    def held(self) -> list[CompletedRequest]:
        """Requests handed out (to the application, or to a job nobody collects), not yet released."""
        with self.lock:
            return [r for r in self._outstanding if r not in self.completed_requests]

    def _dispatch(self, functions, immediate=False) -> Job:
        with self.lock:
            only_job = not self._job_list
            job = Job(functions)
            self._job_list.append(job)
            if only_job and (self.completed_requests or immediate):
                self._process_requests([])
        return job

    def _run_until(self, job: Job, timeout, what: str) -> None:
        """Let sensor frames happen until `job` is done or `timeout` (s) of sensor time has passed."""
        period_s = self._frame_us() / 1e6
        frames = 1000 if timeout is None else max(1, int(timeout / period_s))
        deadline = None if timeout is None else time.monotonic() + timeout
        for _ in range(frames):
            if job.done():
                return
            if not self.started or WORLD.stall:
                break  # no frame will come
            with self.lock:
                if not self._queue and self._outstanding:  # all buffers held: only a release helps
                    left = 0.0 if deadline is None else deadline - time.monotonic()
                    if left <= 0 or not self._released.wait(left):
                        break
            self._sensor_frame()
        if not job.done() and timeout is None:
            raise AssertionError(f"{what} would wait forever here: no frame can complete its job")

    def _wait_for_timestamp_(self, timestamp_ns):
        if not timestamp_ns:
            return (True, None)
        while self.completed_requests:
            md = self.completed_requests[0].get_metadata()
            if md["SensorTimestamp"] - 1000 * md["ExposureTime"] >= timestamp_ns:
                return (True, None)
            self.completed_requests.pop(0).release()
        return (False, None)

    def _capture_request_(self):
        if not self.completed_requests:
            return (False, None)
        return (True, self.completed_requests.pop(0))

    def _process_requests(self, requests: list[CompletedRequest]) -> None:
        """picamera2.process_requests, less the preview and encoders."""
        finished = []
        with self.lock:
            for req in requests:
                req.acquire()
            self.completed_requests += requests
            while self._job_list:
                if self._job_list[0].execute():
                    finished.append(self._job_list.pop(0))
                else:
                    break
            for req in requests:
                req.release()
            while len(self.completed_requests) > 1:  # _max_queue_len with queue=True
                self.completed_requests.pop(0).release()
        for job in finished:
            job.signal()

    def _requeue(self, request: _Request) -> None:
        """CompletedRequest.release at ref_count 0: reuse, attach the pending controls, queue."""
        request.controls = self.controls.make_dict()
        self.controls = _Controls(self)
        self._queue.append(request)
        self._released.notify_all()

    # --- the sensor ------------------------------------------------------------------------------
    def _frame_us(self) -> float:
        limits = getattr(self, "applied", None) or {}
        lines = int(limits.get("frame_us", 33333) / self._line_us)
        return max(lines, self._mode_size[1] + 24) * self._line_us

    def _sensor_state(self, controls: dict) -> dict:
        """What the sensor runs with for these controls: whole rows, 1/16 gain steps (rounded down)."""
        state = dict(getattr(self, "applied", None) or {"ExposureTime": 20000, "AnalogueGain": 1.0,
                                                         "frame_us": 33333})
        state.update({k: v for k, v in controls.items() if k in ("ExposureTime", "AnalogueGain")})
        if "FrameDurationLimits" in controls:
            state["frame_us"] = controls["FrameDurationLimits"][0]
        return state

    def _sensor_frame(self) -> None:
        with self.lock:
            if not self.started or WORLD.stall:
                return
            k = self.sensor_frames
            self.sensor_frames += 1
            due = [c for at, c in self._scheduled if at <= k]
            self._scheduled = [(at, c) for at, c in self._scheduled if at > k]
            for c in due:
                self.applied = self._sensor_state(c)
            ts = WORLD.clock_ns
            frame_us = self._frame_us()
            WORLD.clock_ns += int(frame_us * 1000)
            if not self._queue:
                return  # no request waiting: the pipeline recycles this frame
            request = self._queue.popleft()
            if request.controls:
                self._scheduled.append((k + CONTROL_DELAY, request.controls))
            self._fill(request, ts, frame_us)
            completed = CompletedRequest(self, request)
        self._process_requests([completed])

    def _fill(self, request: _Request, ts: int, frame_us: float) -> None:
        line = self._line_us
        want_exposure = self.applied["ExposureTime"]
        want_gain = self.applied["AnalogueGain"]
        exposure = max(4, int(want_exposure / line)) * line
        gain = max(16, int(want_gain * 16)) / 16
        digital = max(1.0, want_exposure * want_gain / (exposure * gain))
        level = WORLD.scene_gain * exposure * gain * digital / 4780 / 2  # 1.0 at 4.78 ms and gain 2
        for name, buf in request.buffers.items():
            s = self.camera_config[name]
            (w, h), stride = s["size"], s["stride"]
            buf[:] = 0xEE  # padding bytes: a stride bug shows as 0xEE
            y = buf[: stride * h].reshape(h, stride)
            scene = (np.arange(w)[None, :] * (1296 / w) + np.arange(h)[:, None] * (972 / h) + self.sensor_frames)
            full = np.clip((scene % 256) * level, 0, 255)
            if self._range == ColorSpace.Range.Limited:
                full = 16 + full * (219 / 255)
            y[:, :w] = np.rint(full).astype(np.uint8)
            buf[stride * h:] = 128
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


class CompletedRequest:
    def __init__(self, picam2: Picamera2, request: _Request) -> None:
        self.picam2 = picam2
        self.request: _Request | None = request
        self.ref_count = 1
        self.stop_count = picam2.stop_count
        self.configure_count = picam2.configure_count
        self.config = picam2.camera_config.copy()
        self.mapped = 0  # MappedArray contexts currently open on this request
        picam2._outstanding.append(self)

    def acquire(self) -> None:
        with self.picam2.lock:
            if self.ref_count == 0:
                raise RuntimeError("CompletedRequest: acquiring lock with ref_count 0")
            self.ref_count += 1

    def release(self) -> None:
        picam2 = self.picam2
        with picam2.lock:
            self.ref_count -= 1
            if self.ref_count < 0:
                raise RuntimeError("CompletedRequest: lock now has negative ref_count")
            if self.ref_count == 0:
                if picam2.camera and self.stop_count == picam2.stop_count and picam2.started:
                    picam2._requeue(self.request)
                picam2._outstanding.remove(self)
                picam2._released.notify_all()
                self.request = None
                self.config = {}

    def make_buffer(self, name: str) -> np.ndarray:
        if self.config.get(name) is None:
            raise RuntimeError(f"Stream {name!r} is not defined")
        return np.array(self.request.buffers[name], dtype=np.uint8)  # a copy, like the real one

    def get_metadata(self) -> dict[str, Any]:
        assert self.request is not None
        return dict(self.request.metadata)

    def make_array(self, name: str) -> np.ndarray:
        with MappedArray(self, name) as m:
            return np.ascontiguousarray(m.array)


class MappedArray:
    """The zero-copy view: valid only between __enter__ and __exit__, while the request is held."""

    def __init__(self, request: CompletedRequest, stream: str, reshape: bool = True, write: bool = True) -> None:
        assert request.request is not None  # _MappedBuffer
        self.__request, self.__stream, self.__reshape = request, stream, reshape
        self.__buffer = request.request.buffers[stream]
        self.__array = None

    def __enter__(self) -> MappedArray:
        array = self.__buffer  # np.array(b, copy=False): the mapped buffer itself
        if self.__reshape:
            config = self.__request.config[self.__stream]
            w, h = config["size"]
            array = array.reshape((h * 3 // 2, config["stride"]))  # YUV420 in _make_array_shared
        self.__array = array
        self.__request.mapped += 1
        return self

    def __exit__(self, *exc) -> None:
        if self.__array is not None:  # AttributeError the second time: the real one deletes it
            del self.__array
        self.__request.mapped -= 1

    @property
    def array(self):
        return self.__array


def install(monkeypatch) -> World:
    """Put this module in place of `picamera2` and `libcamera` for one test; a fresh World each time."""
    global WORLD
    WORLD = World()
    _ACQUIRED.clear()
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
