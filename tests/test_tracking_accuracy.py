"""Accuracy against ground truth: rendered scenes whose poses are known (the issue's bars)."""

import math

import cv2
import numpy as np
import pytest

from movitd import config
from movitd.calibration import nominal_ov5647
from movitd.camera.base import Frame
from movitd.pipeline import Tracker
from movitd.sim.render import Optics, Sensor, Renderer, render_single_marker
from movitd.vision.detect import DetectorOptions, MarkerDetector
from movitd.vision.geometry import Pose, marker_set

SCENE = """\
camera: {{backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 4000,
          synthetic: {{seed: {seed}, speed_mm_s: 304}}}}
markers:
  reference: {{id: 0, size_mm: 60}}
"""
CAL = nominal_ov5647((1296, 972))


def perimeter(p):
    return float(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1).sum())


@pytest.fixture(scope="module")
def optics():
    return Optics(CAL), Sensor(CAL.size, 0, 1.0)


def face_at(rng, side_px):
    """A wrist-bracelet face (17.4 mm black square) turned up to 45° away, `side_px` across."""
    z = CAL.fx * 17.4 / side_px
    tilt = cv2.Rodrigues(np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0]) * math.radians(30))[0]
    roll = cv2.Rodrigues(np.array([0.0, 0.0, rng.uniform(0, 2 * math.pi)]))[0]
    return Pose(tilt @ np.diag([1.0, -1.0, -1.0]) @ roll, np.array([*rng.uniform(-0.25, 0.25, 2) * z, z]))


@pytest.mark.parametrize("side_px", [30, 45, 60])
def test_edge_fitted_corners_are_unbiased_where_arucos_shrink_the_marker(optics, side_px):
    opt, sensor = optics
    rng = np.random.default_rng(side_px)
    ours = MarkerDetector("DICT_4X4_50", {7}, CAL)
    stock = MarkerDetector("DICT_4X4_50", {7}, CAL, DetectorOptions(refine="subpix"))
    scale = {"ours": [], "stock": []}
    error = {"ours": [], "stock": []}
    for _ in range(20):
        img = render_single_marker(CAL, "DICT_4X4_50", 7, 17.4, face_at(rng, side_px),
                                   defocus_sigma_px=rng.uniform(0.3, 1.0), optics=opt, sensor=sensor)
        for name, det in (("ours", ours), ("stock", stock)):
            found = det.detect(img.image)
            assert len(found) == 1
            scale[name].append(perimeter(found[0].image) / perimeter(img.corners_px) - 1)
            error[name].append(np.linalg.norm(found[0].image - img.corners_px, axis=1).mean())
    assert abs(np.mean(scale["ours"])) < 0.004  # measured 0.02-0.15 %
    assert np.mean(scale["stock"]) < -0.005  # ArUco's subpix shrinks these by 0.6-2.3 %
    assert np.mean(error["ours"]) < 0.15  # px; measured 0.03-0.07
    assert np.mean(error["ours"]) < 0.3 * np.mean(error["stock"])  # measured 0.11-0.13


def score(seed, frames=60):
    cfg = config.parse(SCENE.format(seed=seed))
    renderer = Renderer(cfg, CAL)
    tracker = Tracker(marker_set(cfg.markers), cfg.markers.dictionary, CAL)
    errors, eligible, tracked = [], 0, 0
    for i in range(frames):
        t_s = i / 40
        image, truth = renderer.render(t_s, 4000, 2.0, t_ns=int(t_s * 1e9))
        record = tracker.process(Frame(image, i, int(t_s * 1e9), 4000, 2.0))
        for name, limb in record.limbs.items():
            visible = truth.face_view_deg["reference"][0] < 70 and min(truth.face_view_deg[name].values()) < 70
            eligible += visible
            if limb.valid:
                tracked += visible
                errors.append(np.linalg.norm(np.array(limb.pos_mm) - truth.limbs_ref_mm[name]))
            else:
                assert limb.pos_mm is None
    return np.array(errors), tracked / eligible


def test_limb_positions_meet_the_accuracy_bars_on_rendered_crawling():
    errors, tracked = [], []
    for seed in (0, 1):
        e, t = score(seed)
        errors.append(e)
        tracked.append(t)
    e = np.concatenate(errors)
    # bars: mean <= 5 mm, p95 <= 12 mm, outliers (> 37.3 mm) <= 1 %, tracked >= 95 %
    # (these two seeds measured mean 0.6, p95 1.6; bench/bench_tracking.py has the full table)
    assert e.mean() <= 5.0
    assert np.percentile(e, 95) <= 12.0
    assert np.mean(e > 37.3) <= 0.01
    assert min(tracked) >= 0.95
    # regression guards beside the bars: today's figures (mean 0.44, p95 1.03, max 3.97 mm, tracked
    # 99.6 % and 100 %, measured 2026-12-24) with a margin of about 2x, so a change that loses most of
    # the margin to the bars fails here first
    assert e.mean() <= 0.9, e.mean()
    assert np.percentile(e, 95) <= 2.0, np.percentile(e, 95)
    assert e.max() <= 8.0, e.max()
    assert min(tracked) >= 0.99, tracked


def test_the_prototype_method_is_scored_by_the_same_truth_and_is_worse():
    cfg = config.parse(SCENE.format(seed=2))
    renderer = Renderer(cfg, CAL)
    from movitd.pipeline import TrackerOptions
    ours = Tracker(marker_set(cfg.markers), cfg.markers.dictionary, CAL)
    proto = Tracker(marker_set(cfg.markers), cfg.markers.dictionary, CAL, TrackerOptions(method="prototype"))
    err = {"ours": [], "proto": []}
    for i in range(30):
        image, truth = renderer.render(i / 40, 4000, 2.0)
        for name, tracker in (("ours", ours), ("proto", proto)):
            for limb, s in tracker.process(Frame(image, i, int(i / 40 * 1e9), 4000, 2.0)).limbs.items():
                if s.valid:
                    err[name].append(np.linalg.norm(np.array(s.pos_mm) - truth.limbs_ref_mm[limb]))
    assert np.mean(err["ours"]) < 0.5 * np.mean(err["proto"])
