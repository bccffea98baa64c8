"""Corner checks: one bad corner is caught and mended, and every detection carries its corner noise."""

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from movitd.calibration import nominal_ov5647
from movitd.sim.render import Optics, Sensor, render_single_marker
from movitd.vision.detect import MarkerDetector
from movitd.vision.geometry import Pose

CAL = nominal_ov5647((1296, 972))


def turned_marker():
    """A 60 mm reference-sized marker ~105 px across, turned 20° away, and its detector."""
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.0]))[0] @ np.diag([1.0, -1.0, -1.0])
    img = render_single_marker(CAL, "DICT_4X4_50", 0, 50.0, Pose(R, np.array([30.0, -20.0, 600.0])),
                               optics=Optics(CAL), sensor=Sensor(CAL.size, 0, 1.0))
    return img, MarkerDetector("DICT_4X4_50", {0}, CAL)


@pytest.fixture(scope="module")
def marker():
    return turned_marker()


def corner_errors(found, truth):
    assert len(found) == 1
    return np.linalg.norm(found[0].image - truth, axis=1)


@pytest.mark.parametrize("shift_px", [4.0, 7.0, 12.0])
def test_a_corner_that_arucos_polygon_put_off_is_mended(marker, shift_px):
    img, det = marker
    quads, ids = det.quads(img.image)
    bad = quads.copy()
    bad[0, 2] += shift_px / math.sqrt(2.0)  # diagonally outward-ish: 0.25-0.7 grid cells
    err = corner_errors(det.refine(img.image, bad, ids), img.corners_px)
    # (the earlier rule reverted a refinement that moved > q/3 to ArUco's corner, keeping the 7 px error)
    assert err.max() < 0.3


def with_stripe(img):
    """The image with the robot frame's bar running over the half of edge 1-2 nearest corner 2, on the white border."""
    c = img.corners_px
    side = float(np.linalg.norm(c[2] - c[1]))
    q = side / 6.0
    d = (c[2] - c[1]) / side
    n = np.array([d[1], -d[0]])
    if np.dot((c[1] + c[2]) / 2.0 - c.mean(axis=0), n) < 0:
        n = -n
    p0 = c[1] + d * side * 0.5 + n * q * 0.6
    p1 = c[2] + d * q * 1.5 + n * q * 0.6
    image = img.image.copy()
    cv2.line(image, tuple(int(v) for v in np.round(p0)), tuple(int(v) for v in np.round(p1)), 25, int(q * 0.8))
    return image


def test_the_mend_loads_no_module_in_the_tracking_loop():
    # np.median imports numpy.ma (~10 ms on the development machine) the first time it runs: in the
    # live loop that was a stalled frame at the first corner mended
    script = f"""
import sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_corner_checks import turned_marker, with_stripe
img, det = turned_marker()
image = with_stripe(img)
mended = []
support = det.edge_support_px
det.edge_support_px = lambda gray, cands: mended.append(1) or support(gray, cands)
before = set(sys.modules)
assert "numpy.ma" not in before  # (loaded already, its import could not be caught)
assert len(det.detect(image)) == 1 and mended
print(sorted(set(sys.modules) - before))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_a_dark_stripe_along_the_white_border_does_not_drag_a_corner(marker):
    img, det = marker
    err = corner_errors(det.detect(with_stripe(img)), img.corners_px)
    assert err.max() < 1.0  # the edge fit alone put corner 2 4.4 px off


def test_a_quad_that_is_no_view_of_a_square_is_dropped(marker):
    img, det = marker
    quads, ids = det.quads(img.image)
    bad = quads.copy()
    bad[0, 0] += (-9.0, 6.0)  # two corners off in different directions: nothing to mend from
    bad[0, 2] += (8.0, 8.0)
    image = img.image.copy()
    # and the image agrees with the bad quad: no marker edge anywhere near it
    found = det.refine(np.full_like(image, 128), bad, ids)
    assert found == []


def test_sigma_px_comes_from_the_edge_residuals(marker):
    img, det = marker
    clean = det.detect(img.image)[0].sigma_px
    rng = np.random.default_rng(0)
    noisy_image = np.clip(img.image + rng.normal(0, 12, img.image.shape), 0, 255).astype(np.uint8)
    noisy = det.detect(noisy_image)[0]
    assert 0.0 < clean < 0.2
    assert noisy.sigma_px > 2 * clean
    # and it is the right size: the corners are off by about sigma_px per coordinate
    err = np.abs(noisy.image - img.corners_px).ravel()
    assert 0.3 * noisy.sigma_px < np.sqrt(np.mean(err ** 2)) < 3.0 * noisy.sigma_px


def test_the_mend_picks_the_candidate_that_fits_the_edges_and_a_square_best(marker, monkeypatch):
    # each alternative set of corners is scored by its edge support plus its square fit (all of
    # them in one call): the least sum wins
    img, det = marker
    image = with_stripe(img)
    scored = []
    support = det.edge_support_px

    def spy(gray, cands):
        scored.append(cands)
        return support(gray, cands)

    monkeypatch.setattr(det, "edge_support_px", spy)
    found = det.detect(image)
    assert len(scored) == 1  # one marker, one mend
    cands = scored[0]
    assert len(cands) > 10
    best = cands[int(np.argmin(support(image, cands) + det.square_fits_px(cands)))]
    assert np.allclose(found[0].ideal, best)


@pytest.mark.parametrize("shift_px", [0.0, 7.0])
def test_a_quad_a_search_found_is_confirmed_like_a_tracked_face(marker, monkeypatch, shift_px):
    # quads from a search window or tile (found_at given) are first re-found as a tracked face is:
    # the edges' own checks and the code, no square fit per quad; a corner ArUco's polygon put off
    # comes out as right as through the full checks
    img, det = marker
    quads, ids = det.quads(img.image)
    bad = quads.copy()
    bad[0, 2] += shift_px / math.sqrt(2.0)
    fits = []
    fit = det.square_fits_px
    monkeypatch.setattr(det, "square_fits_px", lambda quads: (fits.append(len(quads)), fit(quads))[1])
    err = corner_errors(det.refine(img.image, bad, ids, np.array([2.0])), img.corners_px)
    assert err.max() < 0.3
    assert fits == []


def test_a_reference_face_a_search_found_must_still_fit_a_square(marker, monkeypatch):
    img, _ = marker
    det = MarkerDetector("DICT_4X4_50", {0}, CAL, square_checked={0})
    quads, ids = det.quads(img.image)
    fits = []
    fit = det.square_fits_px
    monkeypatch.setattr(det, "square_fits_px", lambda quads: (fits.append(len(quads)), fit(quads))[1])
    assert len(det.refine(img.image, quads, ids, np.array([1.0]))) == 1
    assert fits  # the check every position hangs on is not skipped


def test_the_square_fit_is_ippes_own_error(marker):
    # the compiled square fit (one call for any number of quads) gives what cv2's IPPE gives
    _, det = marker
    rng = np.random.default_rng(4)
    quads = np.array([[[600.0, 400.0], [700.0, 405.0], [695.0, 500.0], [598.0, 497.0]]]) + rng.normal(0, 3.0, (40, 4, 2))
    np.testing.assert_allclose(det.square_fits_px(quads), [det._square_fit_cv2(q) for q in quads], rtol=1e-5, atol=1e-6)
