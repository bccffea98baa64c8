"""The config's motion.blur_gamma is what decides a limb's too_fast flag, live and offline."""

import cv2

from movitd import calibration, config
from movitd.camera import make_camera
from movitd.offline import track

DEMO = """\
camera:
  backend: synthetic
  mode: [1296, 972]
  fps: 30
  exposure_us: 4000
  synthetic: {{seed: 3, background: clean, realtime: false, cache_mb: 0}}
markers:
  dictionary: DICT_4X4_50
  reference: {{id: 0, size_mm: 60}}
motion: {{max_speed_mm_s: 304, blur_gamma: {gamma}}}
"""


def _recording(tmp_path, frames=12):
    cfg = config.parse(DEMO.format(gamma=0.5), base_dir=tmp_path)
    cal = calibration.for_camera(cfg.camera.calibration, cfg.camera.mode)
    cam = make_camera(cfg, cal, 4000)
    cam.open()
    folder = tmp_path / "rec"
    folder.mkdir()
    for i in range(frames):
        cv2.imwrite(str(folder / f"{i:03d}.png"), cam.read().image)
    cam.close()
    return folder


def _too_fast_flags(tmp_path, folder, gamma):
    path = tmp_path / f"gamma{gamma}.yaml"
    path.write_text(DEMO.format(gamma=gamma))
    cfg = config.load(path, live_camera=False)
    flags = [o.too_fast for r in track(cfg, folder) for o in r.limbs.values() if o.valid and o.speed_mm_s]
    assert flags, "no limb was tracked with a speed"
    return flags


def test_a_tiny_blur_allowance_flags_every_moving_limb_and_a_huge_one_none(tmp_path):
    folder = _recording(tmp_path)
    assert all(_too_fast_flags(tmp_path, folder, 0.001))
    assert not any(_too_fast_flags(tmp_path, folder, 50))
