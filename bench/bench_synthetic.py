"""Simulated camera cost: renderer clean vs cluttered, motion blur, frame cache build and memory.

Renders the default crawling scene through the nominal OV5647 calibration (1296x972) on one
OpenCV thread. In the same run, interleaved round by round so machine load hits all rows alike:

1. ms per frame for the clean background (the baseline) and the cluttered one (the default),
   each at blur_samples 1 and 6 (the default), split into the scene render and the sensor model;
2. what the clutter does to a detector: cv2.aruco's default ArucoDetector on those frames
   (ms/frame and rejected candidates), at gain 2 in office light and at gain 8 in a dim room;
3. building a renderer (background included), and (measured first, in a process holding
   nothing else) the real-time camera's frame cache: slots, bytes, the time a full fill takes
   and the process RSS before open, after open and once filled.

    taskset -c 0 python bench/bench_synthetic.py [--frames 12] [--rounds 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd import config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.camera.synthetic import SyntheticCamera  # noqa: E402
from movitd.heap import release_freed_memory  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402

SCENE = """
camera: {{synthetic: {{seed: {seed}, background: {background}, illumination: {illumination}}}}}
markers:
  dictionary: DICT_4X4_50
  reference: {{id: 0, size_mm: 60}}
"""
LIGHTS = {"office, gain 2": (1.0, 2.0), "dim, gain 8": (0.25, 8.0)}  # same paper-white level


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return float("nan")


def cache_table(cal) -> None:
    """Build and fill the real-time camera's cache at a few sizes; RSS from a fresh process state."""
    print("real-time frame cache (config/demo.yaml's scene, 30 fps)")
    demo = config.load(Path(__file__).resolve().parents[1] / "config" / "demo.yaml")
    print(f"{'cache_mb':>8} {'slots':>6} {'MiB':>6} {'fill s':>7} {'ms/slot':>8} {'RSS before':>11} {'RSS open':>9} {'RSS filled':>11}")
    for mb in (0.0, 24.0, 48.0):
        sc = dataclasses.replace(demo.camera.synthetic, cache_mb=mb)
        cfg = dataclasses.replace(demo, camera=dataclasses.replace(demo.camera, synthetic=sc))
        before = rss_mb()
        cam = SyntheticCamera(cfg, cal, 4780)
        cam.open()
        opened = rss_mb()
        cache = cam.cache
        while cache is not None and cam.cache_filled_s is None:
            time.sleep(0.05)
        filled = rss_mb()
        if cache is None:
            print(f"{mb:>8g} {'-':>6} {0:>6.1f} {'-':>7} {'-':>8} {before:>11.0f} {opened:>9.0f} {filled:>11.0f}")
        else:
            print(f"{mb:>8g} {cache.slots:>6} {cache.nbytes / 2 ** 20:>6.1f} {cam.cache_filled_s:>7.2f} "
                  f"{cam.cache_filled_s / cache.slots * 1e3:>8.1f} {before:>11.0f} {opened:>9.0f} {filled:>11.0f}")
        cam.close()
        del cam, cache
        release_freed_memory()



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=12, help="frames per measurement")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the table shows the median")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cal = nominal_ov5647((1296, 972))
    exposure_us = 4000
    cache_table(cal)  # first, while the process holds nothing else

    build_ms: dict[str, float] = {}
    renderers: dict[tuple[str, str], Renderer] = {}
    for bg in ("clean", "cluttered"):
        for light, (illum, _) in LIGHTS.items():
            t0 = time.perf_counter()
            renderers[bg, light] = Renderer(config.parse(SCENE.format(seed=args.seed, background=bg, illumination=illum)), cal)
            build_ms.setdefault(bg, (time.perf_counter() - t0) * 1e3)
    release_freed_memory()
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                  cv2.aruco.DetectorParameters())

    render = {(bg, n): [] for bg in ("clean", "cluttered") for n in (1, 6)}
    scene = {k: [] for k in render}
    sensor = {bg: [] for bg in ("clean", "cluttered")}
    detect = {k: [] for k in renderers}
    rejected = {k: [] for k in renderers}
    for r in renderers.values():
        r.render(0.0, exposure_us, 2.0)  # warm texture caches
    k = 0
    for _ in range(args.rounds):
        for bg in ("clean", "cluttered"):
            r = renderers[bg, "office, gain 2"]
            for n in (1, 6):
                tot = sc = 0.0
                for _ in range(args.frames):
                    t_s = k * 0.025
                    k += 1
                    a = time.perf_counter()
                    radiance, _ = r.render_radiance(t_s, exposure_us, blur_samples=n)
                    b = time.perf_counter()
                    r.sensor.expose(radiance, r.sc.illumination, exposure_us, 2.0, shading=r.background.shading)
                    r.scene.truth(t_s, 0)
                    c = time.perf_counter()
                    tot += c - a
                    sc += b - a
                    if n == 1:
                        sensor[bg].append((c - b) * 1e3)
                render[bg, n].append(tot / args.frames * 1e3)
                scene[bg, n].append(sc / args.frames * 1e3)
            for light, (_, gain) in LIGHTS.items():
                rr = renderers[bg, light]
                ms, rej = [], []
                for i in range(args.frames):
                    image, _ = rr.render((k + i) * 0.025, exposure_us, gain)
                    a = time.perf_counter()
                    _, _, rejected_quads = det.detectMarkers(image)
                    ms.append((time.perf_counter() - a) * 1e3)
                    rej.append(len(rejected_quads))
                detect[bg, light].append(statistics.median(ms))
                rejected[bg, light].append(statistics.mean(rej))

    med = statistics.median
    base = med(render["clean", 6])
    print(f"\nsynthetic camera 1296x972, nominal OV5647, exposure {exposure_us} us, one OpenCV thread, "
          f"{args.rounds} rounds x {args.frames} frames, seed {args.seed}")
    print(f"\n{'background':>10} {'blur':>5} {'ms/frame':>9} {'scene ms':>9} {'vs clean@6':>11} {'max fps':>8}")
    for (bg, n), v in render.items():
        print(f"{bg:>10} {n:>5} {med(v):>9.1f} {med(scene[bg, n]):>9.1f} {med(v) / base:>10.2f}x {1000 / med(v):>8.1f}")
    print(f"sensor model + truth per frame: clean {med(sensor['clean']):.1f} ms, cluttered {med(sensor['cluttered']):.1f} ms")
    print(f"renderer build (background included): clean {build_ms['clean']:.0f} ms, cluttered {build_ms['cluttered']:.0f} ms")

    print("\ncv2.aruco default ArucoDetector on these frames (the prototype's detector)")
    print(f"{'background':>10} {'light':>15} {'ms/frame':>9} {'rejected':>9} {'vs clean':>9}")
    for (bg, light), v in detect.items():
        ref = med(detect["clean", light])
        print(f"{bg:>10} {light:>15} {med(v):>9.1f} {med(rejected[bg, light]):>9.0f} {med(v) / ref:>8.2f}x")


if __name__ == "__main__":
    main()
