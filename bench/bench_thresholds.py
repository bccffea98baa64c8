"""ArUco's adaptive-threshold settings on the images movitd really gives it, replayed.

Every ArUco call movitd makes while tracking is recorded (the image it ran on, the perimeter limits,
the threshold mode): the cluttered scene of bench/bench_speed.py (1296x972, gain 6, 2.5 ms, two
seeds) and the simulator's dim-fast-small and clutter-touching scenarios. Each kind of call is then
replayed with other threshold window sizes and offsets, on one core, and the table shows µs a call
(least of --repeat) and the configured markers each setting keeps, loses and adds against what the
call found in the run:

- acquisition tiles of a decimated frame (box-filtered, half the noise): "decimated";
- search windows at full resolution or scaled: "window";
- the two-pass setting of small faces and full-resolution tiles: "tuned".

    python3 bench/bench_thresholds.py [--frames 120] [--repeat 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_accuracy  # noqa: E402
import bench_speed  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.camera.base import Frame  # noqa: E402
from movitd.pipeline import Tracker, TrackerOptions  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402
from movitd.vision import detect  # noqa: E402
from movitd.vision.geometry import marker_set  # noqa: E402

# (window px, offset grey levels) tried for the single-pass modes; (min, max, offset) for the two-pass one
SINGLE = [(13, 10), (13, 15), (19, 10), (19, 15), (25, 10), (25, 13), (25, 15), (25, 18)]
TWO_PASS = [(5, 25, 10), (5, 25, 13), (5, 19, 10), (7, 19, 10)]


def record_calls(frames: int) -> list[tuple]:
    """(image, perimeter, mode, ids found) of every ArUco call movitd makes on the bench scenes."""
    calls: list[tuple] = []
    original = detect.MarkerDetector.quads

    def quads(self, image, perimeter_px=None, thresholds="tuned"):
        out = original(self, image, perimeter_px, thresholds)
        calls.append((image.copy(), perimeter_px, thresholds, set(out[1])))
        return out

    detect.MarkerDetector.quads = quads
    try:
        for seed in (0, 1):
            _, cal, renderer, markers, trackers = bench_speed.scene(seed, (1296, 972), 6.0, 2500, [375, 450][seed])
            tracker = trackers["movitd"]
            for frame, _ in bench_speed.frames(renderer, frames, 2500, 6.0):
                tracker.process(frame)
        for scenario in ("dim-fast-small", "clutter-touching"):
            cfg = bench_accuracy.scene_config(scenario, 0, bench_accuracy.REFERENCES["flat"])
            cal = nominal_ov5647(cfg.camera.mode)
            renderer, markers = Renderer(cfg, cal), marker_set(cfg.markers)
            tracker = Tracker(markers, cfg.markers.dictionary, cal, TrackerOptions())
            exposure, gain = cfg.camera.exposure_us, cfg.camera.gain
            for i in range(frames):
                image, _ = renderer.render(i / cfg.camera.fps, exposure, gain, t_ns=int(i * 25e6))
                tracker.process(Frame(image, i, int(i * 25e6), exposure, gain))
    finally:
        detect.MarkerDetector.quads = original
    return calls


def replay(calls: list[tuple], mode: str, win: tuple[int, int], offset: int, repeat: int) -> tuple[float, int, int, int]:
    """µs a call, and markers kept / lost / new against the run, for the calls of `mode`."""
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    detector = detect.MarkerDetector("DICT_4X4_50", set(range(25)), nominal_ov5647((1296, 972)))
    total = kept = lost = new = n = 0
    for image, perimeter, kind, found in calls:
        if kind != mode:
            continue
        p = detector._params_for(image.shape, perimeter, kind)  # the perimeter limits movitd set, then the thresholds tried
        p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax = win
        p.adaptiveThreshWinSizeStep = max(win[1] - win[0], 1)
        p.adaptiveThreshConstant = offset
        aruco.setDetectorParameters(p)
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter_ns()
            _, ids, _ = aruco.detectMarkers(image)
            best = min(best, time.perf_counter_ns() - t0)
        got = {int(i) for i in ids.ravel()} & set(range(25)) if ids is not None else set()  # the scenes' ids
        found = found & set(range(25))
        total += best
        n += 1
        kept, lost, new = kept + len(got & found), lost + len(found - got), new + len(got - found)
    return total / max(n, 1) / 1e3, kept, lost, new


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=120, help="per scene")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    bench_speed.one_core()
    calls = record_calls(a.frames)
    current = detect._detector_parameters(detect.DetectorOptions())
    print(f"{len(calls)} ArUco calls recorded; movitd's settings: window {current.adaptiveThreshWinSizeMax} px, "
          f"offset {current.adaptiveThreshConstant:g} (\"decimated\": {detect.DECIMATED_THRESHOLD_OFFSET:g})")
    print("| calls | n | threshold window px | offset | us/call | kept | lost | new |")
    print("|---|---|---|---|---|---|---|---|")
    for mode, settings in (("decimated", [((w, w), c) for w, c in SINGLE]), ("window", [((w, w), c) for w, c in SINGLE]),
                           ("tuned", [((lo, hi), c) for lo, hi, c in TWO_PASS])):
        n = sum(1 for c in calls if c[2] == mode)
        for win, offset in settings:
            us, kept, lost, new = replay(calls, mode, win, offset, a.repeat)
            label = f"{win[0]}" if win[0] == win[1] else f"{win[0]} and {win[1]}"
            print(f"| {mode} | {n} | {label} | {offset} | {us:.0f} | {kept} | {lost} | {new} |")


if __name__ == "__main__":
    main()
