"""Tracking accuracy and cost on rendered scenes with known poses: movitd vs the prototype's method.

Scenes: the simulated camera (OV5647 1296x972 binned, nominal lens), the crawling infant with
four bracelets 300-600 mm from the camera, limbs at <= 304 mm/s, exposure 4 ms, several seeds.
Both methods see the very same frames in the same run:
- movitd: edge-fitted corners, IPPE with history, one PnP over all visible faces of a bracelet;
- prototype (dissertation): OpenCV default detector parameters, SOLVEPNP_ITERATIVE per marker,
  one face per bracelet (the largest in view), carried to the bracelet origin.
Position error is measured in the reference frame against the renderer's truth. "tracked" counts
frames in which the reference and at least one face of the limb turn within 70° of the camera and
lie wholly inside the image. Seeds cycle through reference distances (--distances) so that the
bracelets range over 300-600 mm.

    python3 bench/bench_tracking.py [--seeds 6] [--frames 150] [--speed 304] [--scenario NAME]
        [--exposure-us 4000] [--gain 2] [--search predict|full]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd import config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.camera import row_time_s  # noqa: E402
from movitd.camera.base import Frame  # noqa: E402
from movitd.pipeline import Tracker, TrackerOptions  # noqa: E402
from movitd.sim.render import Renderer  # noqa: E402
from movitd.vision.geometry import marker_set  # noqa: E402

SCENE = """\
camera: {{backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: {exposure}, gain: {gain},
          synthetic: {{seed: {seed}, distance_mm: {distance}, speed_mm_s: {speed}, scenario: {scenario}}}}}
markers:
  dictionary: DICT_4X4_50
  reference: {{id: 0, size_mm: 60}}
"""
OUTLIER_MM = 37.3  # half the smallest meaningful crawling motion (74.6 mm)
VISIBLE_DEG = 70.0


@dataclasses.dataclass
class Score:
    errors: list[float] = dataclasses.field(default_factory=list)
    eligible: int = 0
    tracked: int = 0
    outliers: int = 0
    seconds: float = 0.0
    frames: int = 0

    def add(self, record, truth, eligible: dict[str, bool], seconds: float) -> None:
        """One frame's limbs against the truth; `eligible` from visible_objects."""
        self.seconds += seconds
        self.frames += 1
        for limb, state in record.limbs.items():
            ok = eligible["reference"] and eligible[limb]
            self.eligible += ok
            if state.valid:
                self.tracked += ok
                err = float(np.linalg.norm(np.array(state.pos_mm) - truth.limbs_ref_mm[limb]))
                self.errors.append(err)
                self.outliers += err > OUTLIER_MM

    @property
    def tracked_pct(self) -> float:
        return 100.0 * self.tracked / max(self.eligible, 1)

    @property
    def outlier_pct(self) -> float:
        return 100.0 * self.outliers / max(len(self.errors), 1)

    def row(self, name: str) -> str:
        e = np.array(self.errors) if self.errors else np.array([np.nan])
        return (f"| {name:<10} | {np.mean(e):7.2f} | {np.percentile(e, 95):7.2f} | {np.max(e):8.1f} | "
                f"{self.tracked_pct:7.1f} | {self.outlier_pct:8.2f} | "
                f"{1e3 * self.seconds / max(self.frames, 1):8.2f} |")


def _in_image(corners: np.ndarray, size: tuple[int, int], margin: float = 2.0) -> bool:
    return bool(np.all(corners >= margin) and np.all(corners[:, 0] < size[0] - margin)
                and np.all(corners[:, 1] < size[1] - margin))


def visible_objects(renderer: Renderer, markers, truth, size: tuple[int, int],
                    covered_max: float = 1.0) -> dict[str, bool]:
    """Per object: is at least one face turned within 70° of the camera, wholly inside the image and
    covered (truth.covered: share of its outline) less than `covered_max`."""
    if not truth.markers_drawn:
        return {m.name: False for m in markers.objects}
    corners = renderer.true_corners(truth)
    covered = truth.covered
    return {m.name: any(truth.face_view_deg[m.name][f.id] < VISIBLE_DEG and _in_image(corners[f.id], size)
                        and covered.get(f.id, 0.0) < covered_max and f.id not in truth.hidden_ids for f in m.faces)
            for m in markers.objects}


def run(seeds: int, frames: int, speed: float, distances: list[float], exposure_us: int,
        search: str = "predict", scenario: str = "normal", gain: float = 2.0) -> dict[str, Score]:
    cv2.setNumThreads(1)  # "on one core"
    scores = {"movitd": Score(), "prototype": Score()}
    seen_distance: list[float] = []
    seen_speed: list[float] = []
    for seed in range(seeds):
        cfg = config.parse(SCENE.format(seed=seed, distance=distances[seed % len(distances)], speed=speed,
                                        exposure=exposure_us, gain=gain, scenario=scenario))
        cal = nominal_ov5647(cfg.camera.mode)
        renderer = Renderer(cfg, cal)
        markers = marker_set(cfg.markers)
        trackers = {name: Tracker(markers, cfg.markers.dictionary, cal,
                                  TrackerOptions(method=name, search=search, row_time_s=row_time_s(cfg)))
                    for name in ("movitd", "prototype")}
        for i in range(frames):
            t_s = i / cfg.camera.fps
            t_ns = int(t_s * 1e9)
            image, truth = renderer.render(t_s, exposure_us, cfg.camera.gain, t_ns=t_ns)
            eligible = visible_objects(renderer, markers, truth, cal.size)
            seen_distance += [truth.distance_mm[n] for n in truth.limbs_ref_mm]
            seen_speed += [truth.speed_mm_s[n] for n in truth.limbs_ref_mm]
            for name, tracker in trackers.items():
                t0 = time.perf_counter()
                record = tracker.process(Frame(image, i, t_ns, exposure_us, cfg.camera.gain))
                scores[name].add(record, truth, eligible, time.perf_counter() - t0)
    print(f"bracelets {min(seen_distance):.0f}-{max(seen_distance):.0f} mm from the camera, speed p95 "
          f"{np.percentile(seen_speed, 95):.0f} mm/s, max {max(seen_speed):.0f} mm/s")
    return scores


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--frames", type=int, default=150, help="per seed, at 40 fps")
    ap.add_argument("--speed", type=float, default=304.0, help="95th-percentile limb speed, mm/s")
    ap.add_argument("--distances", default="300,375,450", help="camera to reference marker, mm, one per seed in turn")
    ap.add_argument("--exposure-us", type=int, default=4000)
    ap.add_argument("--gain", type=float, default=2.0)
    ap.add_argument("--scenario", default="normal", help="camera.synthetic.scenario (movitd/sim/scenarios.py)")
    ap.add_argument("--search", choices=("predict", "full"), default="predict",
                    help="movitd's search: windows from the motion model, or the whole frame every frame")
    a = ap.parse_args()
    distances = [float(d) for d in a.distances.split(",")]
    scores = run(a.seeds, a.frames, a.speed, distances, a.exposure_us, a.search, a.scenario, a.gain)
    print(f"{a.seeds} seeds x {a.frames} frames, 1296x972, scenario {a.scenario}, {a.speed:.0f} mm/s, "
          f"exposure {a.exposure_us} us, gain {a.gain}, reference at {a.distances} mm, search {a.search}")
    print("| method     | mean mm |  p95 mm |   max mm | tracked%| outlier% | ms/frame |")
    print("|------------|---------|---------|----------|---------|----------|----------|")
    for name, s in scores.items():
        print(s.row(name))
    m, p = scores["movitd"], scores["prototype"]
    print(f"speed ratio movitd/prototype: {m.seconds / max(p.seconds, 1e-9):.2f}")


if __name__ == "__main__":
    main()
