"""A config mistake stops movitd with one message naming the file, the line and the key."""

from pathlib import Path

import pytest

from movitd import config
from movitd.config import ConfigError

MINIMAL = """\
camera:
  calibration: camera.yml
markers:
  reference: {id: 0, size_mm: 60}
"""

REPO = Path(__file__).resolve().parents[1]


def error_of(tmp_path: Path, text: str) -> str:
    path = tmp_path / "movitd.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        config.load(path)
    return str(e.value)


def test_minimal_config_has_defaults_for_everything_but_markers(tmp_path):
    path = tmp_path / "movitd.yaml"
    path.write_text(MINIMAL)
    cfg = config.load(path)
    assert cfg.camera.calibration == tmp_path / "camera.yml"  # relative to the config file
    assert list(cfg.markers.bracelets) == ["left_wrist", "right_wrist", "left_ankle", "right_ankle"]
    assert cfg.markers.bracelets["left_ankle"].diameter_mm == 37
    assert cfg.outputs == ()
    assert cfg.motion.max_speed_mm_s == 304


def test_negative_size_names_file_line_and_key_path(tmp_path):
    text = MINIMAL + "  bracelets:\n    left_wrist: {ids: [1, 2, 3, 4, 5], diameter_mm: -3}\n"
    assert error_of(tmp_path, text).endswith(
        "movitd.yaml:6: markers.bracelets.left_wrist.diameter_mm: must be > 0, got -3")


def test_unknown_key_suggests_the_right_one(tmp_path):
    msg = error_of(tmp_path, MINIMAL.replace("camera:\n", "camera:\n  fsp: 40\n"))
    assert "movitd.yaml:2: camera.fsp: unknown key (did you mean 'fps'?)" in msg


def test_wrong_type_is_named(tmp_path):
    msg = error_of(tmp_path, MINIMAL.replace("camera:\n", "camera:\n  fps: fast\n"))
    assert "movitd.yaml:2: camera.fps: must be a number, got 'fast'" in msg


def test_marker_id_used_by_two_bracelets(tmp_path):
    text = MINIMAL + ("  bracelets:\n"
                      "    left_wrist: {ids: [1, 2, 3, 4, 5], diameter_mm: 32}\n"
                      "    right_wrist: {ids: [6, 7, 8, 9, 5], diameter_mm: 32}\n")
    msg = error_of(tmp_path, text)
    assert "movitd.yaml:7: markers.bracelets.right_wrist.ids[4]: id 5 is already used by " \
           "markers.bracelets.left_wrist.ids[4]" in msg


def test_reference_id_reused_by_a_bracelet(tmp_path):
    text = MINIMAL + "  bracelets:\n    left_wrist: {ids: [0, 2, 3, 4, 5], diameter_mm: 32}\n"
    assert "markers.bracelets.left_wrist.ids[0]: id 0 is already used by markers.reference.id" \
        in error_of(tmp_path, text)


def test_reference_id_reused_by_the_default_bracelets(tmp_path):
    msg = error_of(tmp_path, MINIMAL.replace("id: 0", "id: 3"))
    assert "id 3 is already used by markers.reference.id" in msg


def test_id_outside_the_dictionary(tmp_path):
    text = MINIMAL + "  bracelets:\n    left_wrist: {ids: [1, 2, 3, 4, 77], diameter_mm: 32}\n"
    assert "movitd.yaml:6: markers.bracelets.left_wrist.ids[4]: id 77 is not in DICT_4X4_50" \
        in error_of(tmp_path, text)


def test_misspelt_dictionary(tmp_path):
    msg = error_of(tmp_path, MINIMAL.replace("markers:\n", "markers:\n  dictionary: DICT_4x4_50\n"))
    assert "movitd.yaml:4: markers.dictionary: not a cv2.aruco predefined dictionary" in msg
    assert "did you mean DICT_4X4_50?" in msg


def test_missing_required_key(tmp_path):
    msg = error_of(tmp_path, MINIMAL.replace("{id: 0, size_mm: 60}", "{id: 0}"))
    assert "movitd.yaml:4: markers.reference.size_mm: missing (required)" in msg


def test_unknown_output_type(tmp_path):
    msg = error_of(tmp_path, MINIMAL + "outputs:\n  - {type: seral, port: /dev/ttyUSB0}\n")
    assert "movitd.yaml:6: outputs[0].type: must be one of udp, serial, file; got 'seral' " \
           "(did you mean 'serial'?)" in msg


def test_bad_port_in_an_output(tmp_path):
    msg = error_of(tmp_path, MINIMAL + "outputs:\n  - {type: udp, port: 99999}\n")
    assert "movitd.yaml:6: outputs[0].port: must be a port number" in msg


def test_broken_yaml_names_the_line(tmp_path):
    msg = error_of(tmp_path, MINIMAL + "motion: {max_speed_mm_s: 3\n")
    assert msg.startswith(str(tmp_path / "movitd.yaml") + ":")
    assert "not valid YAML" in msg


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: cannot read"):
        config.load(tmp_path / "nope.yaml")


def test_shipped_configs_are_valid():
    for name in ("demo.yaml", "movitd.yaml"):
        cfg = config.load(REPO / "config" / name)
        assert cfg.markers.reference.size_mm == 60
