"""bench/soak.py in its CI size: a minute of every kind of fault on the simulated robot.

Nothing lost that a fault does not explain, no watchdog ping missed outside the injected stalls,
the session files after kill -9 whole up to the last second, the daemon healthy at the end. The
loop-stall and resource bars are the 60-minute run's (a minute says nothing about leaks, and a
shared CI machine's load is not the daemon's).
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat is not installed (apt-get install socat)")
def test_a_short_soak_explains_every_gap_and_ends_healthy(tmp_path):
    p = subprocess.run([sys.executable, str(REPO / "bench" / "soak.py"), "--short", "--seed", "7",
                        "--workdir", str(tmp_path)], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    report = tmp_path / "soak-report.json"
    assert report.exists(), p.stdout[-3000:] + p.stderr[-3000:]
    r = json.loads(report.read_text())
    said = (tmp_path / "soak-report.md").read_text()
    assert r["died"] == [], said
    assert r["unexplained_gaps"] == 0, said
    assert r["watchdog_misses"] == 0, said
    assert r["watchdog_over_in_stalls"] >= 1, "SIGSTOP is long enough to trip the watchdog's timing"
    assert r["kills"] and all(k["ok"] and k["missing"] == 0 for k in r["kills"]), said
    assert r["healthy_at_end"].startswith("200") and r["exit_code"] == 0, said
    kinds = {"camera-stall", "camera-gone", "pty-gone", "udp-gone", "sighup-good", "sighup-bad", "http-hold",
             "http-flood", "http-bad", "cpu-starve", "sigstop", "kill9"} | ({"disk-full"} if r["tmpfs"] else set())
    assert kinds <= set(r["faults"]), r["faults"]
    assert all(not v for k, v in r["rejected"].items() if k != "serial"), r["rejected"]  # serial: a pty cut mid-frame


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat is not installed (apt-get install socat)")
def test_a_daemon_that_cannot_start_ends_the_soak_at_once_with_its_own_error(tmp_path):
    # another movitd holds the soak's config (the soak keeps its locks in WORKDIR/locks)
    sys.path.insert(0, str(REPO))
    from movitd.instance import InstanceLock, config_key
    held = InstanceLock(tmp_path / "locks", [config_key(tmp_path / "movitd.yaml")]).acquire()
    try:
        t0 = time.monotonic()
        p = subprocess.run([sys.executable, str(REPO / "bench" / "soak.py"), "--short", "--seed", "7",
                            "--workdir", str(tmp_path)], capture_output=True, text=True, timeout=110,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
        took = time.monotonic() - t0
    finally:
        held.release()
    assert p.returncode == 1, p.stdout[-2000:]
    assert "the daemon exited with code 2 before READY=1" in p.stdout, p.stdout[-2000:]
    assert "another movitd" in p.stdout, "the daemon's own error line is shown"
    assert took < 30, f"{took:.0f} s: it waited for a READY that could not come"
    if os.geteuid() == 0:
        assert str(tmp_path / "sessions") not in Path("/proc/mounts").read_text(), "the session tmpfs is unmounted"
