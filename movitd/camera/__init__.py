"""Camera backends behind one seam (base.Camera); `open_camera` picks one from the config."""

from __future__ import annotations

from ..calibration import CameraCalibration
from ..config import Config
from .base import Camera, CameraError, EndOfStream, Frame

__all__ = ["Camera", "CameraError", "EndOfStream", "Frame", "make_camera", "row_time_s"]


def make_camera(cfg: Config, calibration: CameraCalibration, exposure_us: int) -> Camera:
    """The configured backend, not yet opened. Imports lazily: picamera2 exists only on the Pi."""
    backend = cfg.camera.backend
    if backend == "synthetic":
        from .synthetic import SyntheticCamera
        return SyntheticCamera(cfg, calibration, exposure_us)
    if backend == "images":
        from .images import ImageFolderCamera
        return ImageFolderCamera(cfg.camera, exposure_us)
    if backend == "opencv":
        from .video import VideoCaptureCamera
        return VideoCaptureCamera(cfg.camera, exposure_us)
    if backend == "picamera2":
        from .picam import PiCamera
        return PiCamera(cfg.camera, exposure_us)
    raise ValueError(f"unknown camera backend {backend!r}")


def row_time_s(cfg: Config) -> float | None:
    """The configured camera's rolling shutter: seconds from one row's exposure to the next's.

    What the tracker takes a moving marker's skew out of its corners with (vision/shutter.py): the
    OV5647's line time in its mode (camera/modes.py; 23.2 us at 1296x972, a readout of 22.6 ms); 0 for
    the simulated camera, which renders every row at one instant (a global shutter: no skew to take
    out); None where it is unknown (a webcam, a recording of one), and the rows are then taken to read
    out over the frame interval, as a streaming sensor nearly does. `camera.row_time_us` overrides it
    (frames replayed from files: the camera that took them).
    """
    if cfg.camera.row_time_us is not None:  # stated (a recording's camera, a global shutter)
        return cfg.camera.row_time_us * 1e-6
    backend = cfg.camera.backend
    if backend == "synthetic":
        return 0.0
    if backend == "picamera2":
        from .modes import ov5647_row_time_s
        return ov5647_row_time_s(cfg.camera.mode)
    return None
