"""A dropped frame cache gives its memory back at once, whatever glibc's heap did before.

A reload opens a new simulated camera with a new cache (~20 MB at 640x480) while the old one
goes; from the heap, freed caches stayed in the process (the soak's daemon grew by ~50 MB over
its reloads, to a plateau). The cache's own mapping is unmapped when it goes.
"""

import gc

import numpy as np

from movitd.camera.synthetic import FrameCache


def rss_mb() -> float:
    fields = dict(line.split(":", 1) for line in open("/proc/self/status").read().splitlines())
    return int(fields["VmRSS"].split()[0]) / 1024


def test_a_dropped_cache_leaves_the_process_even_after_glibc_raised_its_mmap_threshold():
    big = np.ones(48 << 20, np.uint8)  # freed, it raises glibc's mmap threshold: later blocks come from the heap
    del big
    gc.collect()
    before = rss_mb()
    cache = FrameCache(64, (640, 480))  # 19.7 MB, touched
    assert rss_mb() - before > 15
    del cache
    gc.collect()
    assert rss_mb() - before < 5
