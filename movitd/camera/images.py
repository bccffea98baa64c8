"""Recorded frames as a camera: a folder of images (sorted by name) or a video file.

Used for bench work and by `movitd track`. With `realtime` the frames come at camera.fps like a
live sensor; without it (offline tracking) as fast as they can be decoded. Timestamps are
frame index / fps: on CLOCK_MONOTONIC from the open when paced (so latencies mean something live),
from 0 when not, so that reprocessing a recording twice gives identical records.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from ..config import CameraConfig
from .base import CameraError, EndOfStream, Frame

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


class ImageFolderCamera:
    """camera.backend: images."""

    def __init__(self, cam_cfg: CameraConfig, exposure_us: int | None = 0, realtime: bool = True):
        if cam_cfg.path is None:
            raise CameraError("the images backend needs camera.path (a folder or a video file)")
        self.cfg = cam_cfg
        self.path = Path(cam_cfg.path)
        self.realtime = realtime
        self.exposure_us = int(exposure_us or 0)
        self.gain = 1.0
        self._files: list[Path] | None = None
        self._video: cv2.VideoCapture | None = None
        self._index = 0  # next frame of the source
        self._seq = 0
        self._t0 = 0
        self.description = f"images: {self.path}"

    def open(self) -> None:
        if self.path.is_dir():
            files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise CameraError(f"{self.path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
            self._files = files
            self.description = f"images: {self.path} ({len(files)} frames)"
        elif self.path.is_file():
            video = cv2.VideoCapture(str(self.path))
            if not video.isOpened():
                raise CameraError(f"{self.path}: not a video OpenCV can read")
            self._video = video
            n = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
            self.description = f"video: {self.path} ({n} frames)" if n > 0 else f"video: {self.path}"
        else:
            raise CameraError(f"{self.path}: no such folder or file")
        self._index = 0
        self._seq = 0
        self._t0 = time.monotonic_ns() if self.realtime else 0

    @property
    def frame_count(self) -> int | None:
        """Frames in the source once open (None when a video does not say)."""
        if self._files is not None:
            return len(self._files)
        n = int(self._video.get(cv2.CAP_PROP_FRAME_COUNT)) if self._video is not None else 0
        return n if n > 0 else None

    def read(self) -> Frame:
        if self._files is None and self._video is None:
            raise CameraError(f"{self.description}: not open")
        image = self._next_image()
        if image is None:
            if not self.cfg.loop or self._index == 0:
                raise EndOfStream(self.description)
            self._rewind()
            image = self._next_image()
            if image is None:
                raise EndOfStream(self.description)
        t = self._t0 + int(round(self._seq * 1e9 / self.cfg.fps))
        if self.realtime:
            delay = t - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
        frame = Frame(image, self._seq, t, self.exposure_us, self.gain)
        self._seq += 1
        return frame

    def set_exposure(self, exposure_us: int, gain: float) -> None:
        """Recorded frames cannot be re-exposed; the values are only carried into the records."""
        self.exposure_us, self.gain = int(exposure_us), float(gain)

    def close(self) -> None:
        if self._video is not None:
            self._video.release()
        self._video = None
        self._files = None

    def _rewind(self) -> None:
        self._index = 0
        if self._video is not None:
            self._video.set(cv2.CAP_PROP_POS_FRAMES, 0)

    def _next_image(self) -> np.ndarray | None:
        if self._files is not None:
            if self._index >= len(self._files):
                return None
            path = self._files[self._index]
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise CameraError(f"{path}: cannot be read as an image")
            self._index += 1
            return image
        ok, bgr = self._video.read()
        if not ok:
            return None
        self._index += 1
        if bgr.ndim == 2:
            return bgr
        # Each frame goes to the caller, who may keep it, so a fresh array per frame here.
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
