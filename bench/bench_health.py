"""What the health endpoint costs the tracking loop, and how fast it answers while tracking runs flat out.

The tracking loop runs as fast as it can over pre-rendered simulated frames (full 1296x972 mode,
the renderer kept out of the timing), feeding a StatusBoard, pinned with the HTTP server's thread
to ONE core (cv2.setNumThreads(1)): the server gets no core of its own, the worst case. The HTTP
clients run in another process on the other core, as browsers on a laptop would.

On a shared machine the frame rate drifts with everybody else's load, so the clients are on in
odd wall-clock half-seconds and off in even ones (ABAB, 0.5 s slices), and the table compares
the median frame rate of the "on" slices with that of the "off" slices of the same run. The
server's own CPU time (its thread's clock) is printed too: the part of one core it took.
Scenarios: one client asking /healthz, /status, /metrics, /, /view.jpg in turn, back to back;
50 clients asking all at once every 100 ms. Also printed: on_frame's own cost per call.
Run: python3 bench/bench_health.py [--seconds 16]  (four scenarios of that many seconds)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd import calibration as calib  # noqa: E402
from movitd import config  # noqa: E402
from movitd.camera import make_camera  # noqa: E402
from movitd.camera.base import Frame  # noqa: E402
from movitd.exposure import plan_exposure  # noqa: E402
from movitd.health import HealthServer  # noqa: E402
from movitd.pipeline import Tracker  # noqa: E402
from movitd.status import StatusBoard  # noqa: E402
from movitd.vision.geometry import marker_set  # noqa: E402

CONFIG = """
camera: {backend: synthetic, mode: [1296, 972], fps: 40, synthetic: {seed: 5, realtime: false}}
markers: {reference: {id: 0, size_mm: 60}}
health: {port: 8080}
"""

CLIENTS = Path(__file__).resolve().parent / "http_clients.py"


def frames(cfg: config.Config, cal, exposure_us: int, n: int) -> list[Frame]:
    camera = make_camera(cfg, cal, exposure_us)
    camera.open()
    out = [camera.read() for _ in range(n)]
    camera.close()
    return out


class Loop:
    """Tracking as fast as it goes, feeding the board; remembers when each frame was done (wall clock)."""

    def __init__(self, tracker: Tracker, frames: list[Frame], board: StatusBoard):
        self.tracker, self.frames, self.board = tracker, frames, board
        self.done: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        i = 0
        while not self._stop.is_set():
            f = dataclasses.replace(self.frames[i % len(self.frames)], seq=i, t_capture_ns=time.monotonic_ns())
            t0 = time.perf_counter()
            record = self.tracker.process(f)
            self.board.on_frame(f, record, (time.perf_counter() - t0) * 1e3)
            self.done.append(time.time())
            i += 1

    def __enter__(self) -> "Loop":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def slices(self, t0: float, t1: float) -> tuple[list[float], list[float]]:
        """Frames per second in each half-second in [t0, t1): (off = even halves, on = odd halves)."""
        counts: dict[int, int] = {}
        for t in self.done:
            if t0 <= t < t1:
                counts[int(t * 2)] = counts.get(int(t * 2), 0) + 1
        first, last = int(t0 * 2) + 1, int(t1 * 2) - 1  # whole slices only
        off = [2.0 * counts.get(s, 0) for s in range(first, last) if s % 2 == 0]
        on = [2.0 * counts.get(s, 0) for s in range(first, last) if s % 2 == 1]
        return off, on


def clients(url: str, seconds: float, n: int, core: int | None, nice: int) -> dict:
    cmd = [sys.executable, str(CLIENTS), url, str(seconds), str(n), "--abab", "--nice", str(nice)]
    if core is not None:
        cmd = ["taskset", "-c", str(core), *cmd]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 60)
    return json.loads(out.stdout)


def on_frame_cost(cfg: config.Config, cal, frame: Frame, record) -> tuple[float, float]:
    """µs per on_frame call: without the pixel copy, and with it (every call)."""
    t = [0.0]
    board = StatusBoard(cfg, cal, clock=lambda: t[0])
    out = []
    for step in (0.0, 1.0):  # the clock standing still: no copy; a second per call: a copy every call
        n = 400 if step else 4000
        t0 = time.perf_counter()
        for _ in range(n):
            board.on_frame(frame, record, 5.0)
            t[0] += step
        out.append((time.perf_counter() - t0) / n * 1e6)
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=16.0, help="per scenario")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[0]})  # tracking and the server thread share one core
    client_core = cores[1] if len(cores) > 1 and shutil.which("taskset") else None  # the "laptop"
    cfg = config.parse(CONFIG, "bench.yaml")
    cfg = dataclasses.replace(cfg, health=dataclasses.replace(cfg.health, port=0))
    cal = calib.for_camera(None, cfg.camera.mode)
    markers = marker_set(cfg.markers)
    exposure = plan_exposure(cfg, markers)
    print(f"rendering 40 frames {cfg.camera.mode[0]}x{cfg.camera.mode[1]} ...", flush=True)
    pre = frames(cfg, cal, exposure.exposure_us, 40)
    tracker = Tracker(markers, cfg.markers.dictionary, cal)
    t0 = time.perf_counter()
    records = [tracker.process(f) for f in pre]
    process_ms = (time.perf_counter() - t0) / len(pre) * 1e3
    bare, copying = on_frame_cost(cfg, cal, pre[0], records[0])
    fps = cfg.camera.fps
    print(f"\nTracker.process {process_ms:.2f} ms/frame; StatusBoard.on_frame {bare:.1f} us/call, "
          f"{copying:.0f} us when it keeps the pixels (<= 4 Hz): at {fps:g} fps "
          f"{(bare * fps + copying * 4) / 1e3:.2f} ms per second = "
          f"{(bare * fps + copying * 4) / (process_ms * 1e3 * fps) * 100:.2f} % of the tracking time")

    rows = []
    # each scenario twice: clients niced to 19 for the rate (on a shared machine a busy client core
    # pushes everybody else's work onto the tracking core, and the rate would show that, not the
    # server), and at normal priority for the answer times (a niced client waits for its own CPU)
    for name, n, nice in (("1 client", 1, 19), ("50 clients", 50, 19), ("1 client", 1, 0), ("50 clients", 50, 0)):
        board = StatusBoard(cfg, cal)
        server = HealthServer(cfg.health, board)
        server.start()
        with Loop(Tracker(markers, cfg.markers.dictionary, cal), pre, board) as loop:
            time.sleep(1.0)
            start = time.time()
            result = clients(server.url, args.seconds, n, client_core, nice)
            off, on = loop.slices(start, time.time())
        server.stop()
        time.sleep(0.2)  # the server thread's last counters
        rows.append((f"{name}, nice {nice}", off, on, result, {**server.counters, **server.answer_quantiles()}))
    print(f"\n{'scenario':<22} {'fps off':>8} {'fps on':>8} {'ratio':>6} {'server CPU':>11} {'server answer ms p50/p95/max':>29}"
          f"  (median of {len(rows[0][1])} 0.5-s slices each)")
    for name, off, on, _, k in rows:
        print(f"{name:<22} {np.median(off):8.1f} {np.median(on):8.1f} {np.median(on) / np.median(off):6.3f} "
              f"{k['cpu_s'] / args.seconds * 100:9.1f} % {k['answer_ms_p50']:9.2f} {k['answer_ms_p95']:8.2f} {k['answer_ms_max']:8.2f}")
    for name, _, _, c, counters in rows:
        bad = sum(v for k, v in c["codes"].items() if k != "200")
        print(f"\n{name}: answer ms at the client p50 / p95 / max (n); non-200: {bad}; "
              f"server throttled {counters['throttled_s']:.2f} s")
        for path, ms in c["ms"].items():
            if ms:
                print(f"  {path:<10} {np.percentile(ms, 50):7.1f} {np.percentile(ms, 95):7.1f} {max(ms):7.1f}  ({len(ms)})")


if __name__ == "__main__":
    main()
