"""Corner accuracy on rendered MoViT faces of 25-60 px: ArUco's refinements vs movitd's edge fit.

Each face is rendered by the simulated camera's optics (OV5647 1296x972, lens distortion,
defocus, sensor noise) at a random tilt and roll; its true corners are known. For every corner
method on the very same images: mean corner error (px), apparent scale bias (% of the true
perimeter: a shrunk marker reads as farther away) and the resulting distance error (% of z).

    python3 bench/bench_corners.py [--samples 40]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.sim.render import Optics, Sensor, render_single_marker  # noqa: E402
from movitd.vision.detect import DetectorOptions, MarkerDetector  # noqa: E402
from movitd.vision.geometry import Pose, square_corners  # noqa: E402

METHODS = ("none", "subpix", "contour", "edges")
SIZE_MM = 17.4  # black square of a 32 mm wrist bracelet face (0.75 * 23.25)


def random_pose(rng: np.random.Generator, side_px: float, f: float) -> Pose:
    z = f * SIZE_MM / side_px
    tilt = math.radians(rng.uniform(0, 50))
    axis = rng.uniform(0, 2 * math.pi)
    roll = rng.uniform(0, 2 * math.pi)
    r_tilt = cv2.Rodrigues(np.array([math.cos(axis), math.sin(axis), 0.0]) * tilt)[0]
    r_roll = cv2.Rodrigues(np.array([0.0, 0.0, roll]))[0]
    # marker z must face the camera: rotate 180° about x so its +z points toward -z_cam
    R = r_tilt @ np.diag([1.0, -1.0, -1.0]) @ r_roll
    xy = rng.uniform(-0.3, 0.3, 2) * z
    return Pose(R, np.array([xy[0], xy[1], z]))


def perimeter(p: np.ndarray) -> float:
    return float(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=40, help="faces per size")
    a = ap.parse_args()
    cal = nominal_ov5647((1296, 972))
    optics, sensor = Optics(cal), Sensor(cal.size, 0, 1.0)
    detectors = {m: MarkerDetector("DICT_4X4_50", {7}, cal, DetectorOptions(refine=m)) for m in METHODS}
    rng = np.random.default_rng(0)
    print(f"{a.samples} faces per size, OV5647 1296x972 nominal lens, defocus sigma 0.3-1.2 px, noise on")
    print("| side px | method  | found | corner err px | scale bias % | distance err % |")
    print("|---------|---------|-------|---------------|--------------|----------------|")
    for side in (25, 35, 45, 60):
        stats = {m: ([], [], []) for m in METHODS}
        for _ in range(a.samples):
            pose = random_pose(rng, side, cal.fx)
            img = render_single_marker(cal, "DICT_4X4_50", 7, SIZE_MM, pose, background=rng.uniform(0.1, 0.6),
                                       defocus_sigma_px=rng.uniform(0.3, 1.2), optics=optics, sensor=sensor)
            for m, det in detectors.items():
                found = det.detect(img.image)
                if not found:
                    continue
                d = found[0]
                err, scale, dist = stats[m]
                err.append(float(np.linalg.norm(d.image - img.corners_px, axis=1).mean()))
                scale.append(100.0 * (perimeter(d.image) / perimeter(img.corners_px) - 1.0))
                ok, rvec, tvec = cv2.solvePnP(square_corners(SIZE_MM), d.ideal, cal.camera_matrix, None,
                                              flags=cv2.SOLVEPNP_IPPE_SQUARE)
                dist.append(100.0 * (float(tvec[2, 0]) / pose.t[2] - 1.0))
        for m in METHODS:
            err, scale, dist = stats[m]
            print(f"| {side:7d} | {m:<7} | {len(err):5d} | {np.mean(err):13.3f} | {np.mean(scale):+12.2f} | "
                  f"{np.mean(dist):+14.2f} |")


if __name__ == "__main__":
    main()
