"""Per-frame cost on one core, movitd (tracking by prediction) vs the prototype's method, same frames.

Frames: the simulated camera's cluttered scene (textured bedding and floor, robot-frame bars,
toys, highlights, light falloff) at gain `--gain` and exposure `--exposure-us`, four bracelets and
the reference in view, at 1296x972 and 640x480. Both methods see the very same frames in the same
run, and are scored against the renderer's truth as bench/bench_tracking.py scores them.

Also: movitd's frames by what they searched beyond the re-find (nothing, an acquisition tile, the
border while a limb is out of view, a window, the whole frame) and their cost: what its p95 is made of.

Methods: movitd as installed, "numpy" (movitd with its compiled kernel, vision/kernels/, switched
off: what a machine without a C compiler runs) and the prototype's method.

It prints, per resolution: ms/frame p50/p95 of the methods and the prototype/movitd ratio; accuracy (mean, p95,
tracked %, outliers > 37.3 mm); Python-level calls per frame (cProfile's primitive call count
over the same frames, a separate pass: the Pi's per-call overhead grows more than OpenCV's inner
loops). Then re-acquisition after every marker vanishes for 1 s (frames from their return until
the reference and every eligible limb are valid again), and cost against the markers in view.
The Pi 3 projection divides by a per-core factor: a Pi 3 core (Cortex-A53, 1.2 GHz) is taken as
10-20x slower than this machine's core for OpenCV work, the estimate given in issue #7 (not
measured here: there is no Pi on this machine).

    taskset -c 0 python3 bench/bench_speed.py [--seeds 2] [--frames 120] [--gain 6] [--exposure-us 2500] [--repeat 3]

The script also pins itself to one core (sched_setaffinity) and sets cv2.setNumThreads(1).
The frames it holds are left out of the garbage collector's scans (gc.freeze), as the daemon leaves
out what its start-up made; `--no-freeze` keeps them in.
Cost is the tracking thread's CPU time (time.thread_time): on a machine shared with other work,
wall time also counts the time the core spent on someone else. The frames are rendered first and
each method then runs over all of them in turn (interleaved per frame, the prototype's full-frame
search evicted movitd's working set from the caches every frame, which the robot never sees).
With `--repeat`, a frame's cost is its least over the passes, and the passes take turns between
the seeds and the methods: a slow spell of a shared machine, seconds long, lands on one pass of a
method's, not on all of them.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import gc
import os
import pstats
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_tracking import OUTLIER_MM, Score, visible_objects  # noqa: E402
from movitd import config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.camera.modes import ov5647_row_time_s  # noqa: E402
from movitd.camera.base import Frame  # noqa: E402
from movitd.pipeline import Tracker, TrackerOptions  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402
from movitd.vision.geometry import marker_set  # noqa: E402

SCENE = """\
camera: {{backend: synthetic, mode: [{w}, {h}], fps: 40, exposure_us: {exposure}, gain: {gain},
          synthetic: {{seed: {seed}, distance_mm: {distance}, speed_mm_s: 304}}}}
markers:
  dictionary: DICT_4X4_50
  reference: {{id: 0, size_mm: 60}}
{singles}"""
METHODS = ("movitd", "numpy", "prototype")  # numpy: movitd with its compiled kernel (vision/kernels/) switched off
KERNEL_MODULES = ("movitd.vision.edges", "movitd.vision.detect", "movitd.vision.pose", "movitd.vision.search",
                  "movitd.vision.uncertainty")
PI3_FACTORS = (10.0, 20.0)  # issue #7: a Pi 3 core is ~10-20x slower than a current x86 core for this work
FPS = 40.0


def scene(seed: int, size: tuple[int, int], gain: float, exposure_us: int, distance: float, singles: str = ""):
    cfg = config.parse(SCENE.format(w=size[0], h=size[1], exposure=exposure_us, gain=gain, seed=seed,
                                    distance=distance, singles=singles))
    cal = nominal_ov5647(cfg.camera.mode)
    markers = marker_set(cfg.markers)
    # the robot's rolling shutter (the OV5647's line time in this mode): the frames are rendered through it,
    # and movitd takes the skew out of every face as it does on the robot (vision/shutter.py)
    row_time = ov5647_row_time_s(size)
    trackers = {m: Tracker(markers, cfg.markers.dictionary, cal,
                           TrackerOptions(method="prototype" if m == "prototype" else "movit", row_time_s=row_time))
                for m in METHODS}
    return cfg, cal, Renderer(cfg, cal, row_time_s=row_time), markers, trackers


@contextlib.contextmanager
def kernel(method: str):
    """The "numpy" method runs with the compiled kernel switched off (what a machine without a C
    compiler runs); the others as installed."""
    if method != "numpy":
        yield
        return
    saved = {name: sys.modules[name].compiled for name in KERNEL_MODULES}
    for name in KERNEL_MODULES:
        sys.modules[name].compiled = None
    try:
        yield
    finally:
        for name, value in saved.items():
            sys.modules[name].compiled = value


def process(method: str, tracker: Tracker, frame: Frame):
    with kernel(method):
        return tracker.process(frame)


def frames(renderer: Renderer, n: int, exposure_us: int, gain: float, hidden: tuple[float, float] | None = None):
    """(Frame, truth) at 40 fps; markers not drawn between hidden[0] and hidden[1] seconds."""
    for i in range(n):
        t_s = i / FPS
        t_ns = int(t_s * 1e9)
        draw = hidden is None or not (hidden[0] <= t_s < hidden[1])
        image, truth = renderer.render(t_s, exposure_us, gain, t_ns=t_ns, draw_markers=draw)
        yield Frame(image, i, t_ns, exposure_us, gain, truth=truth), truth


def accuracy_and_cost(seeds: int, n: int, size: tuple[int, int], gain: float, exposure_us: int,
                      distances: list[float], repeat: int = 1,
                      freeze: bool = True) -> tuple[dict[str, Score], dict[str, list[float]], dict[str, float]]:
    scores = {m: Score() for m in METHODS}
    ms = {m: [] for m in METHODS}
    calls = {m: 0.0 for m in METHODS}
    stages: dict[str, float] = {}
    kinds: list[str] = []  # movitd's frames by what they searched (search_kinds), in ms["movitd"]'s order
    held = []  # per seed: its trackers and its frames, rendered first
    for seed in range(seeds):
        cfg, cal, renderer, markers, trackers = scene(seed, size, gain, exposure_us, distances[seed % len(distances)])
        # the frames rendered first, then each method over all of them in turn: one method's working
        # set does not evict another's from the caches between frames, as it would not on the robot
        held.append((seed, trackers, [(frame, truth, visible_objects(renderer, markers, truth, cal.size))
                                      for frame, truth in frames(renderer, n, exposure_us, gain)]))
    if freeze:
        # what is here now the collector no longer scans, as the daemon leaves out what its start-up
        # made (service.py): the frames held here are this bench's, and with them scanned a full
        # collection lands on some frame's time (p95 ~10 % higher at 1296x972)
        gc.freeze()
    # --repeat: more passes, each with a fresh tracker; a frame's cost is its least over them (what the
    # machine's other work added is gone; the work itself is the same every pass). The passes take turns
    # between the seeds and the methods, a method's passes over a seed ~10 s apart: a slow spell of the
    # machine (a VM's neighbours, seconds long) then falls on one of them, not on all, whichever method
    # it is (back to back, movitd's three passes over a seed took ~0.4 s, and one spell raised them all)
    passes: dict[tuple[int, str], list[list[float]]] = {(seed, m): [] for seed, trackers, _ in held for m in trackers}
    for k in range(repeat):
        for seed, trackers, recorded in held:
            for m in trackers:
                tracker = trackers[m] if k == 0 else scene(seed, size, gain, exposure_us,
                                                           distances[seed % len(distances)])[4][m]
                times = []
                with kernel(m):
                    for frame, truth, eligible in recorded:
                        t0 = time.thread_time()
                        record = tracker.process(frame)
                        dt = time.thread_time() - t0
                        times.append(1e3 * dt)
                        if k == 0:
                            scores[m].add(record, truth, eligible, dt)
                passes[(seed, m)].append(times)
    for seed, trackers, recorded in held:
        for m in trackers:
            ms[m] += list(np.min(np.array(passes[(seed, m)]), axis=0))
        kinds += search_kinds(scene(seed, size, gain, exposure_us, distances[seed % len(distances)])[4]["movitd"],
                              [frame for frame, _, _ in recorded])
    gc.unfreeze()
    for seed, _, recorded in held:
        # Python-level calls per frame: a second pass over the same frames under cProfile
        for m in METHODS:
            tracker = scene(seed, size, gain, exposure_us, distances[seed % len(distances)])[4][m]
            prof = cProfile.Profile()
            with kernel(m):
                prof.enable()
                for frame, _, _ in recorded:
                    tracker.process(frame)
                prof.disable()
            st = pstats.Stats(prof)
            calls[m] += st.prim_calls / len(recorded) / seeds
            if m == "movitd":
                for stage, share in stage_shares(st).items():
                    stages[stage] = stages.get(stage, 0.0) + share / seeds
    return scores, ms, calls, stages, kinds


KINDS = ("plain", "tile", "border", "window", "whole frame")


def search_kinds(tracker: Tracker, frames: list[Frame]) -> list[str]:
    """What each frame searched beyond the re-find (a pass of its own, untimed: the spy costs calls):
    nothing ("plain"), an acquisition tile, the border (a limb out of view), a window (with or
    without an acquisition), or the whole frame."""
    out = []
    find = tracker.planner.search.find

    def spy(gray, windows, acquire, whole=False, **kw):
        acquisition = "border" if tracker.planner.search.on_border else "tile"
        out[-1] = "whole frame" if whole else "window" if windows else acquisition if acquire else out[-1]
        return find(gray, windows, acquire, whole, **kw)

    tracker.planner.search.find = spy
    for frame in frames:
        out.append("plain")
        tracker.process(frame)
    return out


STAGES = {  # (file name, function) -> where movitd's per-frame time goes
    "re-find from predicted corners (detect.py track)": ("detect.py", "track"),
    "ArUco in windows and the acquisition": ("detect.py", "quads"),
    "corner refinement and checks after ArUco": ("detect.py", "refine"),
    "acquisition, tiles or border (ArUco included)": ("search.py", "_acquire"),
    "pose: bracelets and singles (pose.py)": ("pose.py", "solve"),
    "reference over time (reference.py)": ("reference.py", "update"),
    "sigma_mm (uncertainty.py)": ("uncertainty.py", "object_sigmas_mm"),
}


def stage_shares(st: pstats.Stats) -> dict[str, float]:
    """Share of Tracker.process's cumulative time in each stage (cProfile, so relative, not absolute)."""
    total = sum(v[3] for k, v in st.stats.items() if k[0].endswith("pipeline.py") and k[2] == "process")
    out = {}
    for stage, (file, func) in STAGES.items():
        ct = sum(v[3] for k, v in st.stats.items() if k[0].endswith(file) and k[2] == func)
        out[stage] = ct / max(total, 1e-12)
    return out


def reacquisition(seed: int, size: tuple[int, int], gain: float, exposure_us: int, distance: float) -> dict[str, str]:
    """Frames, after every marker comes back from a 1 s absence, until the reference and all eligible limbs are valid."""
    hidden = (1.0, 2.0)
    cfg, cal, renderer, markers, trackers = scene(seed, size, gain, exposure_us, distance)
    back: dict[str, int | None] = {m: None for m in METHODS}
    ref_back: dict[str, int | None] = {m: None for m in METHODS}
    k = -1
    for frame, truth in frames(renderer, int(3.0 * FPS), exposure_us, gain, hidden):
        t_s = frame.seq / FPS
        eligible = visible_objects(renderer, markers, truth, cal.size)
        for m, tracker in trackers.items():
            record = process(m, tracker, frame)
            if t_s < hidden[1]:
                continue
            k = int(round((t_s - hidden[1]) * FPS))
            if ref_back[m] is None and record.reference.valid and not record.reference.held:
                ref_back[m] = k + 1
            limbs_ok = all(s.valid for n, s in record.limbs.items() if eligible.get(n))
            if back[m] is None and record.reference.valid and not record.reference.held and limbs_ok:
                back[m] = k + 1
    return {m: f"reference {ref_back[m] or 'never'}, all {back[m] or 'never'}" for m in METHODS}


def cost_by_markers(size: tuple[int, int], gain: float, exposure_us: int, n: int) -> list[tuple[str, int, dict[str, float]]]:
    """ms/frame p50 against the markers in view: none (all hidden), the reference alone, the reference
    with 5 and with 20 single markers (no bracelets), and the bench's own scene (reference + 4 bracelets)."""
    out = []
    for label, singles in (("hidden", None), ("reference", 0), ("ref + 5 singles", 5), ("ref + 20 singles", 20),
                           ("ref + 4 bracelets", -1)):
        text = ""
        if singles is not None and singles >= 0:
            text = "  bracelets: {}\n" + ("  singles:\n" if singles else "") + "".join(
                f"    s{i}: {{id: {21 + i}, size_mm: 15}}\n" for i in range(singles))
        cfg, cal, renderer, markers, trackers = scene(0, size, gain, exposure_us, 450.0, text)
        times = {m: [] for m in METHODS}
        drawn = []
        hidden = (0.0, 1e9) if singles is None else None
        for frame, truth in frames(renderer, n, exposure_us, gain, hidden):
            corners = renderer.true_corners(truth) if truth.markers_drawn else {}
            drawn.append(sum(1 for faces in truth.face_view_deg.values() for mid, deg in faces.items()
                             if deg < 90 and mid in corners and _inside(corners[mid], cal.size)))
            for m, tracker in trackers.items():
                with kernel(m):
                    t0 = time.thread_time()
                    tracker.process(frame)
                    times[m].append(1e3 * (time.thread_time() - t0))
        out.append((label, int(np.median(drawn)), {m: float(np.median(v[5:])) for m, v in times.items()}))
    return out


def _inside(c: np.ndarray, size: tuple[int, int]) -> bool:
    return bool(np.all(c >= 0) and np.all(c[:, 0] < size[0]) and np.all(c[:, 1] < size[1]))


def one_core() -> None:
    """This process on core 0 and OpenCV on one thread: the figures are one core's."""
    try:
        os.sched_setaffinity(0, {0})
    except (AttributeError, OSError):
        pass
    cv2.setNumThreads(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--frames", type=int, default=120, help="per seed, at 40 fps")
    ap.add_argument("--gain", type=float, default=6.0)
    ap.add_argument("--exposure-us", type=int, default=2500)
    ap.add_argument("--distances", default="375,450")
    ap.add_argument("--repeat", type=int, default=1,
                    help="passes per method over the same frames; each frame's cost is its least (a noisy machine)")
    ap.add_argument("--no-freeze", action="store_true",
                    help="the collector also scans the frames this bench holds (the daemon never has them)")
    a = ap.parse_args()
    one_core()
    distances = [float(d) for d in a.distances.split(",")]
    from movitd.vision import edges
    print(f"compiled kernel (vision/kernels/): {'built' if edges.compiled is not None else 'NOT BUILT'}; "
          f"'numpy' is movitd with it switched off")
    print(f"one core (cv2 threads {cv2.getNumThreads()}, affinity {sorted(os.sched_getaffinity(0))}), "
          f"cluttered scene, gain {a.gain}, exposure {a.exposure_us} us, {a.seeds} seeds x {a.frames} frames"
          f"{f', least of {a.repeat} passes a frame' if a.repeat > 1 else ''}, "
          f"{'the held frames scanned by the collector' if a.no_freeze else 'the held frames left out of the collector (gc.freeze)'}, "
          f"reference at {a.distances} mm")
    print("| size     | method    | p50 ms | p95 ms | mean mm | p95 mm | tracked % | outliers % | calls/frame |")
    print("|----------|-----------|--------|--------|---------|--------|-----------|------------|-------------|")
    p95 = {}
    shares: dict = {}
    by_kind: dict = {}
    for size in ((1296, 972), (640, 480)):
        scores, ms, calls, stages, kinds = accuracy_and_cost(a.seeds, a.frames, size, a.gain, a.exposure_us,
                                                             distances, a.repeat, not a.no_freeze)
        shares[size] = stages
        by_kind[size] = kinds, ms["movitd"]
        for m in METHODS:
            s, t = scores[m], np.array(ms[m])
            e = np.array(s.errors) if s.errors else np.array([np.nan])
            print(f"| {size[0]}x{size[1]:<4} | {m:<9} | {np.median(t):6.2f} | {np.percentile(t, 95):6.2f} | "
                  f"{np.mean(e):7.2f} | {np.percentile(e, 95):6.2f} | {s.tracked_pct:9.1f} | "
                  f"{s.outlier_pct:10.2f} | {calls[m]:11.0f} |")
            p95[(size, m)] = float(np.percentile(t, 95))
        r50 = np.median(ms["prototype"]) / np.median(ms["movitd"])
        r95 = np.percentile(ms["prototype"], 95) / np.percentile(ms["movitd"], 95)
        n50 = np.median(ms["prototype"]) / np.median(ms["numpy"])
        n95 = np.percentile(ms["prototype"], 95) / np.percentile(ms["numpy"], 95)
        print(f"| {size[0]}x{size[1]:<4} | ratio     | prototype/movitd: p50 {r50:.1f}x, p95 {r95:.1f}x "
              f"(without the kernel: p50 {n50:.1f}x, p95 {n95:.1f}x) |")
    print()
    print("what sets movitd's p95: its frames by what they searched beyond the re-find, ms/frame (the costliest "
          f"5 % at 1296x972 are {int(round(0.05 * len(by_kind[(1296, 972)][0])))} frames)")
    for size, (kinds, t) in by_kind.items():
        row = []
        for kind in KINDS:
            v = np.array([x for k, x in zip(kinds, t) if k == kind])
            row.append(f"{kind} {len(v)}" + (f" (p50 {np.median(v):.2f}, max {v.max():.2f})" if len(v) else ""))
        print(f"  {size[0]}x{size[1]}: " + "; ".join(row))
    print()
    print("where movitd's time goes (share of Tracker.process under cProfile; the rest is the pipeline's own glue):")
    for stage in STAGES:
        print(f"  {stage:<50} " + "  ".join(f"{s[0]}x{s[1]}: {100 * shares[s][stage]:4.1f} %" for s in shares))
    print()
    for size in ((1296, 972), (640, 480)):
        fps = ", ".join(f"{1e3 / (p95[(size, 'movitd')] * f):.1f} fps at {f:.0f}x" for f in PI3_FACTORS)
        proto = ", ".join(f"{1e3 / (p95[(size, 'prototype')] * f):.1f}" for f in PI3_FACTORS)
        print(f"projected Pi 3, {size[0]}x{size[1]}, from p95: movitd {fps}; prototype {proto} "
              f"(per-core factor: issue #7's estimate, not measured)")
    print()
    print("re-acquisition after every marker vanishes for 1 s (frames after their return until valid):")
    for size in ((1296, 972), (640, 480)):
        r = reacquisition(0, size, a.gain, a.exposure_us, distances[0])
        print(f"  {size[0]}x{size[1]}: " + "; ".join(f"{m}: {v}" for m, v in r.items()))
    print()
    print("cost against the markers in view (1296x972, p50 ms/frame):")
    print("| scene             | markers in view | movitd | numpy  | prototype |")
    print("|-------------------|-----------------|--------|--------|-----------|")
    for label, count, t in cost_by_markers((1296, 972), a.gain, a.exposure_us, 40):
        print(f"| {label:<17} | {count:15d} | {t['movitd']:6.2f} | {t['numpy']:6.2f} | {t['prototype']:9.2f} |")
    print(f"outliers: position error > {OUTLIER_MM} mm")


if __name__ == "__main__":
    main()
