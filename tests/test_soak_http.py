"""The soak's HTTP faults measure the daemon's server, not the clients' CPU.

On the robot a /status flood comes from a laptop on the network; in the soak its clients share the
daemon's cores. A real daemon and the soak's own flood are put on one CPU, so that whatever takes
that CPU from the tracking loop shows, on any machine: the loop's sensor frames skipped (gaps in
FRAME seq, which the camera numbers at 40 fps) during the flood are counted against a quiet window
of the same length just before it. A guard on the server's cost: the flood's clients run at nice 19
(bench/soak.py http_fault), standing in for a laptop. At the daemon's priority they took the CPU
from the loop only with other load on the machine (30 frames skipped in 15 s against 0 quiet, at a
load of ~5); alone on that CPU this test passes with them at nice 0 too.
"""

import os
import socket
import time
from pathlib import Path

import pytest

from service_helpers import DaemonProcess, UdpCollector, soak_module, wait_for

REPO = Path(__file__).resolve().parents[1]
WINDOW_S = 10.0


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def skipped(frames, t0, t1):
    """Sensor frames never tracked between two moments (by the daemon's clock of capture), and frames tracked."""
    seqs = [f["seq"] for f in frames if t0 <= f["t_capture_ns"] / 1e9 <= t1]
    return sum(b - a - 1 for a, b in zip(seqs, seqs[1:]) if b > a), len(seqs)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="needs Linux CPU affinity")
def test_the_soaks_status_flood_leaves_the_loop_as_many_frames_as_a_quiet_window(tmp_path):
    soak = soak_module()
    rx, http = UdpCollector(), free_port()
    cfg = tmp_path / "m.yaml"
    cfg.write_text(f"""camera:
  backend: synthetic
  mode: [640, 480]
  fps: 40
  synthetic: {{seed: 1, illumination: 0.35, background: cluttered, cache_mb: 48}}
markers:
  reference: {{id: 0, size_mm: 60}}
outputs:
  - {{type: udp, host: 127.0.0.1, port: {rx.port}, format: json}}
health: {{enabled: true, bind: 127.0.0.1, port: {http}}}
""")
    mask = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(mask)})  # the daemon and the flood's process inherit it
    d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
    try:
        assert wait_for(lambda: len(rx.frames()) >= 40, 60), d.stderr()
        time.sleep(6.0)  # the simulator's frame cache fills: a Pi camera has no such start
        t0 = time.monotonic()
        time.sleep(WINDOW_S)
        t1 = time.monotonic()
        answered = soak.http_fault("flood", http, WINDOW_S)
        t2 = time.monotonic()
    finally:
        os.sched_setaffinity(0, mask)
        d.stop()
        rx.close()
    quiet, n_quiet = skipped(rx.frames(), t0, t1)
    flood, n_flood = skipped(rx.frames(), t1, t2)
    said = f"skipped {quiet} of {quiet + n_quiet} sensor frames quiet, {flood} of {flood + n_flood} in the flood {answered}"
    print("\n" + said)
    assert answered.get("200", 0) >= 200, said  # it was a flood the server answered
    assert n_quiet >= 0.8 * WINDOW_S * 40, said  # the loop tracked when quiet
    assert flood <= quiet + max(4, 0.01 * (flood + n_flood)), said
