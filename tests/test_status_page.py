"""The set-up page in a real headless Chromium (Debian's `chromium`), served by the real endpoint
while the real loop tracks the simulated camera: it shows the camera view and the numbers.

The screenshot is saved as `status_page.png` in the test's tmp_path (printed; run with
`pytest -s --basetemp=DIR` to keep it somewhere known).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from movitd.health import HealthServer
from test_health import FPS, LIMBS, LiveLoop, live_config

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install -y chromium)")


def chromium(profile: Path, *args: str, timeout_s: float = 90.0) -> subprocess.CompletedProcess:
    """Headless Chromium as root on a CI machine: no sandbox, no GPU, nothing from the network."""
    return subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--hide-scrollbars", f"--user-data-dir={profile}", *args],
        capture_output=True, text=True, timeout=timeout_s)


def test_the_status_page_shows_the_camera_view_and_the_numbers_in_chromium(tmp_path):
    cfg = live_config()
    with LiveLoop(cfg) as loop:
        server = HealthServer(cfg.health, loop.board, loop.streamer)
        server.start()
        try:
            loop.wait_frames(10)
            # the DOM after the page's script ran: polls of /status filled the table, views loaded
            dom = chromium(tmp_path / "profile-dom", "--virtual-time-budget=4000", "--dump-dom", server.url + "/")
            shot = tmp_path / "status_page.png"
            done = chromium(tmp_path / "profile-shot", "--window-size=1280,900", "--virtual-time-budget=3000",
                            f"--screenshot={shot}", server.url + "/")
            served = dict(server.counters)
        finally:
            server.stop()
    assert dom.returncode == 0, dom.stderr[-2000:]
    html = dom.stdout
    body = re.search(r"<body([^>]*)>", html)
    assert body is not None
    attrs = dict(re.findall(r'data-(\w+)="([^"]*)"', body.group(1)))
    assert attrs.get("state") in ("tracking", "nothing-tracked"), attrs  # the script's last /status
    assert int(attrs.get("polls", 0)) >= 1, "the page's script fetched /status"
    assert int(attrs.get("views", 0)) >= 1, "the camera view image loaded"
    fps_cell = re.search(r'<td data-key="fps">([\d.]+) of ([\d.]+)</td>', html)
    assert fps_cell is not None and float(fps_cell.group(2)) == FPS and float(fps_cell.group(1)) > 0
    for limb in LIMBS:
        assert re.search(rf'<td data-key="obj-{limb}">[\d.]+ % of 10 s', html), limb
    assert served["requests"] >= 3

    assert done.returncode == 0 and shot.exists(), done.stderr[-2000:]
    print(f"\nscreenshot: {shot}")
    image = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[:2] == (900, 1280)
    # the camera view: the page's background is flat #111, the rendered scene is textured
    view = image[60:560, 20:680]
    assert float(view.std()) > 20, "the camera view is on the page"
    b, g, r = (image[..., i].astype(int) for i in range(3))
    assert np.count_nonzero((g - r > 80) & (g - b > 80)) > 50, "the tracked limbs' green labels are drawn"
    text_area = image[60:560, 830:1270]
    assert np.count_nonzero(text_area > 150) > 500, "the numbers are beside the view"


def test_a_limb_name_under_the_numbers_box_moves_below_it():
    from movitd.health.view import place_label
    box = (0, 0, 260, 100)
    x, y = place_label((40, 50), (80, 12), box, (1296, 972))
    assert y - 12 - 3 >= 100  # its own dark box starts below the numbers box
    assert place_label((600, 400), (80, 12), box, (1296, 972)) == (608, 392)  # elsewhere: right of its cross
    assert place_label((1290, 400), (80, 12), box, (1296, 972))[0] == 1290 - 8 - 80  # at the right edge: left of it
