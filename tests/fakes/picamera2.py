"""A stand-in for the `picamera2` module (0.3.x) with the real signatures and failure modes.

It mirrors the parts movitd uses, read from picamera2 0.3.38's source: `Picamera2(camera_num)`
acquiring the camera exclusively, `create_video_configuration(...)` returning the same dict
layout, `configure` filling in the stream `stride` (ISP rows are padded to 64 bytes, so
1296-wide Y rows are 1344 bytes apart), controls rejected unless libcamera advertises them,
`start`/`stop`/`close`, `capture_request(wait=..., flush=...)` raising
`concurrent.futures.TimeoutError` when `wait` seconds pass with no frame, `CompletedRequest`
with reference-counted `release()`, `make_array` / `make_buffer` (copies), `get_metadata()`,
and `MappedArray` (the zero-copy view). Like the real sensor it quantises exposure to whole
rows and gain to 1/16, so what the metadata reports differs from what was asked.
Install into `sys.modules["picamera2"]` with `install(monkeypatch)`.
"""

from __future__ import annotations

import sys
import types
from concurrent.futures import CancelledError, TimeoutError
from typing import Any

import numpy as np

# rpicam-hello --list-cameras on a Pi camera v1 (OV5647): mode size, fps, crop, row time in µs.
_MODES = [
    ((640, 480), 58.92, (16, 0, 2560, 1920), 33.673),
    ((1296, 972), 43.25, (0, 0, 2592, 1944), 23.216),
    ((1920, 1080), 30.62, (348, 434, 1928, 1080), 29.584),
    ((2592, 1944), 15.63, (0, 0, 2592, 1944), 32.503),
]
_ACQUIRED: set[int] = set()  # camera numbers held by a live Picamera2 (libcamera's exclusive acquire)


class World:
    """Test-side control of the fake sensor: how many cameras, faults to inject, what was sent."""

    def __init__(self) -> None:
        self.cameras = 1
        self.instances: list[Picamera2] = []
        self.stall = False  # no frames arrive (cable out, "frontend has timed out")
        self.fail_on_open = 0  # the next N Picamera2() constructions fail
        self.clock_ns = 10_000_000_000  # SensorTimestamp of the next frame (CLOCK_MONOTONIC)
        self.timeouts: list[float | None] = []  # every wait= passed to capture_request

    def reset(self) -> None:
        _ACQUIRED.clear()


WORLD = World()


class SensorFormat(str):
    @property
    def bit_depth(self) -> int:
        return 10

    @property
    def unpacked(self) -> str:
        return "SGBRG16"


class Transform:
    def __init__(self, hflip: int = 0, vflip: int = 0) -> None:
        self.hflip, self.vflip = hflip, vflip


class _Controls:
    """The real Controls: only names libcamera advertises are accepted."""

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


class Picamera2:
    def __init__(self, camera_num=0, verbose_console=None, tuning=None, allocator=None):
        self.is_open = False
        if camera_num >= WORLD.cameras:
            raise RuntimeError(
                f'No camera number {camera_num} found - use "rpicam-hello --list-cameras" to check connected cameras')
        if WORLD.fail_on_open > 0:
            WORLD.fail_on_open -= 1
            raise RuntimeError("Camera __init__ sequence did not complete.")
        if camera_num in _ACQUIRED:
            # libcamera: "Failed to acquire camera: Device or resource busy", re-raised by __init__.
            raise RuntimeError("Camera __init__ sequence did not complete.")
        _ACQUIRED.add(camera_num)
        self.camera_idx = camera_num
        self.camera = object()  # libcamera.Camera; None once closed
        self.camera_config: dict[str, Any] = {}
        self.started = False
        self.stop_count = 0
        self.configure_count = 0
        self.log: list[tuple[str, Any]] = []  # (call, argument) in order, for the tests
        self.controls = _Controls(self)
        self.held: list[CompletedRequest] = []  # requests handed out and not yet released
        self.sensor_modes_: list[dict] | None = None
        self._seq = 0
        self.is_open = True
        WORLD.instances.append(self)

    # --- what libcamera advertises for the OV5647 ----------------------------------------------
    @property
    def camera_properties(self) -> dict[str, Any]:
        return {"Model": "ov5647", "PixelArraySize": (2592, 1944), "ColorFilterArrangement": 2,
                "Location": 2, "Rotation": 0}

    @property
    def camera_controls(self) -> dict[str, tuple[Any, Any, Any]]:
        return {"AeEnable": (False, True, None), "AwbEnable": (False, True, None),
                "ExposureTime": (130, 969249, None), "AnalogueGain": (1.0, 63.9375, None),
                "FrameDurationLimits": (16971, 970729, None), "NoiseReductionMode": (0, 4, 0),
                "ColourGains": (0.0, 32.0, None), "ScalerCrop": ((0, 0, 64, 64), (0, 0, 2592, 1944), None),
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
                "format": SensorFormat("SGBRG10_CSI2P"), "unpacked": "SGBRG16", "bit_depth": 10,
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
        lores = None if lores is None else _stream({"format": "YUV420", "size": main["size"], "preserve_ar": False}, lores)
        raw = None if raw is None else _stream({"format": "SGBRG10_CSI2P", "size": main["size"]}, raw,
                                               ["bit_depth", "crop_limits", "exposure_limits", "fps", "unpacked"])
        controls = {"NoiseReductionMode": 1, "FrameDurationLimits": (33333, 33333)} | controls
        config = {"use_case": use_case, "transform": transform, "colour_space": colour_space,
                  "buffer_count": buffer_count, "queue": queue, "main": main, "lores": lores, "raw": raw,
                  "controls": controls, "sensor": sensor}
        if display is not None and config.get(display) is None:
            raise RuntimeError(f"Display stream {display} was not defined")
        config["display"], config["encode"] = display, encode
        return config

    def configure(self, camera_config=None) -> None:
        if self.started:
            raise RuntimeError("Camera must be stopped before configuring")
        config = dict(camera_config)
        main = dict(config["main"])
        if main["format"] not in ("YUV420", "YVU420", "XBGR8888", "XRGB8888", "RGB888", "BGR888"):
            raise RuntimeError("Bad format " + main["format"] + " in stream main")
        w, h = main["size"]
        if w % 2 or h % 2:
            raise RuntimeError("width and height should be even")
        bpp = {"YUV420": 1, "YVU420": 1, "RGB888": 3, "BGR888": 3}.get(main["format"], 4)
        main["stride"] = -(-w * bpp // 64) * 64
        main["framesize"] = main["stride"] * h * 3 // 2 if bpp == 1 else main["stride"] * h
        config["main"] = main
        sensor = config.get("sensor") or {}
        wanted = tuple(sensor.get("output_size", main["size"]))
        size, _, _, line_us = min(_MODES, key=lambda m: abs(m[0][0] - wanted[0]) + abs(m[0][1] - wanted[1]))
        config["sensor"] = {"bit_depth": sensor.get("bit_depth", 10), "output_size": size}
        self._line_us = line_us
        self.camera_config = config
        self.controls = _Controls(self, config["controls"])
        self.configure_count += 1
        self.log.append(("configure", config))

    def camera_configuration(self) -> dict[str, Any]:
        return self.camera_config

    def stream_configuration(self, name="main") -> dict[str, Any]:
        return self.camera_config[name]

    def set_controls(self, controls) -> None:
        self.controls.set_controls(controls)
        self.log.append(("set_controls", dict(controls)))

    # --- running ---------------------------------------------------------------------------------
    def start(self, config=None, show_preview=False) -> None:
        if config is not None:
            self.configure(config)
        if not self.camera_config:
            raise RuntimeError("Camera has not been configured")
        if self.started:
            return
        self.applied = dict(self.controls.values)  # what the sensor starts with
        self.started = True
        self.log.append(("start", dict(self.applied)))

    def stop(self) -> None:
        if not self.started:
            return
        self.stop_count += 1
        self.started = False
        self.log.append(("stop", None))

    def close(self) -> None:
        if not self.is_open:
            return
        self.stop()
        _ACQUIRED.discard(self.camera_idx)
        self.is_open = False
        self.camera = None
        self.camera_config = {}
        self.log.append(("close", None))

    def cancel_all_and_flush(self) -> None:
        self.log.append(("cancel_all_and_flush", None))

    def capture_request(self, wait=None, signal_function=None, flush=None):
        WORLD.timeouts.append(wait)
        if not self.started:
            # The real call queues a job that never completes: it blocks, or times out.
            self._block(wait)
        if WORLD.stall or len(self.held) >= self.camera_config["buffer_count"] - 1:
            self._block(wait)  # no frame comes: cable out, frontend timeout, or all buffers held
        if self.controls.values is not self.applied:
            self.applied.update(self.controls.values)  # set_controls take effect on later frames
        req = CompletedRequest(self, self._frame())
        self.held.append(req)
        return req

    def _block(self, wait) -> None:
        if wait is None or wait is True:
            raise AssertionError("capture_request without a timeout would block forever here")
        raise TimeoutError()

    def _frame(self) -> tuple[bytearray, dict]:
        main = self.camera_config["main"]
        (w, h), stride = main["size"], main["stride"]
        buf = np.full(main["framesize"], 0xEE, np.uint8)  # padding bytes: a stride bug shows as 0xEE
        y = buf[: stride * h].reshape(h, stride)
        y[:, :w] = ((np.arange(w)[None, :] + np.arange(h)[:, None] + self._seq) % 200).astype(np.uint8)
        buf[stride * h:] = 128
        line = self._line_us
        fd = self.applied.get("FrameDurationLimits", (33333, 33333))[0]
        exposure = int(max(4, round(self.applied.get("ExposureTime", 10000) / line)) * line)
        gain = round(self.applied.get("AnalogueGain", 1.0) * 16) / 16
        md = {"SensorTimestamp": WORLD.clock_ns, "ExposureTime": exposure, "AnalogueGain": gain,
              "DigitalGain": 1.0, "FrameDuration": fd, "ColourGains": (1.5, 1.8), "Lux": 400.0,
              "SensorBlackLevels": (4096, 4096, 4096, 4096), "FocusFoM": 1000, "ColourTemperature": 4500,
              "ScalerCrop": (0, 0, 2592, 1944), "AeLocked": False}
        WORLD.clock_ns += fd * 1000
        self._seq += 1
        return buf, md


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
    def __init__(self, picam2: Picamera2, frame: tuple[np.ndarray, dict]) -> None:
        self.picam2 = picam2
        self.ref_count = 1
        self.request = frame  # stands for the libcamera.Request with its buffer and metadata
        self.config = picam2.camera_config.copy()
        self.stop_count = picam2.stop_count
        self.mapped = 0  # MappedArray contexts currently open on this request

    def acquire(self) -> None:
        if self.ref_count == 0:
            raise RuntimeError("CompletedRequest: acquiring lock with ref_count 0")
        self.ref_count += 1

    def release(self) -> None:
        self.ref_count -= 1
        if self.ref_count < 0:
            raise RuntimeError("CompletedRequest: lock now has negative ref_count")
        if self.ref_count == 0:
            if self in self.picam2.held:
                self.picam2.held.remove(self)
            self.request = None
            self.config = {}

    def make_buffer(self, name: str) -> np.ndarray:
        if name != "main":
            raise RuntimeError(f"Stream {name!r} is not defined")
        return np.array(self.request[0], dtype=np.uint8)  # a copy, like the real one

    def get_metadata(self) -> dict[str, Any]:
        assert self.request is not None
        return dict(self.request[1])

    def make_array(self, name: str) -> np.ndarray:
        with MappedArray(self, name) as m:
            return np.ascontiguousarray(m.array)


class MappedArray:
    """The zero-copy view: valid only between __enter__ and __exit__, while the request is held."""

    def __init__(self, request: CompletedRequest, stream: str, reshape: bool = True, write: bool = True) -> None:
        if request.request is None:
            raise AssertionError("MappedArray on a released request")
        self._request, self._stream, self._reshape = request, stream, reshape
        self._array = None

    def __enter__(self) -> MappedArray:
        config = self._request.config[self._stream]
        array = self._request.request[0]
        if self._reshape:
            w, h = config["size"]
            array = array.reshape((h * 3 // 2, config["stride"]))  # YUV420, as _make_array_shared
        self._array = array
        self._request.mapped += 1
        return self

    def __exit__(self, *exc) -> None:
        self._array = None
        self._request.mapped -= 1

    @property
    def array(self):
        return self._array


def install(monkeypatch) -> World:
    """Put this module in place of `picamera2` for one test; a fresh World each time."""
    global WORLD
    WORLD = World()
    _ACQUIRED.clear()
    module = types.ModuleType("picamera2")
    for name in ("Picamera2", "CompletedRequest", "MappedArray", "TimeoutError", "CancelledError"):
        setattr(module, name, globals()[name])
    monkeypatch.setitem(sys.modules, "picamera2", module)
    return WORLD
