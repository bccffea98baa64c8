"""Camera backends behind one seam (base.Camera); `open_camera` picks one from the config."""

from __future__ import annotations

from ..calibration import CameraCalibration
from ..config import Config
from .base import Camera, CameraError, EndOfStream, Frame

__all__ = ["Camera", "CameraError", "EndOfStream", "Frame", "make_camera"]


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
