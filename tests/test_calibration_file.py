"""A calibration file that OpenCV cannot read is a CalibrationError naming the file, never a crash."""

import pytest

from movitd import calibration


@pytest.mark.parametrize("text", [
    "camera_matrix: [1, 2\n  garbage: {{{\n",            # not YAML OpenCV can parse
    "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n  rows: 3\n",  # a matrix node without its data
    "\x00\x01binary\xff garbage",
])
def test_an_unreadable_calibration_is_reported_with_its_path(tmp_path, text):
    path = tmp_path / "camera.yml"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(calibration.CalibrationError) as e:
        calibration.load(path)
    assert str(path) in str(e.value)


def test_a_missing_calibration_is_reported(tmp_path):
    with pytest.raises(calibration.CalibrationError, match="not found"):
        calibration.load(tmp_path / "nope.yml")


def test_undistorted_points_project_back_onto_the_pixels_they_came_from():
    # OpenCV 4 (the Pi's pinned version) and 5 name this call differently: either must give the
    # ideal pixels, iterated to the criteria asked for
    import cv2
    import numpy as np

    cal = calibration.nominal_ov5647((1296, 972))
    pixels = np.random.default_rng(3).uniform([0, 0], cal.size, (200, 1, 2))
    ideal = calibration.undistort_points(pixels, cal.camera_matrix, cal.dist_coeffs,
                                         (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    k = cal.camera_matrix
    rays = np.column_stack([(ideal[:, 0, 0] - k[0, 2]) / k[0, 0], (ideal[:, 0, 1] - k[1, 2]) / k[1, 1], np.ones(200)])
    back, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), k, cal.dist_coeffs)
    assert np.abs(ideal - pixels).max() > 1.0  # the nominal lens distorts: the test means something
    assert np.abs(back - pixels).max() < 1e-6


def test_whole_numbers_in_a_calibration_file_read_as_written(tmp_path):
    # OpenCV 4.11 reads "0" in a double matrix as garbage (opencv-python #1078): pyproject excludes it,
    # and this pins why (other tools write zeros without the trailing dot OpenCV's own writer adds)
    path = tmp_path / "cam.yml"
    path.write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n"
                    "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                    "   data: [ 500, 0, 320, 0, 500, 240, 0, 0, 1 ]\n"
                    "distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n"
                    "   data: [ 0.1, -0.2, 0, 0, 0 ]\n")
    cal = calibration.load(path)
    assert cal.camera_matrix.tolist() == [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    assert cal.dist_coeffs.tolist() == [[0.1, -0.2, 0, 0, 0]]
