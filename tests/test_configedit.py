"""Writing exposure and gain back into a config: comments kept, atomic, never a broken file."""

from __future__ import annotations

import os

import pytest

from movitd import config, configedit

ORIGINAL = """\
# movitd on the mat in room 2
markers:
  dictionary: DICT_4X4_50   # printed set
  reference: {id: 0, size_mm: 60}

camera:
  backend: synthetic   # no Pi here
  fps: 40
  gain: 2.0    # analogue
  synthetic:
    realtime: false
motion:
  max_speed_mm_s: 304  # from the crawling study
"""


def write(tmp_path, text=ORIGINAL):
    p = tmp_path / "movitd.yaml"
    p.write_text(text)
    return p


def test_values_are_replaced_and_added_in_place_keeping_comments(tmp_path):
    p = write(tmp_path)
    configedit.write_camera_values(p, {"exposure_us": 4780, "gain": 3.25})
    text = p.read_text()
    assert "  gain: 3.25    # analogue\n" in text
    assert "  exposure_us: 4780\n" in text
    for line in ORIGINAL.splitlines():
        if "gain" not in line:
            assert line in text  # every other line survives verbatim
    cfg = config.load(p)
    assert cfg.camera.exposure_us == 4780 and cfg.camera.gain == 3.25
    assert cfg.camera.synthetic.realtime is False  # the nested section stayed inside camera


def test_second_write_replaces_rather_than_duplicates(tmp_path):
    p = write(tmp_path)
    configedit.write_camera_values(p, {"exposure_us": 4780, "gain": 3.25})
    configedit.write_camera_values(p, {"exposure_us": 5000, "gain": 2.5})
    assert p.read_text().count("exposure_us") == 1
    assert config.load(p).camera.exposure_us == 5000


@pytest.mark.parametrize("text", [
    "markers: {reference: {id: 0, size_mm: 60}}\n",
    "markers: {reference: {id: 0, size_mm: 60}}\ncamera: {fps: 40}\n",
    "markers: {reference: {id: 0, size_mm: 60}}\ncamera:\n",
    "camera:\n  fps: 40\nmarkers: {reference: {id: 0, size_mm: 60}}",
])
def test_any_camera_layout_gets_valid_values(tmp_path, text):
    p = write(tmp_path, text)
    configedit.write_camera_values(p, {"exposure_us": 4780, "gain": 3.25})
    cfg = config.load(p)
    assert (cfg.camera.exposure_us, cfg.camera.gain) == (4780, 3.25)


def test_a_result_that_would_not_load_is_never_written(tmp_path):
    p = write(tmp_path)
    with pytest.raises(config.ConfigError, match="exposure_us"):
        configedit.write_camera_values(p, {"exposure_us": -5, "gain": 2.0})
    assert p.read_text() == ORIGINAL


def leftovers(tmp_path):
    return sorted(x.name for x in tmp_path.iterdir() if x.name != "movitd.yaml")


def test_crash_at_rename_leaves_the_old_file_and_no_temp_file(tmp_path, monkeypatch):
    p = write(tmp_path)

    def crash(src, dst):
        raise OSError("power cut")
    monkeypatch.setattr(configedit.os, "replace", crash)
    with pytest.raises(OSError, match="power cut"):
        configedit.write_camera_values(p, {"exposure_us": 4780, "gain": 3.25})
    assert p.read_text() == ORIGINAL
    assert leftovers(tmp_path) == []


def test_crash_at_fsync_leaves_the_old_file_and_no_temp_file(tmp_path, monkeypatch):
    p = write(tmp_path)

    def crash(fd):
        raise OSError("disk gone")
    monkeypatch.setattr(configedit.os, "fsync", crash)
    with pytest.raises(OSError, match="disk gone"):
        configedit.write_camera_values(p, {"exposure_us": 4780, "gain": 3.25})
    assert p.read_text() == ORIGINAL
    assert leftovers(tmp_path) == []


def test_file_permissions_are_kept(tmp_path):
    p = write(tmp_path)
    os.chmod(p, 0o640)
    configedit.write_camera_values(p, {"exposure_us": 4780, "gain": 3.25})
    assert p.stat().st_mode & 0o777 == 0o640


def test_non_mapping_camera_is_refused(tmp_path):
    p = write(tmp_path, "markers: {reference: {id: 0, size_mm: 60}}\ncamera: [1, 2]\n")
    with pytest.raises(configedit.ConfigEditError, match="camera is not a mapping"):
        configedit.write_camera_values(p, {"exposure_us": 4780, "gain": 3.25})
