"""Camera intrinsics: OpenCV FileStorage files in and out, and a nominal OV5647 for when there is none.

A calibration is tied to an image size; using it at another size scales the focal lengths and
principal point (valid for binned or scaled modes of the same field of view, not for crops).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


class CalibrationError(ValueError):
    """A calibration file that cannot be used, with the file named."""


@dataclass(frozen=True)
class CameraCalibration:
    camera_matrix: np.ndarray  # 3x3 float64
    dist_coeffs: np.ndarray  # 1xN float64, OpenCV order (k1 k2 p1 p2 k3 ...)
    size: tuple[int, int]  # (width, height) the intrinsics belong to
    rms_px: float | None = None
    source: str = "nominal"

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    def scaled(self, size: tuple[int, int]) -> CameraCalibration:
        """The same lens at another resolution of the same field of view (binning, scaling)."""
        if tuple(size) == tuple(self.size):
            return self
        sx, sy = size[0] / self.size[0], size[1] / self.size[1]
        if abs(sx - sy) > 0.01 * max(sx, sy):
            raise CalibrationError(
                f"{self.source}: calibrated at {self.size[0]}x{self.size[1]}, cannot be scaled to "
                f"{size[0]}x{size[1]} (different aspect ratio: a cropped mode needs its own calibration)")
        k = self.camera_matrix.copy()
        k[0, :] *= sx
        k[1, :] *= sy
        return CameraCalibration(k, self.dist_coeffs, (int(size[0]), int(size[1])), self.rms_px, self.source)


def undistort_points(pts: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray, criteria: tuple,
                     new_matrix: np.ndarray | None = None) -> np.ndarray:
    """Distorted pixels (n, 1, 2) -> ideal pixels of `new_matrix` (default: the same camera matrix),
    iterated to `criteria`.

    OpenCV 4 takes the criteria in undistortPointsIter and OpenCV 5 in undistortPoints (which has
    no such argument in 4, nor 5 the Iter function). The Pi's pinned OpenCV (< 4.12, pyproject's
    `pi` extra) is the former, a current PyPI install the latter: both must work.
    """
    p = camera_matrix if new_matrix is None else new_matrix
    if hasattr(cv2, "undistortPointsIter"):
        return cv2.undistortPointsIter(pts, camera_matrix, dist_coeffs, None, p, criteria)
    return cv2.undistortPoints(pts, camera_matrix, dist_coeffs, None, None, p, criteria)


def nominal_ov5647(size: tuple[int, int] = (1296, 972)) -> CameraCalibration:
    """Pi camera v1 from its datasheet (f = 3.6 mm, 1.4 µm pixels, 2592x1944): good to a few %.

    Real work should use `movitd calibrate-camera`; this is what the simulated camera and a fresh
    install use until then. 1920x1080 is a centre crop of the sensor, the other modes bin it.
    """
    w, h = size
    f_full = 3.6 / 1.4e-3  # 2571 px at full resolution
    scale = 1.0 if (w, h) == (1920, 1080) else w / 2592.0
    f = f_full * scale
    k = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    dist = np.array([[0.12, -0.25, 0.0, 0.0, 0.0]])
    return CameraCalibration(k, dist, (int(w), int(h)), None, f"nominal OV5647 {w}x{h}")


def _first_line(e: BaseException) -> str:
    """OpenCV's own words, without its source path: 'bad.yml(2): Missing , between the elements'."""
    cause = e.__cause__ or e.__context__ or e
    text = str(cause).strip().splitlines()[0] if str(cause).strip() else type(cause).__name__
    return text.split(" in function ", 1)[-1].strip("'") if " in function " in text else text


def load(path: str | Path) -> CameraCalibration:
    """Read `camera_matrix`, `distortion_coefficients`, `image_width`, `image_height`."""
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"{p}: calibration file not found")
    # OpenCV reports a file it cannot parse as cv2.error, or (5.x, from the constructor) as a
    # SystemError wrapping it; a node of the wrong type fails only when it is read
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:
        raise CalibrationError(f"{p}: not an OpenCV FileStorage file ({_first_line(e)})") from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{p}: not an OpenCV FileStorage file")
        k = fs.getNode("camera_matrix").mat()
        d = fs.getNode("distortion_coefficients").mat()
        w = fs.getNode("image_width").real()
        h = fs.getNode("image_height").real()
        rms = fs.getNode("rms").real() if not fs.getNode("rms").empty() else None
        if rms is None and not fs.getNode("avg_reprojection_error").empty():
            rms = fs.getNode("avg_reprojection_error").real()
    except (cv2.error, SystemError) as e:
        raise CalibrationError(f"{p}: unreadable calibration ({_first_line(e)})") from None
    finally:
        fs.release()
    if k is None or k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(f"{p}: camera_matrix missing or not a valid 3x3 matrix")
    if d is None or d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise CalibrationError(f"{p}: distortion_coefficients missing or not 4, 5, 8, 12 or 14 values")
    if not (w > 0 and h > 0):
        raise CalibrationError(f"{p}: image_width / image_height missing")
    return CameraCalibration(k.astype(np.float64), d.reshape(1, -1).astype(np.float64),
                             (int(w), int(h)), rms, str(p))


def save(cal: CameraCalibration, path: str | Path) -> None:
    """Write in the layout `load` reads (and OpenCV's own calibration samples write)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_width", int(cal.size[0]))
        fs.write("image_height", int(cal.size[1]))
        fs.write("camera_matrix", cal.camera_matrix)
        fs.write("distortion_coefficients", cal.dist_coeffs)
        if cal.rms_px is not None:
            fs.write("rms", float(cal.rms_px))
    finally:
        fs.release()


def for_camera(calibration_path: Path | None, mode: tuple[int, int]) -> CameraCalibration:
    """The calibration a configured camera runs with: the file, scaled to the sensor mode, or nominal."""
    if calibration_path is None:
        return nominal_ov5647(mode)
    return load(calibration_path).scaled(mode)
