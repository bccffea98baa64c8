"""The model's camera (dissertation 5.3.3): a calibration's pinhole + distortion, and which faces it sees.

Corners are projected with the lens model (eqs 5.4-5.8, cv2.projectPoints), disturbed in the
*distorted* image where the detector measures them, and undistorted exactly as the detector does
before PnP, so the solver gets what it would get from a real frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import calibration as calib
from ..calibration import CameraCalibration, undistort_points
from ..vision.geometry import Face, Pose
from ..vision.pose import view_angle_deg

# ArUco's default minMarkerPerimeterRate (0.03 of the larger image side) as a side length, px
MIN_SIDE_FRACTION = 0.03 / 4.0
# faces seen more obliquely than this are not found reliably (the MoViT border foreshortens to < 1 px)
MAX_VIEW_DEG = 80.0


def c920_table_4_1() -> CameraCalibration:
    """The dissertation's Logitech C920 at 1920x1080 (Table 4.1), for reproducing its figures."""
    k = np.array([[1.38e3, 0.0, 9.53e2], [0.0, 1.38e3, 5.54e2], [0.0, 0.0, 1.0]])
    dist = np.array([[1.05e-1, -1.76e-1, -2.22e-4, 2.85e-3, 0.0]])
    return CameraCalibration(k, dist, (1920, 1080), None, "Logitech C920 1920x1080 (dissertation Table 4.1)")


def camera_for(calibration: str | Path | None, mode: tuple[int, int]) -> CameraCalibration:
    """`c920` (Table 4.1), a calibration file scaled to `mode`, or the nominal OV5647 at `mode`."""
    if calibration == "c920":
        return c920_table_4_1()
    path = Path(calibration) if calibration is not None else None
    try:
        return calib.for_camera(path, mode)
    except SystemError as e:
        # OpenCV 5's FileStorage raises SystemError (its cv2.error as the cause) on a file that
        # does not parse, which calibration.load does not expect
        cause = getattr(e.__cause__, "err", None) or "does not parse"
        raise calib.CalibrationError(f"{path}: not an OpenCV FileStorage file ({cause})") from None


@dataclass(frozen=True)
class ModelCamera:
    calibration: CameraCalibration

    @property
    def k(self) -> np.ndarray:
        return self.calibration.camera_matrix

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> distorted pixel coordinates (N, 2)."""
        c = self.calibration
        uv, _ = cv2.projectPoints(np.asarray(points_cam, np.float64).reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  c.camera_matrix, c.dist_coeffs)
        return uv.reshape(-1, 2)

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (..., 2) -> ideal pixels of the same camera matrix (what Detection.ideal holds)."""
        c = self.calibration
        flat = np.asarray(uv, np.float64).reshape(-1, 1, 2)
        if not np.any(c.dist_coeffs):
            return flat.reshape(np.shape(uv))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
        ideal = undistort_points(flat, c.camera_matrix, c.dist_coeffs, crit)
        return ideal.reshape(np.shape(uv))

    def sees(self, face: Face, pose: Pose) -> bool:
        """Whether the detector would find `face` of an object at `pose`: facing the camera, in the
        frame, and big enough for ArUco's perimeter threshold."""
        if view_angle_deg(face, pose) > MAX_VIEW_DEG:
            return False
        corners = pose.apply(face.corners)
        if np.any(corners[:, 2] <= 0):
            return False
        uv = self.project(corners)
        w, h = self.calibration.size
        if np.any(uv < 1) or np.any(uv[:, 0] > w - 2) or np.any(uv[:, 1] > h - 2):
            return False
        side = np.linalg.norm(np.roll(uv, -1, axis=0) - uv, axis=1).min()
        return bool(side >= MIN_SIDE_FRACTION * max(w, h))
