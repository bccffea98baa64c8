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
