"""ArUco detector parameters on rendered bracelet scenes: time per frame and markers found.

The same frames (the simulated camera at several distances and speeds) go through each parameter
set in one run; OpenCV's defaults are the baseline. movitd's choice is the row marked *.

    python3 bench/bench_detector.py [--frames 30]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd import config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402
from movitd.vision.detect import MarkerDetector  # noqa: E402

SCENE = """\
camera: {{backend: synthetic, mode: [1296, 972], synthetic: {{seed: {seed}, distance_mm: {distance},
          speed_mm_s: {speed}, illumination: {light}}}}}
markers:
  reference: {{id: 0, size_mm: 60}}
"""
SCENES = [(0, 450, 304, 1.0), (1, 450, 304, 0.6), (2, 450, 900, 1.0), (3, 550, 600, 1.0), (4, 350, 304, 1.0)]
VARIANTS = {
    "OpenCV defaults (3,13,23; C 7)": {},
    "windows 5,25; C 7": dict(adaptiveThreshWinSizeMin=5, adaptiveThreshWinSizeMax=25, adaptiveThreshWinSizeStep=20),
    "window 7; C 7": dict(adaptiveThreshWinSizeMin=7, adaptiveThreshWinSizeMax=7),
    "windows 3,13,23; C 10": dict(adaptiveThreshConstant=10),
    "window 7; C 10": dict(adaptiveThreshWinSizeMin=7, adaptiveThreshWinSizeMax=7, adaptiveThreshConstant=10),
    "windows 5,25; C 18": dict(adaptiveThreshWinSizeMin=5, adaptiveThreshWinSizeMax=25, adaptiveThreshWinSizeStep=20,
                               adaptiveThreshConstant=18),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30, help="per scene")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    cal = nominal_ov5647((1296, 972))
    frames = []
    for seed, distance, speed, light in SCENES:
        cfg = config.parse(SCENE.format(seed=seed, distance=distance, speed=speed, light=light))
        renderer = Renderer(cfg, cal)
        frames += [renderer.render(i * 0.07, 4000, 2.0)[0].copy() for i in range(a.frames)]
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    ours = MarkerDetector("DICT_4X4_50", set(range(21)), cal)._aruco.getDetectorParameters()
    rows = dict(VARIANTS)
    rows["* movitd (windows 5,25; C 10)"] = {k: getattr(ours, k) for k in (
        "adaptiveThreshWinSizeMin", "adaptiveThreshWinSizeMax", "adaptiveThreshWinSizeStep", "adaptiveThreshConstant")}
    print(f"{len(frames)} frames 1296x972 from {len(SCENES)} scenes (distance 350-550 mm, 304-900 mm/s, light 0.6-1)")
    print("| parameters                       | ms/frame | markers found | vs defaults |")
    print("|----------------------------------|----------|---------------|-------------|")
    base = None
    for name, overrides in rows.items():
        params = cv2.aruco.DetectorParameters()
        for k, v in overrides.items():
            setattr(params, k, v)
        det = cv2.aruco.ArucoDetector(dictionary, params)
        found = 0
        t0 = time.perf_counter()
        for f in frames:
            _, ids, _ = det.detectMarkers(f)
            found += 0 if ids is None else int((ids <= 20).sum())
        ms = 1e3 * (time.perf_counter() - t0) / len(frames)
        base = base or (ms, found)
        print(f"| {name:<32} | {ms:8.2f} | {found:13d} | {ms / base[0]:5.2f}x time, {found - base[1]:+d} |")


if __name__ == "__main__":
    main()
