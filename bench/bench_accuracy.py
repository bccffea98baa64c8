"""Accuracy where it breaks: every synthetic scenario and the real test video, movitd vs the prototype.

Synthetic part (rendered scenes with known poses, movitd.sim): per scenario, mean / p95 of the limb
position error in the reference frame, tracked % (frames in which the reference and a face of the
limb turn within 70° of the camera and lie in the image uncovered), outliers beyond 37.3 mm, and the
calibration of sigma_mm (share of errors within 1, 2, 3 sigma; the bar is 60-80 % and >= 93 %).
Both methods see the very same frames in the same run. Scenarios are the simulator's
(movitd/sim/scenarios.py: normal, clutter-touching, dim-fast-small, reference-occluded), each at
the exposure and gain it is made for (4 ms where it names none), 1296x972.
Reference layouts (--layouts): `flat` (one 60 mm marker), `tent` (2 x 40 mm faces folded at
110°), `board` (2 x 40 mm flat faces side by side); the reference's own orientation error is
reported too.

Real part (../shared/testdata/aruco-single/video.avi, 145 frames, six 50 mm markers on one flat
sheet): each marker in turn is the reference, the others singles. Their positions in the reference
frame must stay constant: deviation from each marker's median position (each method its own
median), p95 on the frames both methods report; frames in which every single moves > 20 mm at once
("jumps together"); reference recall against OpenCV's default detector on the same frames.

    python3 bench/bench_accuracy.py [--frames 120] [--seeds 2] [--scenarios normal,...] [--layouts flat,tent]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_tracking import OUTLIER_MM, visible_objects  # noqa: E402
from movitd import calibration, config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.camera.modes import ov5647_row_time_s  # noqa: E402
from movitd.camera.base import Frame  # noqa: E402
from movitd.pipeline import Tracker, TrackerOptions  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402
from movitd.sim.scenarios import SCENARIOS, camera_settings  # noqa: E402
from movitd.vision.geometry import marker_set  # noqa: E402
from movitd.vision.reference import angle_deg  # noqa: E402

JUMP_MM = 20.0
COVERED_MAX = 0.02  # share of a face's outline covered beyond which it does not count as visible
METHODS = ("movitd", "prototype")
REFERENCES = {
    "flat": "{id: 0, size_mm: 60}",
    "tent": "{ids: [0, 21], size_mm: 40, layout: tent, fold_deg: 110}",
    "board": "{ids: [0, 21], size_mm: 40, layout: board}",
}
VIDEO = Path(__file__).resolve().parents[2] / "shared" / "testdata" / "aruco-single"
VIDEO_IDS = (101, 601, 701, 801, 901, 1001)


@dataclasses.dataclass
class Score:
    errors: list[float] = dataclasses.field(default_factory=list)
    sigmas: list[float] = dataclasses.field(default_factory=list)
    ref_deg: list[float] = dataclasses.field(default_factory=list)
    eligible: int = 0
    tracked: int = 0
    held: int = 0
    frames: int = 0
    seconds: float = 0.0

    def row(self, name: str) -> str:
        e = np.array(self.errors) if self.errors else np.array([np.nan])
        out = 100.0 * np.mean(e > OUTLIER_MM) if self.errors else float("nan")
        ref = np.array(self.ref_deg) if self.ref_deg else np.array([np.nan])
        return (f"| {name:<34} | {np.mean(e):6.2f} | {np.percentile(e, 95):6.2f} | {np.max(e):7.1f} | "
                f"{100.0 * self.tracked / max(self.eligible, 1):6.1f} | {out:5.2f} | "
                f"{np.median(ref):5.2f} | {np.percentile(ref, 95):5.2f} | {self.held:4d} | "
                f"{self.sigma_shares()} | {1e3 * self.seconds / max(self.frames, 1):6.1f} |")

    def within_sigma(self) -> np.ndarray:
        """Shares (%) of the errors within 1, 2 and 3 sigma_mm, over the positions that carry one."""
        e, s = np.array(self.errors), np.array(self.sigmas)
        r = (e / s)[np.isfinite(s)] if len(s) else np.array([])
        return np.array([100.0 * np.mean(r <= k) for k in (1, 2, 3)]) if len(r) else np.full(3, np.nan)

    def sigma_shares(self) -> str:
        if not self.sigmas:
            return "   -  /   -  /   -  "
        return " / ".join(f"{v:4.1f}" for v in self.within_sigma())


HEADER = ("| scenario / method                  | mean mm | p95 mm | max mm | tracked% | out% | ref° med | "
          "ref° p95 | held | within 1/2/3 sigma % | ms/frame |")


def scene_config(scenario: str, seed: int, reference: str) -> config.Config:
    """The simulator's scenario (movitd/sim/scenarios.py) with the exposure and gain it is made for."""
    text = (f"camera: {{backend: synthetic, mode: [1296, 972], fps: 40,\n"
            f"  synthetic: {{seed: {seed}, scenario: {scenario}}}}}\n"
            f"markers:\n  dictionary: DICT_4X4_50\n  reference: {reference}\n")
    cfg = camera_settings(config.parse(text))
    if cfg.camera.exposure_us is None:
        cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, exposure_us=4000))
    return cfg


def _options(method: str, search: str, with_markers: bool = False, row_time: float | None = None) -> TrackerOptions:
    """row_time: the camera's rolling shutter (camera.row_time_s): the renders' (shutter_row_time), the
    real video's unknown (None)."""
    if method == "prototype":
        return TrackerOptions(method="prototype", with_markers=with_markers)
    return TrackerOptions(method="movit", search=search, with_markers=with_markers, row_time_s=row_time)


def shutter_row_time(cfg, shutter: str) -> float:
    """The renders' rolling shutter: the OV5647's line time in the scene's mode (the robot's camera), or
    none ("global", the simulated camera's own)."""
    return (ov5647_row_time_s(cfg.camera.mode) or 0.0) if shutter == "ov5647" else 0.0


def run_scenario(scenario: str, layout: str, seeds: int, frames: int, search: str,
                 shutter: str = "ov5647") -> dict[str, Score]:
    scores = {m: Score() for m in METHODS}
    for seed in range(seeds):
        cfg = scene_config(scenario, seed, REFERENCES[layout])
        exposure_us, gain = cfg.camera.exposure_us, cfg.camera.gain
        cal = nominal_ov5647(cfg.camera.mode)
        row_time = shutter_row_time(cfg, shutter)
        renderer = Renderer(cfg, cal, row_time_s=row_time)
        markers = marker_set(cfg.markers)
        trackers = {m: Tracker(markers, cfg.markers.dictionary, cal, _options(m, search, row_time=row_time))
                    for m in METHODS}
        for i in range(frames):
            t_s = i / cfg.camera.fps
            t_ns = int(t_s * 1e9)
            image, truth = renderer.render(t_s, exposure_us, gain, t_ns=t_ns)
            # a face partly covered cannot be decoded by any ArUco detector
            visible = visible_objects(renderer, markers, truth, cal.size, covered_max=COVERED_MAX)
            ref_visible = visible["reference"]
            for name, tracker in trackers.items():
                s = scores[name]
                t0 = time.perf_counter()
                record = tracker.process(Frame(image, i, t_ns, exposure_us, gain))
                s.seconds += time.perf_counter() - t0
                s.frames += 1
                s.held += record.reference.held
                est = tracker.reference.last if name == "movitd" else None
                if est is not None:
                    s.ref_deg.append(angle_deg(est.pose.R, truth.reference.R))
                for limb, state in record.limbs.items():
                    eligible = ref_visible and visible[limb]
                    s.eligible += eligible
                    if state.valid:
                        s.tracked += eligible
                        s.errors.append(float(np.linalg.norm(np.array(state.pos_mm) - truth.limbs_ref_mm[limb])))
                        s.sigmas.append(math.nan if state.sigma_mm is None else state.sigma_mm)
    return scores


# --- the real video ------------------------------------------------------------------------------

def _video_frames() -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(VIDEO / "video.avi"))
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    cap.release()
    return frames


def run_video(reference_id: int, frames: list[np.ndarray], cal, search: str) -> dict:
    singles = "".join(f"    m{i}: {{id: {i}, size_mm: 50}}\n" for i in VIDEO_IDS if i != reference_id)
    cfg = config.parse(f"markers:\n  dictionary: DICT_ARUCO_ORIGINAL\n"
                       f"  reference: {{id: {reference_id}, size_mm: 50}}\n  bracelets: {{}}\n  singles:\n{singles}")
    markers = marker_set(cfg.markers)
    names = [m.name for m in markers.singles]
    pos = {m: np.full((len(frames), len(names), 3), np.nan) for m in METHODS}
    sig = np.full((len(frames), len(names)), np.nan)
    ref_found = {m: 0 for m in METHODS}  # the reference among the frame's detections
    ref_valid = {m: 0 for m in METHODS}  # a reference pose in the record (measured or held)
    held = 0
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_ARUCO_ORIGINAL),
                                    cv2.aruco.DetectorParameters())
    opencv_found = 0
    for method in METHODS:
        tracker = Tracker(markers, "DICT_ARUCO_ORIGINAL", cal, _options(method, search, with_markers=True))
        for i, gray in enumerate(frames):
            r = tracker.process(Frame(gray, i, i * 33_333_333, 0, 1.0))
            ref_found[method] += any(m.id == reference_id for m in r.markers)
            ref_valid[method] += r.reference.valid
            held += method == "movitd" and r.reference.held
            for j, n in enumerate(names):
                s = r.singles[n]
                if s.valid:
                    pos[method][i, j] = s.pos_mm
                    if method == "movitd":
                        sig[i, j] = s.sigma_mm
    for gray in frames:
        _, ids, _ = aruco.detectMarkers(gray)
        opencv_found += ids is not None and reference_id in ids.ravel()
    both = ~np.isnan(pos["movitd"][..., 0]) & ~np.isnan(pos["prototype"][..., 0])
    out = {"reference": reference_id, "found": ref_found, "valid": ref_valid, "opencv": opencv_found, "held": held}
    for method in METHODS:
        p = pos[method]
        dev = np.linalg.norm(p - np.nanmedian(p, axis=0), axis=2)
        valid = ~np.isnan(dev)
        jumps = int(np.sum((valid.sum(axis=1) >= 2) & np.all(np.where(valid, dev > JUMP_MM, True), axis=1)))
        out[method] = {"p95_same": float(np.percentile(dev[both], 95)), "mean_same": float(np.mean(dev[both])),
                       "p95_all": float(np.nanpercentile(dev, 95)), "jumps": jumps, "n": int(valid.sum())}
        if method == "movitd":
            ok = valid & ~np.isnan(sig)
            out["sigma"] = dev[ok] / sig[ok]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=120, help="per seed, at 40 fps")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="the simulator's: " + ", ".join(SCENARIOS))
    ap.add_argument("--layouts", default="flat", help="reference layouts for every scenario: flat,tent,board")
    ap.add_argument("--search", default="predict", help="movitd's TrackerOptions.search: predict | full")
    ap.add_argument("--shutter", default="ov5647", choices=("ov5647", "global"),
                    help="the renders' shutter: the robot camera's rolling shutter (its line time in the scene's mode), "
                         "or a global one (the simulated camera's)")
    ap.add_argument("--no-video", action="store_true")
    ap.add_argument("--no-synthetic", action="store_true")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    failed = []
    if not a.no_synthetic:
        print(f"synthetic: {a.seeds} seeds x {a.frames} frames per scenario; ref° = movitd's reference "
              f"orientation error; sigma shares over movitd's valid limbs")
        print(HEADER)
        print("|" + "---|" * 11)
        pooled = Score()
        for name in a.scenarios.split(","):
            for layout in a.layouts.split(","):
                scores = run_scenario(name, layout, a.seeds, a.frames, a.search, a.shutter)
                for method, s in scores.items():
                    print(s.row(f"{name} [{layout}] {method}"))
                m = scores["movitd"]
                pooled.errors += m.errors
                pooled.sigmas += m.sigmas
                e = np.array(m.errors) if m.errors else np.array([np.inf])
                bars = (np.mean(e) <= 5.0, np.percentile(e, 95) <= 12.0,
                        m.tracked >= 0.95 * m.eligible, np.mean(e > OUTLIER_MM) <= 0.01)
                if not all(bars):
                    failed.append(f"{name} [{layout}]")
        print(f"sigma_mm over every scenario: within 1/2/3 sigma {pooled.sigma_shares()} % "
              f"(bar: 60-80 / >= 93)")
        one, two, _ = pooled.within_sigma()
        if not (60.0 <= one <= 80.0 and two >= 93.0):
            failed.append("sigma_mm")
    if not a.no_video:
        if not VIDEO.is_dir():
            print(f"real video: {VIDEO} absent, skipped")
        else:
            cal = calibration.load(VIDEO / "intrinsics.yml")
            frames = _video_frames()
            print(f"\nreal video: {len(frames)} frames, each marker in turn the reference; deviation from each "
                  f"marker's median position in the reference frame, on frames both methods report it")
            print("| reference | movitd p95 | proto p95 | movitd mean | proto mean | jumps movitd/proto | "
                  "ref found movitd / proto / OpenCV default | ref valid movitd / proto | held | within 1/2/3 sigma % |")
            print("|" + "---|" * 10)
            ratios = []
            for ref_id in VIDEO_IDS:
                o = run_video(ref_id, frames, cal, a.search)
                m, p = o["movitd"], o["prototype"]
                r = o["sigma"]
                ratios.append(r)
                print(f"| {ref_id:9d} | {m['p95_same']:10.1f} | {p['p95_same']:9.1f} | {m['mean_same']:11.1f} | "
                      f"{p['mean_same']:10.1f} | {m['jumps']:8d} / {p['jumps']:<5d} | "
                      f"{o['found']['movitd']:5d} / {o['found']['prototype']:5d} / {o['opencv']:5d} | "
                      f"{o['valid']['movitd']:5d} / {o['valid']['prototype']:5d} | "
                      f"{o['held']:4d} | " + " / ".join(f"{100 * np.mean(r <= k):4.1f}" for k in (1, 2, 3)) + " |")
                if m["jumps"] or m["p95_same"] > p["p95_same"] or o["found"]["movitd"] < o["opencv"]:
                    failed.append(f"video reference {ref_id}")
            r = np.concatenate(ratios)
            print("video sigma (deviation from the median, not ground truth): within 1/2/3 sigma "
                  + " / ".join(f"{100 * np.mean(r <= k):4.1f}" for k in (1, 2, 3)) + " %")
    print("\nbars missed: " + (", ".join(failed) if failed else "none"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
