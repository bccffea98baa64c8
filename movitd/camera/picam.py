"""The Pi camera v1 (OV5647) through picamera2/libcamera, with the exposure held by hand.

Exposure, gain and frame duration go into the configuration's controls so the very first frame
is already at the budgeted exposure (auto exposure never runs). Each frame's image is the Y plane
of the YUV420 main stream, viewed in place in the camera's buffer (rows are padded to the ISP's
stride); the request stays checked out until `Frame.release()`, and what the sensor applied
(exposure, gain, timestamp) is read from that request's metadata.

Timestamps: on the Raspberry Pi, `SensorTimestamp` is the frame-start interrupt, i.e. when the
first row has finished exposing and starts to be read out (picamera2 itself takes
`SensorTimestamp - ExposureTime` as the start of exposure), on CLOCK_MONOTONIC (libcamera documents
CLOCK_BOOTTIME, but the Pi pipeline stamps V4L2 buffers with the monotonic clock; libcamera bug
254). The middle of the exposure of the middle row is that minus half the exposure plus half
the rolling-shutter readout.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from ..config import CameraConfig
from .base import CameraError, Frame
from .modes import select_mode

log = logging.getLogger(__name__)

BUFFERS = 4  # one being processed, one completed waiting, two being filled


def to_monotonic_ns(sensor_ns: int) -> int:
    """SensorTimestamp on CLOCK_MONOTONIC, whichever of MONOTONIC/BOOTTIME libcamera used."""
    mono = time.monotonic_ns()
    boot = time.clock_gettime_ns(time.CLOCK_BOOTTIME)
    if abs(sensor_ns - boot) < abs(sensor_ns - mono):
        return sensor_ns - (boot - mono)
    return sensor_ns


class PiCamera:
    """camera.backend: picamera2."""

    def __init__(self, cam_cfg: CameraConfig, exposure_us: int, camera_num: int = 0):
        self.cfg = cam_cfg
        self.mode = select_mode(cam_cfg.mode, cam_cfg.fps)  # ModeError before any hardware is touched
        self.camera_num = camera_num
        self.exposure_us = int(exposure_us)
        self.gain = float(cam_cfg.gain)
        w, h = self.mode.size
        self.description = f"OV5647 {w}x{h} @ {cam_cfg.fps:g} fps (picamera2)"
        self._cam: Any = None
        self._mapped_array: Any = None
        self._outstanding: dict[int, Any] = {}  # seq -> release function of frames not yet released
        self._seq = 0
        self.release_wait_s = 0.5  # how long close() waits for a frame being tracked

    # --- lifecycle -----------------------------------------------------------------------------
    def open(self) -> None:
        if self._cam is not None:
            return
        try:
            from picamera2 import MappedArray, Picamera2
        except ImportError as e:
            raise CameraError(
                f"picamera2 is not importable ({e}); on Raspberry Pi OS install python3-picamera2 with "
                f"apt and create the venv with --system-site-packages (see hw/README.md)") from None
        self._mapped_array = MappedArray
        try:
            cam = Picamera2(self.camera_num)
        except Exception as e:
            raise CameraError(f"cannot open Pi camera {self.camera_num}: {e} "
                              f"(check the cable and `rpicam-hello --list-cameras`)") from e
        try:
            model = cam.camera_properties.get("Model")
            if model != "ov5647":
                log.warning("camera %d is %r, not the OV5647 whose mode limits movitd checks", self.camera_num, model)
            w, h = self.mode.size
            config = cam.create_video_configuration(
                main={"size": (w, h), "format": "YUV420"},
                controls=self._controls(self.exposure_us, self.gain) | {"FrameDurationLimits": self._frame_us()},
                buffer_count=BUFFERS,
                sensor={"output_size": (w, h), "bit_depth": 10},
            )
            cam.configure(config)
            main = cam.stream_configuration("main")
            if tuple(main["size"]) != (w, h) or main["format"] != "YUV420":
                raise CameraError(f"camera configured {main['format']} {main['size']}, not YUV420 {(w, h)}")
            sensor = cam.camera_configuration().get("sensor") or {}
            if sensor.get("output_size") is not None and tuple(sensor["output_size"]) != (w, h):
                raise CameraError(f"sensor chose mode {sensor['output_size']}, not {w}x{h}")
            self._stride = int(main["stride"])
            cam.start()
        except Exception as e:
            _quietly_close(cam)
            if isinstance(e, CameraError):
                raise
            raise CameraError(f"cannot start Pi camera: {e}") from e
        self._cam = cam
        self._seq = 0
        log.info("%s: exposure %d us, gain %.2f, Y stride %d", self.description, self.exposure_us, self.gain, self._stride)

    def close(self) -> None:
        """Stop and release the camera, once the frames still checked out are back. Safe to repeat.

        The tracker may be reading a frame right now (a zero-copy view into a camera buffer):
        give it `release_wait_s` to finish before its buffer is taken back.
        """
        deadline = time.monotonic() + self.release_wait_s
        while self._outstanding and time.monotonic() < deadline:
            time.sleep(0.002)
        for seq, release in list(self._outstanding.items()):
            log.warning("Pi camera closing with frame %d still held; taking its buffer back", seq)
            release()
        cam, self._cam = self._cam, None
        if cam is not None:
            _quietly_close(cam)

    # --- frames --------------------------------------------------------------------------------
    def read(self) -> Frame:
        cam = self._cam
        if cam is None:
            raise CameraError("Pi camera is not open")
        try:
            request = cam.capture_request(wait=self.cfg.timeout_s)
        except TimeoutError:
            raise CameraError(f"no frame from the Pi camera for {self.cfg.timeout_s:g} s "
                              f"(cable, power, or 'frontend has timed out')") from None
        except Exception as e:
            raise CameraError(f"Pi camera capture failed: {e}") from e
        try:
            md = request.get_metadata()
            mapped = self._mapped_array(request, "main", reshape=True, write=False)
            w, h = self.mode.size
            y_plane = mapped.__enter__().array[:h, :w]  # a view: rows `stride` bytes apart
        except Exception as e:
            request.release()
            raise CameraError(f"Pi camera frame unreadable: {e}") from e
        seq = self._seq
        self._seq += 1

        def release() -> None:
            if self._outstanding.pop(seq, None) is None:
                return  # released already (by close(), or twice)
            try:
                mapped.__exit__(None, None, None)
            finally:
                request.release()

        self._outstanding[seq] = release
        exposure_us = int(md["ExposureTime"])
        t_mid = (to_monotonic_ns(int(md["SensorTimestamp"])) - exposure_us * 500
                 + int(self.mode.readout_us * 500))
        return Frame(y_plane, seq, t_mid, exposure_us, float(md["AnalogueGain"]), None, release)

    def set_exposure(self, exposure_us: int, gain: float) -> None:
        """Takes effect a few frames later (libcamera pipelines controls); kept for reopens."""
        self.exposure_us, self.gain = int(exposure_us), float(gain)
        if self._cam is not None:
            try:
                self._cam.set_controls(self._controls(self.exposure_us, self.gain))
            except Exception as e:
                raise CameraError(f"cannot set exposure: {e}") from e

    # --- helpers -------------------------------------------------------------------------------
    def _frame_us(self) -> tuple[int, int]:
        period = int(round(1e6 / self.cfg.fps))
        return (period, period)

    def _controls(self, exposure_us: int, gain: float) -> dict[str, Any]:
        lo, hi = self.mode.exposure_range_us(self.cfg.fps)
        exposure = int(min(max(exposure_us, lo), hi))
        if exposure != exposure_us:
            log.warning("exposure %d us outside %.0f..%.0f us at %g fps; using %d us",
                        exposure_us, lo, hi, self.cfg.fps, exposure)
        return {"AeEnable": False, "ExposureTime": exposure, "AnalogueGain": float(gain)}


def _quietly_close(cam: Any) -> None:
    """Close whatever state the camera is in; after a timeout picamera2 wants its jobs flushed first."""
    for step in ("cancel_all_and_flush", "stop", "close"):
        try:
            getattr(cam, step)()
        except Exception as e:  # a dead camera may fail to stop; closing must still finish
            log.warning("Pi camera %s failed: %s", step, e)
