"""calibrate-exposure: marker levels on a real photo, and the whole command on the simulated camera."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from movitd import calibrate_exposure, cli, config
from movitd.calibrate_exposure import CLIPPED_MAX, WHITE_HIGH, WHITE_LOW, LevelMeter

SHARED = Path(__file__).resolve().parents[2] / "shared" / "testdata" / "aruco-single"
ARUCO_SHEET = """\
markers:
  dictionary: DICT_ARUCO_ORIGINAL
  reference: {id: 101, size_mm: 50}
  bracelets: {}
  singles: {a: {id: 601, size_mm: 50}, b: {id: 701, size_mm: 50}}
"""


@pytest.fixture
def sheet():
    path = SHARED / "image-test.png"
    if not path.is_file():
        pytest.skip(f"../shared/testdata absent: {path} not found")
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def test_levels_are_measured_on_the_markers_white_border_and_black_square(sheet):
    levels = LevelMeter(config.parse(ARUCO_SHEET)).measure(sheet)
    assert levels.on_markers and levels.markers == 3  # only the configured ids of the six
    assert levels.black < 40 < 120 < levels.white  # printed black and paper white under office light
    assert levels.contrast > 0.4 and levels.clipped == 0.0


def test_overexposed_markers_show_as_clipped(sheet):
    levels = LevelMeter(config.parse(ARUCO_SHEET)).measure(cv2.convertScaleAbs(sheet, alpha=2.0))
    assert levels.on_markers and levels.clipped > 0.5 and levels.white == 255


def test_without_markers_in_view_the_scene_is_measured(sheet):
    levels = LevelMeter(config.parse(ARUCO_SHEET)).measure(sheet[:60, :60].copy())
    assert not levels.on_markers and levels.markers == 0


SIM_CONFIG = """\
# session config for the simulated rig
markers:
  reference: {id: 0, size_mm: 60}   # lower back
camera:
  backend: synthetic   # no Pi in CI
  mode: [640, 480]
  fps: 30
  gain: 1.0            # deliberately far off
  synthetic:
    realtime: false
    background: clean
    illumination: 1.0
motion:
  max_speed_mm_s: 304  # design speed
"""


@pytest.fixture
def sim_config(tmp_path):
    path = tmp_path / "movitd.yaml"
    path.write_text(SIM_CONFIG)
    return path


def test_gain_is_tuned_on_the_simulated_camera_and_written_back(sim_config, capsys):
    assert cli.main(["calibrate-exposure", "--config", str(sim_config), "--seconds", "1", "--write"]) == 0
    out = capsys.readouterr().out
    assert "exposure" in out and "detection" in out and "mm/s" in out
    cfg = config.load(sim_config)  # still a valid config
    assert cfg.camera.exposure_us == 4780  # the defaults' budget
    assert cfg.camera.gain > 1.0
    text = sim_config.read_text()
    for comment in ("# session config", "# lower back", "# no Pi in CI", "# design speed"):
        assert comment in text
    assert "  gain: 1.0            # deliberately far off" not in text
    assert "# deliberately far off" in text


def test_the_tuned_setting_puts_the_white_border_in_range(sim_config):
    cfg = config.load(sim_config)
    result, plan = calibrate_exposure.run(cfg, seconds=1.0)
    assert result.levels.on_markers
    assert WHITE_LOW <= result.levels.white <= WHITE_HIGH and result.levels.clipped <= CLIPPED_MAX
    assert result.detection_rate > 0.9
    assert result.exposure_us == pytest.approx(plan.exposure_us, rel=0.02)


def test_a_dark_scene_ends_at_max_gain_with_advice(sim_config):
    sim_config.write_text(SIM_CONFIG.replace("illumination: 1.0", "illumination: 0.002"))
    result, _ = calibrate_exposure.run(config.load(sim_config), seconds=0.2)
    assert any("maximum gain" in w and "add light" in w.lower() for w in result.warnings)


def test_crash_while_writing_leaves_the_old_config(sim_config, monkeypatch, capsys):
    from movitd import configedit
    before = sim_config.read_text()

    def crash(src, dst):
        raise OSError("power cut")
    monkeypatch.setattr(configedit.os, "replace", crash)
    assert cli.main(["calibrate-exposure", "--config", str(sim_config), "--seconds", "0.2", "--write"]) == 1
    assert "movitd.yaml not changed: power cut" in capsys.readouterr().err
    assert sim_config.read_text() == before
    assert [p.name for p in sim_config.parent.iterdir()] == ["movitd.yaml"]


def test_bad_config_is_reported_not_raised(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("markers: {reference: {id: 0, size_mm: -1}}\n")
    assert cli.main(["calibrate-exposure", "--config", str(path)]) == 2
    assert "size_mm" in capsys.readouterr().err


def test_limited_range_y_is_rescaled_and_its_clipping_seen_where_it_clips(sheet):
    overexposed = cv2.convertScaleAbs(sheet, alpha=2.0)
    limited = cv2.convertScaleAbs(overexposed, alpha=219 / 255, beta=16)  # what a Rec709 stream delivers
    assert limited.max() == 235  # the 250 threshold on raw codes could never fire
    cfg = config.parse(ARUCO_SHEET)
    levels = LevelMeter(cfg, y_range=(16, 235)).measure(limited)
    full = LevelMeter(cfg).measure(overexposed)
    assert levels.on_markers and levels.clipped > 0.5 and levels.white == pytest.approx(255, abs=1)
    assert levels.black == pytest.approx(full.black, abs=2)  # same scale as a full-range camera's


PI_CONFIG = """\
markers:
  reference: {id: 0, size_mm: 60}
camera:
  backend: picamera2
  mode: [640, 480]
  fps: 30
  gain: 1.0
"""


def test_on_the_pi_camera_the_report_gives_the_digital_gain(monkeypatch, tmp_path):
    from fakes import picamera2 as fake
    fake.install(monkeypatch)
    path = tmp_path / "movitd.yaml"
    path.write_text(PI_CONFIG)
    cfg = config.load(path)
    result, plan = calibrate_exposure.run(cfg, seconds=0.2)
    # exposure in whole rows and gain in 1/16 steps, both rounded down: the ISP makes up the rest
    assert result.exposure_us < plan.exposure_us and result.digital_gain > 1.0
    text = calibrate_exposure.report(cfg, result, plan)
    assert f"x {result.digital_gain:.3f} digital" in text
    assert not result.levels.on_markers and WHITE_LOW <= result.levels.white <= WHITE_HIGH


def pi_scene(size=(1296, 972)):
    """Reference marker 0 (DICT_4X4_50) printed on paper, 120 px across its black square, on a grey floor."""
    w, h = size
    rng = np.random.default_rng(11)
    scene = cv2.GaussianBlur(rng.integers(50, 130, (h, w), dtype=np.uint8), (0, 0), 4)
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 0, 120)
    x, y = w // 2 - 60, h // 2 - 60
    scene[y - 40:y + 160, x - 40:x + 160] = 225  # paper: the white border and more
    scene[y:y + 120, x:x + 120] = np.where(marker > 0, 225, 18)  # printed black is not 0
    return scene


PI_MARKERS = PI_CONFIG.replace("mode: [640, 480]", "mode: [1296, 972]").replace("fps: 30", "fps: 40")


@pytest.fixture
def pi_camera(monkeypatch, tmp_path):
    """The fake Pi camera at 40 fps, the Pi's tone curve, a marker in view; returns the config."""
    from fakes import picamera2 as fake
    world = fake.install(monkeypatch)
    world.scene = pi_scene()
    world.scene_gain = 0.5  # a dim room: the gain has to climb
    path = tmp_path / "movitd.yaml"
    path.write_text(PI_MARKERS)
    return config.load(path)


def test_calibration_measures_only_frames_that_show_the_gain_it_asked_for(pi_camera, monkeypatch):
    """New controls reach the sensor 7-9 frames after they are sent: a frame before that is stale."""
    from movitd.camera.picam import PiCamera
    asked, shown, measured = [], {}, []
    set_exposure, read, measure = PiCamera.set_exposure, PiCamera.read, LevelMeter.measure

    def spy_set(self, exposure_us, gain):
        asked.append(exposure_us * gain)
        set_exposure(self, exposure_us, gain)

    def spy_read(self):
        frame = read(self)
        shown[id(frame.image)] = frame.exposure_us * frame.gain * frame.digital_gain
        return frame

    def spy_measure(self, image):
        measured.append((asked[-1], shown[id(image)]))
        return measure(self, image)
    monkeypatch.setattr(PiCamera, "set_exposure", spy_set)
    monkeypatch.setattr(PiCamera, "read", spy_read)
    monkeypatch.setattr(LevelMeter, "measure", spy_measure)
    calibrate_exposure.run(pi_camera, seconds=0.1)
    assert len(measured) >= 4 and len(asked) >= 2
    stale = [(a, s) for a, s in measured if s != pytest.approx(a, rel=1e-3)]
    assert stale == []  # exposure x analogue x digital gain as asked, on every frame measured


def test_calibration_on_the_pi_settles_within_3_percent_of_its_target_and_says_how_long_it_waited(pi_camera):
    result, plan = calibrate_exposure.run(pi_camera, seconds=0.1)
    assert result.levels.on_markers
    assert abs(result.levels.white - calibrate_exposure.WHITE_TARGET) <= 0.03 * calibrate_exposure.WHITE_TARGET
    assert not any("did not settle" in w for w in result.warnings)
    text = calibrate_exposure.report(pi_camera, result, plan)
    steps = [line for line in text.splitlines() if line.startswith("  gain ")]
    assert len(steps) == len(result.steps) >= 2
    assert result.steps[0].waited_frames == 0  # the camera opened at the first gain tried
    for step, line in zip(result.steps, steps):
        assert f"after {step.waited_frames} frames" in line and step.read_back
    assert min(s.waited_frames for s in result.steps[1:]) >= 4  # each later one takes several frames to arrive
    assert max(s.waited_frames for s in result.steps) < calibrate_exposure.SETTLE_CAP_FRAMES
