"""Acquisition: does movitd find every marker a full detector finds, and at what cost while a limb hides?

Three parts, each against a baseline in the same run:

1. Recall. Frame by frame, the ids OpenCV's default detector (cv2.aruco.ArucoDetector with default
   parameters, the prototype's detector) finds against the ids movitd's tracker finds in the same
   frame, pooled per source: the real images of ../shared/testdata (ChArUco photos, the ArUco video),
   printed boards rendered through a hand-held camera (markers touching at their corners, tight and
   spaced grids, oblique, small faces at 640x480) and the crawling scenes (normal, limb-hidden).
   Also the frames with a valid reference, movitd against the prototype's method, and on the boards,
   whose true pose is known, how far each valid reference is turned from it (a small flat reference
   seen head-on pins its turn down poorly: a frame's two IPPE poses then both lie degrees off).
2. Cost by state on the limb-hidden scene (bracelets tucked under the body inside the view): every
   frame is put in one state, "re-acquiring" (a limb shows a face but is not valid yet), "hidden
   inside" (a limb's bracelet hidden while it is inside the view), "outside" (a limb out of view),
   "tracked", or "starting" (before every limb in view was first valid: the start-up's whole-frame
   search); ms/frame (this thread's CPU time) of movitd and the prototype, and their ratio.
   Re-acquisition delay: frames from a limb's first frame back in view until it is valid.
3. With --callgrind: x86 instructions per frame by state (valgrind's callgrind, which counts the same
   on a loaded machine), the frames rendered first and replayed under valgrind, one dump a frame
   (CALLGRIND_DUMP_STATS through a three-line helper compiled with gcc). The Pi 3 projection from
   them names its factors: A53 instructions per x86 instruction (1.0-1.3: an estimate, AArch64 has
   more registers but OpenCV's NEON paths are narrower than its AVX2 ones) and instructions a cycle
   at 1.2 GHz (0.5-0.8, the A53's in-order pipeline on this code: an estimate, issue 24's).

    taskset -c 0 python3 bench/bench_acquisition.py [--frames 160] [--seeds 2] [--repeats 3] [--callgrind]
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_speed import FPS, one_core  # noqa: E402
from bench_tracking import visible_objects  # noqa: E402
from movitd import calibration, config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.camera.base import Frame  # noqa: E402
from movitd.camera.modes import ov5647_row_time_s  # noqa: E402
from movitd.pipeline import Tracker, TrackerOptions  # noqa: E402
from movitd.sim import boards  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402
from movitd.vision.geometry import marker_set  # noqa: E402
from movitd.vision.pose import angle_deg  # noqa: E402

TESTDATA = Path(__file__).resolve().parents[2] / "shared" / "testdata"
SCENE = """\
camera: {{backend: synthetic, mode: [{w}, {h}], fps: 40, exposure_us: 2500, gain: 6,
          synthetic: {{seed: {seed}, distance_mm: {distance}, speed_mm_s: 304, scenario: {scenario}}}}}
markers:
  dictionary: DICT_4X4_50
  reference: {{id: 0, size_mm: 60}}
"""
STATES = ("tracked", "outside", "hidden inside", "re-acquiring", "starting")
A53_PER_X86 = (1.0, 1.3)  # A53 instructions per x86 instruction for this work: an estimate
A53_IPC = (0.5, 0.8)  # instructions a cycle at 1.2 GHz: an estimate (issue 24)
A53_HZ = 1.2e9
CALLGRIND_HELPER = """#include <valgrind/callgrind.h>
void frame_start(void) { CALLGRIND_ZERO_STATS; CALLGRIND_TOGGLE_COLLECT; }
void frame_end(void) { CALLGRIND_TOGGLE_COLLECT; CALLGRIND_DUMP_STATS; }
"""


# --- sources --------------------------------------------------------------------------------

def flat_config(dictionary: str, reference: int, ids, size_mm: float):
    """A recording's markers: one as the reference, the others singles."""
    singles = "".join(f"    m{i}: {{id: {i}, size_mm: {size_mm}}}\n" for i in ids if i != reference)
    return config.parse(f"markers:\n  dictionary: {dictionary}\n  reference: {{id: {reference}, size_mm: {size_mm}}}\n"
                        f"  bracelets: {{}}\n  singles:\n{singles}")


def real_sources():
    """(name, markers config, calibration, grey frames, row time) of ../shared/testdata, when present."""
    if not TESTDATA.is_dir():
        print(f"({TESTDATA} absent: the real recordings are left out)")
        return
    folder = TESTDATA / "opencv-charuco"
    yield ("ChArUco photos (real)", flat_config("DICT_6X6_250", 8, range(17), 20.0),
           calibration.load(folder / "tutorial_camera_charuco.yml"),
           [cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in sorted(glob.glob(str(folder / "img_0*.jpg")))])
    folder = TESTDATA / "aruco-single"
    cap, frames = cv2.VideoCapture(str(folder / "video.avi")), []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    yield ("ArUco video (real)", flat_config("DICT_ARUCO_ORIGINAL", 101, [101, 601, 701, 801, 901, 1001], 50.0),
           calibration.load(folder / "intrinsics.yml"), frames)


_MARKER_FROM_BOARD = np.diag([1.0, -1.0, -1.0])  # a marker's z points out of the sheet, the board's into it


def board_sources(n: int):
    """Printed boards through a hand-held camera at 640x480: every layout, head-on to oblique; with
    each frame's true turn of the reference (its marker frame: the board's, y and z flipped)."""
    size = (640, 480)
    cal = nominal_ov5647(size)
    for layout in boards.LAYOUTS:
        for tilt, distance in ((0, 300), (45, 300), (55, 400)):
            board = boards.Board.make("DICT_ARUCO_ORIGINAL", layout, 5, 7, 20.0)
            rng = np.random.default_rng(tilt)
            sheet = board.sheet()
            poses = boards.shaky(boards.view(distance, tilt, 10), n, rng)
            frames = [boards.render(board, sheet, pose, cal.camera_matrix, size, rng)[0] for pose in poses]
            yield (f"board {layout} {tilt} deg", flat_config("DICT_ARUCO_ORIGINAL", board.centre_id(), board.ids, 20.0),
                   cal, frames, [pose.R @ _MARKER_FROM_BOARD for pose in poses])



def crawl(seed: int, size: tuple[int, int], scenario: str, n: int, distance: float = 450.0):
    """The simulated robot's frames through the OV5647's rolling shutter, with their truth."""
    cfg = config.parse(SCENE.format(w=size[0], h=size[1], seed=seed, distance=distance, scenario=scenario))
    cal = nominal_ov5647(size)
    renderer = Renderer(cfg, cal, row_time_s=ov5647_row_time_s(size))
    markers = marker_set(cfg.markers)
    out = []
    for i in range(n):
        t_ns = int(i / FPS * 1e9)
        image, truth = renderer.render(i / FPS, 2500, 6.0, t_ns=t_ns)
        out.append((Frame(image, i, t_ns, 2500, 6.0, truth=truth), truth,
                    visible_objects(renderer, markers, truth, cal.size)))
    return cfg, cal, renderer, markers, out


def tracker_for(cfg, cal, method: str, row_time_s: float | None) -> Tracker:
    """"movitd" (inline acquisition), "behind" (its sweep on a thread of its own, as the daemon runs it)
    or "prototype"."""
    return Tracker(marker_set(cfg.markers), cfg.markers.dictionary, cal,
                   TrackerOptions(method="prototype" if method == "prototype" else "movit", row_time_s=row_time_s,
                                  acquire_behind=method == "behind"))


# --- 1. recall ------------------------------------------------------------------------------

def recall(name: str, cfg, cal, images: list[np.ndarray], row_time_s: float | None = None,
           method: str = "movitd", truth: list[np.ndarray] | None = None) -> dict:
    """`method` "behind": the sweep on its thread, the frames paced at 40 fps as a camera paces them.
    `truth`: each frame's true reference rotation, for the turn error of each valid reference."""
    ids = set(marker_set(cfg.markers).owner())
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, cfg.markers.dictionary)),
                                    cv2.aruco.DetectorParameters())
    ours, proto = tracker_for(cfg, cal, method, row_time_s), tracker_for(cfg, cal, "prototype", row_time_s)
    ref = marker_set(cfg.markers).reference
    out = dict(name=name if method == "movitd" else f"{name}, sweep behind", frames=len(images), faces=0, found=0,
               ref_movitd=0, ref_prototype=0, ref_seen=0, err_movitd=[], err_prototype=[])
    start = time.monotonic()
    for k, image in enumerate(images):
        if method == "behind":
            time.sleep(max(0.0, start + k / FPS - time.monotonic()))
        frame = Frame(image, k, int(k / FPS * 1e9), 0, 1.0)
        _, found, _ = aruco.detectMarkers(image)
        seen = {int(i) for i in found.ravel()} & ids if found is not None else set()
        record = ours.process(frame)
        out["faces"] += len(seen)
        out["found"] += len(seen & {d.id for d in ours.last_detections})
        proto_record = proto.process(frame)
        out["ref_movitd"] += record.reference.valid
        out["ref_prototype"] += proto_record.reference.valid
        if truth is not None:
            for key, tracker, valid in (("err_movitd", ours, record.reference.valid),
                                        ("err_prototype", proto, proto_record.reference.valid)):
                if valid and tracker.last_reference_pose is not None:
                    out[key].append(angle_deg(tracker.last_reference_pose.R, truth[k]))
        out["ref_seen"] += any(i in seen for i in ref.ids)
    return out


def recall_table(n: int, n_crawl: int) -> None:
    """Boards `n` frames each, crawling scenes `n_crawl` (the limb-hidden one's returns need 160)."""
    rows = [recall(name, cfg, cal, frames) for name, cfg, cal, frames in real_sources()]
    rows += [recall(name, cfg, cal, frames, truth=turns) for name, cfg, cal, frames, turns in board_sources(n)]
    for scenario in ("normal", "limb-hidden"):
        for size in ((1296, 972), (640, 480)):
            cfg, cal, _, _, frames = crawl(0, size, scenario, n_crawl)
            for method in ("movitd", "behind"):
                os.sched_setaffinity(0, {0, 1} if method == "behind" and os.cpu_count() > 1 else {0})
                rows.append(recall(f"crawl {scenario} {size[0]}x{size[1]}", cfg, cal, [f.image for f, _, _ in frames],
                                   ov5647_row_time_s(size), method))
            os.sched_setaffinity(0, {0})
    print("| source | frames | faces the default detector finds | movitd finds | % | reference valid: movitd / prototype / default sees it "
          "| valid reference's turn from the truth, p50 / p90 / max deg: movitd; prototype |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['frames']} | {r['faces']} | {r['found']} | {100 * r['found'] / max(r['faces'], 1):.1f} | "
              f"{r['ref_movitd']} / {r['ref_prototype']} / {r['ref_seen']} | {_turn_errors(r)} |")
    # each crawling scene ran twice (inline, behind): a pooled row for each, every source once in it
    for mode, behind in (("inline", False), ("the crawls' sweep behind", True)):
        pool = [r for r in rows if not r["name"].startswith("crawl") or r["name"].endswith("sweep behind") == behind]
        faces, found = sum(r["faces"] for r in pool), sum(r["found"] for r in pool)
        print(f"| pooled, {mode} | {sum(r['frames'] for r in pool)} | {faces} | {found} | "
              f"{100 * found / max(faces, 1):.1f} | {sum(r['ref_movitd'] for r in pool)} / "
              f"{sum(r['ref_prototype'] for r in pool)} / {sum(r['ref_seen'] for r in pool)} | |")


def _turn_errors(row: dict) -> str:
    """p50 / p90 / max of each method's valid references' turn from the truth, where it is known."""
    parts = []
    for key in ("err_movitd", "err_prototype"):
        e = row[key]
        parts.append(f"{np.median(e):.1f} / {np.percentile(e, 90):.1f} / {max(e):.1f}" if e else "-")
    return "; ".join(parts) if row["err_movitd"] or row["err_prototype"] else ""


# --- 2. cost by state -----------------------------------------------------------------------

def states_of(markers, cal, frames, records) -> tuple[list[str], list[int]]:
    """Each frame's state (STATES, the last that applies wins) and every limb's re-acquisition delay."""
    out, delays = [], []
    back: dict[str, int] = {}  # limb -> first frame it was in view again, until valid
    was = {m.name: True for m in markers.bracelets}
    started = False  # every limb in view valid once: before, the start-up's whole-frame search
    for k, ((frame, truth, eligible), record) in enumerate(zip(frames, records)):
        started = started or record.reference.valid and all(
            record.limbs[m.name].valid for m in markers.bracelets if eligible[m.name])
        if not started:
            out.append("starting")
            continue
        state = "tracked"
        for m in markers.bracelets:
            name = m.name
            if not eligible[name]:
                inside = _inside(cal, truth.objects[name].t)
                hidden = any(f.id in truth.hidden_ids for f in m.faces)
                state = max(state, "hidden inside" if inside and hidden else "outside", key=STATES.index)
            elif not was[name]:
                back[name] = k
            was[name] = eligible[name]
            if name in back:
                if record.limbs[name].valid:
                    delays.append(k - back.pop(name) + 1)
                else:
                    state = "re-acquiring"
        out.append(state)
    return out, delays


def _inside(cal, p: np.ndarray) -> bool:
    k = cal.camera_matrix
    if p[2] <= 1.0:
        return False
    u, v = k[0, 0] * p[0] / p[2] + k[0, 2], k[1, 1] * p[1] / p[2] + k[1, 2]
    return 0 <= u < cal.size[0] and 0 <= v < cal.size[1]


def cost_by_state(seeds: int, n: int, size=(1296, 972), repeats: int = 3) -> None:
    """ms/frame by state: movitd inline and the prototype over the same frames as fast as they go,
    each run `repeats` times in turn with each frame's least time kept (both methods are
    deterministic, so every run sees the same frames in the same states; the least time is the one
    the machine disturbed least: this VM's host takes a vCPU for tens of ms at a time); then movitd
    with its sweep behind, once, paced at 40 fps as the camera paces the daemon (the worker needs the
    frame's time to run in), its tracking thread's CPU time a frame and the worker's beside it; and
    movitd inline paced the same way, the behind's baseline: a loop that sleeps between frames takes
    longer for the same work than one that runs flat out (this VM: 2-3x, a pure-Python loop too), so
    the behind is compared with the inline paced, never with the inline flat out."""
    methods = ("movitd", "paced", "behind", "prototype")
    paced = ("paced", "behind")
    states = {m: [] for m in methods}
    ms = {m: [] for m in methods}
    delays = {m: [] for m in methods}
    worker_ms = 0.0
    for seed in range(seeds):
        cfg, cal, _, markers, frames = crawl(seed, size, "limb-hidden", n)
        runs = {m: [] for m in methods}
        for turn in range(repeats):
            for m in methods:
                if m in paced and turn:
                    continue
                tracker = tracker_for(cfg, cal, "movitd" if m == "paced" else m, ov5647_row_time_s(size))
                # the sweep behind on the other core (the worker inherits the tracking thread's cores)
                os.sched_setaffinity(0, {0, 1} if m == "behind" and os.cpu_count() > 1 else {0})
                records, times = [], []
                start = time.monotonic()
                for k, (frame, _, _) in enumerate(frames):
                    if m in paced:  # the camera's pace
                        time.sleep(max(0.0, start + k / FPS - time.monotonic()))
                    t0 = time.thread_time()
                    records.append(tracker.process(frame))
                    times.append(1e3 * (time.thread_time() - t0))
                if m == "behind":
                    worker_ms += 1e3 * tracker.planner.search.behind.cpu_s
                    os.sched_setaffinity(0, {0})
                if not turn:
                    s, d = states_of(markers, cal, frames, records)
                    states[m] += s
                    delays[m] += d
                runs[m].append(times)
        for m in methods:
            ms[m] += np.min(np.array(runs[m]), axis=0).tolist()
    print(f"cost by state, limb-hidden scene {size[0]}x{size[1]}, {seeds} seeds x {n} frames, one core (ms/frame, "
          f"the tracking thread's CPU time, each frame's least over {repeats} runs, the paced ones' over 1; "
          f"the states are each method's own):")
    print("| state | frames | movitd p50 / p95 | inline paced p50 / p95 | sweep behind (paced) p50 / p95 | prototype p50 / p95 "
          "| ratio p50 / p95 | behind against inline paced p50 / p95 |")
    print("|---|---|---|---|---|---|---|---|")
    for state in STATES + ("all",):
        v = {}
        for m in methods:
            pick = [i for i, s in enumerate(states[m]) if state in (s, "all")]
            v[m] = np.array(ms[m])[pick] if pick else None
        if v["movitd"] is None:
            print(f"| {state} | 0 | | | | | | |")
            continue
        proto = v["prototype"] if v["prototype"] is not None else np.array(ms["prototype"])
        row = [f"| {state} | {len(v['movitd'])}"]
        for m in methods:
            row.append(f"{np.median(v[m]):.2f} / {np.percentile(v[m], 95):.2f}" if v[m] is not None else "-")
        row.append(f"{np.median(proto) / np.median(v['movitd']):.1f}x / "
                   f"{np.percentile(proto, 95) / np.percentile(v['movitd'], 95):.1f}x")
        b, i = v["behind"], v["paced"]
        row.append(f"{np.median(b) / np.median(i):.2f} / {np.percentile(b, 95) / np.percentile(i, 95):.2f}"
                   if b is not None and i is not None else "-")
        print(" | ".join(row) + " |")
    print(f"the sweep behind's worker: {worker_ms / (seeds * n):.2f} ms a frame on average (CPU time, its own core on the Pi 3)")
    for m in ("movitd", "behind"):
        d = delays[m]
        if d:
            print(f"re-acquisition, {m} (frames from a limb's first frame back in view until valid, 1 = at once): "
                  f"{len(d)} returns, max {max(d)}, median {np.median(d):.0f}, all: {sorted(d)}")


# --- 3. instructions ------------------------------------------------------------------------

def callgrind(n: int, size=(1296, 972), proto_frames: int = 8) -> None:
    """x86 instructions per frame by state under callgrind, on seed 0's limb-hidden frames."""
    with tempfile.TemporaryDirectory() as tmp:
        helper = Path(tmp) / "frames.so"
        src = Path(tmp) / "frames.c"
        src.write_text(CALLGRIND_HELPER)
        subprocess.run(["gcc", "-O2", "-shared", "-fPIC", "-o", str(helper), str(src)], check=True)
        cfg, cal, _, markers, frames = crawl(0, size, "limb-hidden", n)
        np.savez(Path(tmp) / "frames.npz", *[f.image for f, _, _ in frames])
        tracker = tracker_for(cfg, cal, "movitd", ov5647_row_time_s(size))
        states, _ = states_of(markers, cal, frames, [tracker.process(f) for f, _, _ in frames])
        counts = {}
        for method, count in (("movitd", n), ("prototype", proto_frames)):
            out = Path(tmp) / method
            out.mkdir()
            subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no", "--dump-instr=no",
                            f"--callgrind-out-file={out}/cg.out", sys.executable, __file__, "--replay", tmp,
                            "--method", method, "--frames", str(count), "--size", f"{size[0]}x{size[1]}"],
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            counts[method] = [_total(p) for p in sorted(glob.glob(f"{out}/cg.out.*"), key=lambda p: int(p.rsplit(".", 1)[1]))]
    mov = np.array(counts["movitd"], float) / 1e6
    proto = float(np.median(np.array(counts["prototype"][1:], float))) / 1e6
    print(f"x86 instructions a frame (callgrind), limb-hidden seed 0 {size[0]}x{size[1]}, {len(mov)} frames; "
          f"prototype: median of {len(counts['prototype']) - 1} frames after its first, {proto:.0f} M")
    print("| state | frames | movitd p50 M | movitd p95 M | prototype / movitd p50 | Pi 3 ms a frame (p95) |")
    print("|---|---|---|---|---|---|")
    for state in STATES + ("all",):
        v = np.array([c for c, s in zip(mov, states) if state in (s, "all")])
        if not len(v):
            continue
        p95 = float(np.percentile(v, 95)) * 1e6
        lo, hi = p95 * A53_PER_X86[0] / (A53_IPC[1] * A53_HZ), p95 * A53_PER_X86[1] / (A53_IPC[0] * A53_HZ)
        print(f"| {state} | {len(v)} | {np.median(v):.1f} | {np.percentile(v, 95):.1f} | {proto / np.median(v):.0f}x | "
              f"{1e3 * lo:.1f}-{1e3 * hi:.1f} |")
    print(f"(Pi 3: instructions x {A53_PER_X86[0]}-{A53_PER_X86[1]} A53 per x86 / ({A53_IPC[0]}-{A53_IPC[1]} a cycle "
          f"x 1.2 GHz): both factors estimates, not measured; the sensor's 43 fps leaves 23 ms a frame)")


def _total(path: str) -> int:
    for line in open(path):
        if line.startswith(("summary:", "totals:")):
            return int(line.split()[1])
    return 0


def replay(folder: str, method: str, n: int, size: tuple[int, int]) -> None:
    """Under valgrind: the saved frames through a fresh tracker, one callgrind dump a frame."""
    lib = ctypes.CDLL(str(Path(folder) / "frames.so"))
    data = np.load(Path(folder) / "frames.npz")
    cfg = config.parse(SCENE.format(w=size[0], h=size[1], seed=0, distance=450.0, scenario="limb-hidden"))
    tracker = tracker_for(cfg, nominal_ov5647(size), method, ov5647_row_time_s(size))
    for i in range(n):
        frame = Frame(data[f"arr_{i}"], i, int(i / FPS * 1e9), 2500, 6.0)
        lib.frame_start()
        tracker.process(frame)
        lib.frame_end()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=160, help="per scene, at 40 fps (160: one limb-hidden period)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="runs of the cost by state; each frame's least time is kept")
    ap.add_argument("--callgrind", action="store_true", help="also count instructions per frame by state (slow)")
    ap.add_argument("--replay", help=argparse.SUPPRESS)
    ap.add_argument("--method", default="movitd", help=argparse.SUPPRESS)
    ap.add_argument("--size", default="1296x972", help=argparse.SUPPRESS)
    a = ap.parse_args()
    one_core()
    if a.replay:
        replay(a.replay, a.method, a.frames, tuple(int(x) for x in a.size.split("x")))
        return
    recall_table(min(a.frames, 40), a.frames)
    print()
    cost_by_state(a.seeds, a.frames, repeats=a.repeats)
    if a.callgrind:
        print()
        callgrind(a.frames)


if __name__ == "__main__":
    main()
