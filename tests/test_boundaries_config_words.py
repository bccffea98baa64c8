"""The config's errors word for word, each at its line (a duplicate key, a key that is not one, an id
claimed twice or outside the dictionary in a reference body's list, a body without its layout, YAML
that does not parse, an empty file), and the defaults a config without those keys gets."""

from __future__ import annotations

import pytest

from movitd import config
from movitd.config import CameraConfig, ConfigError, SyntheticConfig, UdpOutput, default_bracelets


@pytest.mark.parametrize("text, said", [
    ("markers:\n  reference: {id: 0, size_mm: 60}\n  bracelets:\n    a: {ids: [1, 2, 3], diameter_mm: 30}\n"
     "    a: {ids: [4, 5, 6], diameter_mm: 30}\n", "cfg.yaml:5: markers.bracelets.a: appears twice"),
    ("source: x\nmarkers:\n  reference: {id: 0, size_mm: 60}\n",
     "cfg.yaml:1: source: unknown key; expected one of markers, camera, motion, outputs, auth, status, health"),
    ("markers:\n  reference:\n    ids: [0, 1]\n    layout: tent\n    size_mm: 40\n  bracelets:\n    a:\n"
     "      ids: [2, 3, 1]\n      diameter_mm: 30\n",
     "cfg.yaml:8: markers.bracelets.a.ids[2]: id 1 is already used by markers.reference.ids[1]"),
    ("markers:\n  reference:\n    ids: [0,\n          60]\n    layout: tent\n    size_mm: 40\n",
     "cfg.yaml:4: markers.reference.ids[1]: id 60 is not in DICT_4X4_50 (ids 0..49)"),
    ("markers:\n  reference:\n    ids: [0, 21]\n    size_mm: 40\n",
     "cfg.yaml:3: markers.reference.layout: missing (required with ids): tent or board"),
    ("markers:\n  reference: {id: 0, size_mm: 60\n", "cfg.yaml:3: not valid YAML: expected ',' or '}', but got '<stream end>'"),
    ("", "cfg.yaml: empty file; at least 'markers' is required"),
])
def test_each_config_error_is_said_in_full_at_its_line(text, said):
    with pytest.raises(ConfigError) as e:
        config.parse(text, "cfg.yaml")
    assert str(e.value) == said


def test_the_plain_background_is_a_choice():
    cfg = config.parse("camera: {synthetic: {background: clean}}\nmarkers:\n  reference: {id: 0, size_mm: 60}\n")
    assert cfg.camera.synthetic.background == "clean"


def test_the_defaults():
    camera = CameraConfig()
    assert camera.device == 0 and camera.synthetic == SyntheticConfig() and camera.timeout_s == 2.0
    assert UdpOutput(type="udp").interface is None
    # the four limbs when markers.bracelets is absent: wrists 32 mm across, ankles 37 mm, five faces each
    assert {name: (b.ids, b.diameter_mm) for name, b in default_bracelets().items()} == {
        "left_wrist": ((1, 2, 3, 4, 5), 32.0), "right_wrist": ((6, 7, 8, 9, 10), 32.0),
        "left_ankle": ((11, 12, 13, 14, 15), 37.0), "right_ankle": ((16, 17, 18, 19, 20), 37.0)}
