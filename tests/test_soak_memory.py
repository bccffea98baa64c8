"""bench/soak.py measures the simulated camera's frame cache apart from the daemon's memory.

The cache is the simulator's (a Pi camera takes none of it), ~19 MB at the soak's 640x480, and it is
made again when a reload changes the gain: a figure with it in would judge the daemon by the
simulator. The soak reads its resident size from the mapping's own name in /proc/PID/smaps.
"""

import gc
from pathlib import Path

from movitd.camera.synthetic import CACHE_NAME, FrameCache
from service_helpers import soak_module


def test_the_frame_cache_is_found_by_name_in_smaps_and_measured_resident():
    soak = soak_module()
    assert soak.FRAME_CACHE_MAPPING == f"/memfd:{CACHE_NAME}"
    before = soak.frame_cache_mb(Path("/proc/self/smaps").read_text())
    cache = FrameCache(40, (640, 480))  # 11.7 MB, touched
    assert abs(soak.frame_cache_mb(Path("/proc/self/smaps").read_text()) - before - cache.nbytes / 2 ** 20) < 0.01
    del cache
    gc.collect()
    assert soak.frame_cache_mb(Path("/proc/self/smaps").read_text()) == before


def test_the_daemons_figure_is_its_rss_less_the_cache(tmp_path):
    soak = soak_module()
    cache = FrameCache(40, (640, 480))
    s = soak.proc_sample(__import__("os").getpid())
    assert abs(s["rss_mb"] - s["cache_mb"] - s["daemon_mb"]) < 1e-9
    assert s["cache_mb"] >= cache.nbytes / 2 ** 20 - 0.01
