"""The compiled kernel against the numpy fallback over hundreds of rendered faces, inside the frame
and half outside it, with the levels' plane (plane=True) that the pass measuring the corners uses.

Issue 27 found the two up to 0.13 px apart inside the frame and 0.48 px half outside with the
plane. The kernel was the right side: it agreed with an exact float64 bilinear sampling to 2e-4 px
over 1210 faces, the fallback was 0.12 px off it, because cv2.remap's 1/32 px weights and float32
places moved a profile's ends a grey level or two and the plane's robust fit then kept other ends
than the kernel's. The fallback now samples as the kernel does (edges.bilinear)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from movitd.calibration import nominal_ov5647
from movitd.sim.render import Optics, Sensor, render_single_marker
from movitd.vision import edges
from movitd.vision.detect import MarkerDetector
from movitd.vision.geometry import Pose

CAL = nominal_ov5647((640, 480))
FACES = 120  # of each kind
pytestmark = pytest.mark.skipif(edges.compiled is None, reason="the compiled kernel is not built here")


def rendered(outside: bool, count: int, seed: int) -> list:
    """Faces 20-60 px at random poses, wholly inside the frame or cut by its border, with sensor noise."""
    optics, sensor = Optics(CAL), Sensor(CAL.size, seed, 4.0)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        z = rng.uniform(250, 500)
        u, v = (rng.uniform(0, 640), rng.uniform(0, 480)) if outside else (rng.uniform(150, 490), rng.uniform(120, 360))
        R = cv2.Rodrigues(rng.normal(0, 0.4, 3))[0] @ np.diag([1.0, -1.0, -1.0])
        img = render_single_marker(CAL, "DICT_4X4_50", 3, rng.uniform(15, 40),
                                   Pose(R, np.array([(u - 320) * z / 500.0, (v - 240) * z / 500.0, z])),
                                   optics=optics, sensor=sensor)
        c = img.corners_px
        if ((c >= 0) & (c < [639, 479])).all() != outside:
            out.append((img.image, c[None] + rng.normal(0, 0.5, (1, 4, 2))))  # a start a little off
    return out


@pytest.fixture(scope="module")
def detector():
    return MarkerDetector("DICT_4X4_50", {3}, CAL)


@pytest.mark.parametrize("outside", [False, True], ids=["inside", "half outside"])
def test_the_kernel_and_the_fallback_measure_the_same_edges_with_the_levels_plane(detector, outside, monkeypatch):
    prof, hq = detector._fine, detector.options.profile_halfwidth_q
    worst, agree, usable = 0.0, 0, 0
    for image, quads in rendered(outside, FACES, 27 + outside):
        pts, good = prof.measure(image, quads, hq, detector._max_half_px(hq), detector.lens, True)
        with monkeypatch.context() as m:
            m.setattr(edges, "compiled", None)
            pts0, good0 = prof.measure(image, quads, hq, detector._max_half_px(hq), detector.lens, True)
        both = good & good0
        agree += int((good == good0).sum())
        usable += good.size
        if both.any():
            worst = max(worst, float(np.abs(pts - pts0)[both].max()))
    # the kernel's 1/65536 px fixed-point weights against float64; the fallback's lens table read
    # through cv2.remap (< 0.002 px, test_edges.py) on top
    assert worst < 0.003, worst
    assert agree >= 0.999 * usable


def test_the_fallback_samples_the_frame_as_the_kernel_does():
    # bilinear in float64, clamped to the frame, NaN for a NaN place: the kernel's sample()
    rng = np.random.default_rng(4)
    gray = rng.integers(0, 256, (30, 40)).astype(np.uint8)
    x, y = rng.uniform(-3, 43, 500), rng.uniform(-3, 33, 500)
    x[:5], y[5:10] = np.nan, np.nan
    v = edges.bilinear(gray, x, y)
    assert np.isnan(v[:10]).all() and np.isfinite(v[10:]).all()
    remap = cv2.remap(gray, x.astype(np.float32)[None], y.astype(np.float32)[None], cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE)[0]
    assert np.abs(v - remap)[10:].max() < 4.0  # remap's 1/32 px weights, rounded to whole grey levels
    assert edges.bilinear(gray, np.array([-5.0, 100.0]), np.array([-5.0, 100.0])).tolist() == [gray[0, 0], gray[29, 39]]
    xs, ys = rng.integers(0, 40, 50), rng.integers(0, 30, 50)
    assert np.array_equal(edges.bilinear(gray, xs + 0.0, ys + 0.0), gray[ys, xs])
    assert edges.bilinear(gray, np.array([2.25]), np.array([3.0]))[0] == gray[3, 2] + 0.25 * (float(gray[3, 3]) - gray[3, 2])
