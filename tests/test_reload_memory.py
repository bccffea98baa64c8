"""A reload must not keep the session it replaced: its leftovers are collected, not frozen for good.

Each session leaves what start-up made out of the collector's scans (gc.freeze). A session ended by
SIGHUP leaves cycles behind (threads, callbacks, the tracker's state); frozen along with the next
session's start-up, they would never be freed: found by bench/soak.py, whose daemon grew with its
reloads.
"""

import gc
import threading

from movitd.notify import Notifier
from movitd.service import Daemon, Setup
from service_helpers import wait_for

SIM = ("camera: {backend: synthetic, mode: [320, 240], fps: 30, synthetic: {seed: 1, background: clean, cache_mb: 0}}\n"
       "markers:\n  reference: {id: 0, size_mm: 60}\n"
       "health: {enabled: false}\n")


def test_what_a_reload_leaves_behind_is_not_frozen_with_the_next_session(tmp_path):
    path = tmp_path / "movitd.yaml"
    path.write_text(SIM)
    daemon = Daemon(Setup.load(path), Notifier(None, None))
    runner = threading.Thread(target=daemon.run)
    runner.start()
    frozen = []
    try:
        for _ in range(5):
            assert wait_for(lambda: daemon.service is not None and daemon.service.frames > 5)
            frozen.append(gc.get_freeze_count())
            session = daemon.service
            daemon.reload()
            assert wait_for(lambda: daemon.service is not session)
        assert wait_for(lambda: daemon.service.frames > 5)
        frozen.append(gc.get_freeze_count())
    finally:
        daemon.stop()
        runner.join(10)
    # the first reload may meet caches that live for the process; after that, nothing piles up
    assert frozen[-1] - frozen[1] < 150, frozen
