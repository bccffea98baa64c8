"""`movitd track REC --config CFG`: the frames come from REC, so keys only the live camera needs are not required."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from movitd import config

TEXT = "camera: {backend: images, mode: [640, 480]}\nmarkers:\n  reference: {id: 0, size_mm: 60}\n"


def test_track_takes_a_config_whose_images_backend_has_no_path(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((480, 640), 90 + i, np.uint8))
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text(TEXT)
    out = tmp_path / "out.ndjson"
    p = subprocess.run([sys.executable, "-m", "movitd", "track", str(tmp_path), "--config", str(cfg), "-o", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert [json.loads(line)["seq"] for line in out.read_text().splitlines()] == [0, 1, 2]


def test_the_live_camera_still_needs_it():
    with pytest.raises(config.ConfigError, match="camera.path: the images backend needs a folder or video file"):
        config.parse(TEXT)
