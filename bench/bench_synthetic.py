"""Simulated camera speed: ms per 1296x972 frame against blur_samples, so `movitd run` keeps up live.

Renders the default crawling scene through the nominal OV5647 calibration. One sample (no
motion blur sub-renders) is the baseline; the blur_samples runs are interleaved with it in
the same run so machine load hits all rows alike. Also splits a frame into the scene render
(pinhole canvas + distortion remap) and the sensor model (noise, quantisation).

    python bench/bench_synthetic.py [--frames 40] [--rounds 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd import config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402

SCENE = """
markers:
  dictionary: DICT_4X4_50
  reference: {id: 0, size_mm: 60}
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=40, help="frames per measurement")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds; the table shows median and best")
    args = ap.parse_args()

    cfg = config.parse(SCENE)
    cal = nominal_ov5647((1296, 972))
    t0 = time.perf_counter()
    renderer = Renderer(cfg, cal)
    build_ms = (time.perf_counter() - t0) * 1e3
    fps = cfg.camera.fps
    exposure_us = 4000
    samples = (1, 3, 6)
    frame_ms: dict[int, list[float]] = {n: [] for n in samples}
    scene_ms: dict[int, list[float]] = {n: [] for n in samples}
    sensor_ms: list[float] = []
    renderer.render(0.0, exposure_us, 2.0)  # warm the texture cache
    k = 0
    for _ in range(args.rounds):
        for n in samples:
            t_total = t_scene = 0.0
            for _ in range(args.frames):
                t_s = k / fps
                k += 1
                a = time.perf_counter()
                radiance, _ = renderer.render_radiance(t_s, exposure_us, blur_samples=n)
                b = time.perf_counter()
                renderer.sensor.expose(radiance, 1.0, exposure_us, 2.0)
                renderer.scene.truth(t_s, 0)
                c = time.perf_counter()
                t_scene += b - a
                t_total += c - a
                if n == 1:
                    sensor_ms.append((c - b) * 1e3)
            frame_ms[n].append(t_total / args.frames * 1e3)
            scene_ms[n].append(t_scene / args.frames * 1e3)

    base = statistics.median(frame_ms[1])
    print(f"synthetic camera, {cal.size[0]}x{cal.size[1]}, nominal OV5647, exposure {exposure_us} us, "
          f"{args.rounds} rounds x {args.frames} frames (renderer built in {build_ms:.0f} ms)")
    print(f"{'blur_samples':>12} {'ms/frame med':>13} {'best':>7} {'scene ms':>9} {'vs 1 sample':>12} {'max fps':>8}")
    for n in samples:
        med = statistics.median(frame_ms[n])
        print(f"{n:>12} {med:>13.1f} {min(frame_ms[n]):>7.1f} {statistics.median(scene_ms[n]):>9.1f} "
              f"{med / base:>11.2f}x {1000.0 / med:>8.1f}")
    print(f"sensor model + truth (per frame, median): {statistics.median(sensor_ms):.1f} ms; "
          f"camera.fps {fps:g} needs <= {1000.0 / fps:.1f} ms")


if __name__ == "__main__":
    main()
