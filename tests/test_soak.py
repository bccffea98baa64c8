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
