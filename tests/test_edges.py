"""The edge measurement (vision/edges.py): its lens tables, and its compiled kernel against its numpy code."""

import os

import cv2
import numpy as np
import pytest

from movitd.calibration import nominal_ov5647, undistort_points
from movitd.sim.render import Optics, Sensor, render_single_marker
from movitd.vision import detect, edges, pose, search, uncertainty
from movitd.vision.detect import MarkerDetector
from movitd.vision.geometry import Pose

CAL = nominal_ov5647((1296, 972))
needs_kernel = pytest.mark.skipif(edges.compiled is None, reason="the compiled kernel (vision/kernels/) is not built here (no C compiler?)")


@pytest.fixture
def numpy_only(monkeypatch):
    """The numpy arithmetic, as on a machine where the kernel was not built."""
    for module in (edges, detect, pose, search, uncertainty):
        monkeypatch.setattr(module, "compiled", None)


def test_the_kernel_is_built_in_ci():
    # the daemon runs either way, but ~2x slower per frame without it: CI (.ci/run sets
    # MOVITD_REQUIRE_KERNEL) must not lose it unnoticed
    if os.environ.get("MOVITD_REQUIRE_KERNEL") or os.environ.get("CI"):
        assert edges.compiled is not None, "the compiled kernel (vision/kernels/) was not built (a compiler or Python.h missing?)"


@pytest.mark.parametrize("path", ["kernel", "numpy"])
def test_lens_tables_agree_with_opencv_within_a_thousandth_of_a_pixel(path, request):
    if path == "numpy":
        request.getfixturevalue("numpy_only")
    elif edges.compiled is None:
        pytest.skip("the compiled kernel (vision/kernels/) is not built here")
    lens = edges.LensMap(CAL.camera_matrix, CAL.dist_coeffs, CAL.size)
    pts = np.random.default_rng(1).uniform([0, 0], CAL.size, (2000, 2))
    exact = undistort_points(pts.reshape(-1, 1, 2), CAL.camera_matrix, CAL.dist_coeffs,
                             (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    exact = exact.reshape(-1, 2)
    assert np.abs(lens.undistort(pts) - exact).max() < 0.002
    assert np.abs(lens.distort(exact) - pts).max() < 0.002
    assert lens.undistort(pts.reshape(40, 50, 2)).shape == (40, 50, 2)


def test_a_lens_without_distortion_is_left_alone():
    lens = edges.LensMap(CAL.camera_matrix, np.zeros(5), CAL.size)
    pts = np.array([[10.0, 20.0], [600.5, 400.25]])
    np.testing.assert_array_equal(lens.undistort(pts), pts)
    np.testing.assert_array_equal(lens.distort(pts), pts)


@pytest.fixture(scope="module")
def faces():
    """Three rendered faces, head-on to oblique, with sensor noise, and where their corners really are."""
    out = []
    for i, (rvec, t) in enumerate([((0.1, -0.1, 0.0), (0.0, 0.0, 450.0)), ((0.6, 0.2, 0.3), (-60.0, 40.0, 500.0)),
                                   ((-0.2, 0.9, 0.1), (80.0, -30.0, 400.0))]):
        R = cv2.Rodrigues(np.array(rvec))[0] @ np.diag([1.0, -1.0, -1.0])
        img = render_single_marker(CAL, "DICT_4X4_50", 3 + i, 20.0, Pose(R, np.array(t)),
                                   optics=Optics(CAL), sensor=Sensor(CAL.size, 0, 4.0))
        out.append(img)
    return out


@needs_kernel
def test_the_kernel_measures_the_edges_numpy_measures(faces, monkeypatch):
    det = MarkerDetector("DICT_4X4_50", {3, 4, 5}, CAL)
    for img in faces:
        quads = img.corners_px[None] + 0.7  # a start a little off, as a prediction is
        pts, good = det._edge_pass(img.image, quads)
        fit = edges.EdgeFit(pts, good)
        corners = fit.corners(det.lens.undistort(quads))
        with monkeypatch.context() as m:
            m.setattr(edges, "compiled", None)
            pts0, good0 = det._edge_pass(img.image, quads)
            fit0 = edges.EdgeFit(pts0, good0)
            corners0 = fit0.corners(det.lens.undistort(quads))
        # cv2.remap interpolates on a 1/32 px grid, the kernel exactly: a few hundredths at most
        assert (good == good0).mean() > 0.97
        assert np.abs(pts - pts0)[good & good0].max() < 0.03
        assert np.abs(corners - corners0).max() < 0.05
        # and both land on the true corners
        ideal_truth = det.lens.undistort(img.corners_px)
        assert np.abs(corners[0] - ideal_truth).max() < 0.15



@needs_kernel
def test_the_kernels_track_passes_are_the_three_passes_and_checks_of_the_python_path(faces):
    det = MarkerDetector("DICT_4X4_50", {3, 4, 5}, CAL)
    for img in faces:
        predicted = img.corners_px[None] + np.array([[0.9, -0.6], [1.1, -0.4], [0.8, -0.7], [1.0, -0.5]])
        image, ideal, st = edges.track_passes(img.image, predicted, det._coarse, detect.PREDICTED_HALFWIDTH_Q,
                                              det._max_half_px(detect.PREDICTED_HALFWIDTH_Q), det._fine, 0.35,
                                              det._max_half_px(0.35), 2, det.lens, det._corner_gain)
        # the same steps one refine_pass at a time, the checks' figures in numpy
        fit, ideal0, image0 = det._pass(img.image, predicted, det.lens.undistort(predicted),
                                        detect.PREDICTED_HALFWIDTH_Q, coarse=True, plane=False)
        coarse_kept = fit.w.sum(axis=-1).min(axis=-1)
        ideal1, image1 = ideal0, image0
        for last in (False, True):
            fit, ideal1, image1 = det._pass(img.image, image1, ideal1, plane=last)
        np.testing.assert_allclose(image, image1, atol=1e-9)
        np.testing.assert_allclose(ideal, ideal1, atol=1e-9)
        expected = np.stack([coarse_kept, fit.w.sum(axis=-1).min(axis=-1), fit.edge_rms_px().max(axis=1),
                             np.sqrt(((image1 - image0) ** 2).sum(axis=2)).max(axis=1),
                             np.sqrt(((image0 - np.roll(image0, -1, axis=1)) ** 2).sum(axis=2)).sum(axis=1) * 0.25,
                             fit.corner_sigma_px(det._corner_gain)], axis=1)
        np.testing.assert_allclose(st, expected, rtol=1e-9, atol=1e-9)
        assert np.abs(image[0] - img.corners_px).max() < 0.3  # and it lands on the corners

@needs_kernel
def test_the_kernel_fits_the_lines_numpy_fits(monkeypatch):
    rng = np.random.default_rng(3)
    pts = rng.normal(0, 0.1, (5, 4, 12, 2)) + np.linspace(0, 40, 12)[None, None, :, None] * [1.0, 0.3]
    good = rng.random((5, 4, 12)) > 0.1
    good[0, 0] = False  # an edge with nothing usable
    pts[1, 2, 5] += 3.0  # an outlier
    fit = edges.EdgeFit(pts, good)
    fallback = rng.normal(0, 1, (5, 4, 2))
    corners = fit.corners(fallback)
    monkeypatch.setattr(edges, "compiled", None)
    fit0 = edges.EdgeFit(pts, good)
    np.testing.assert_array_equal(fit.w, fit0.w)
    np.testing.assert_allclose(fit.c, fit0.c, atol=1e-9)
    np.testing.assert_allclose(np.abs((fit.d * fit0.d).sum(axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(fit.r * fit.w, fit0.r * fit0.w, atol=1e-9)
    np.testing.assert_allclose(corners, fit0.corners(fallback), atol=1e-9)
    assert fit.w[1, 2, 5] == 0.0


@needs_kernel
def test_the_kernel_reads_the_code_numpy_reads(faces, monkeypatch):
    det = MarkerDetector("DICT_4X4_50", {3, 4, 5}, CAL)
    for i, img in enumerate(faces):
        quads = np.stack([img.corners_px, img.corners_px, np.roll(img.corners_px, 1, axis=0)])
        ids = [3 + i, 3 + (i + 1) % 3, 3 + i]  # right, another id's code, turned a quarter
        got = det.code_matches(img.image, quads, ids)
        with monkeypatch.context() as m:
            m.setattr(detect, "compiled", None)
            np.testing.assert_array_equal(got, det.code_matches(img.image, quads, ids))
        assert got.tolist() == [True, False, False]


def test_without_the_kernel_the_tracker_still_tracks(numpy_only):
    from movitd import config
    from movitd.camera.base import Frame
    from movitd.pipeline import Tracker
    from movitd.sim.render import Renderer
    from movitd.vision.geometry import marker_set
    cfg = config.parse("""\
camera: {backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 4000, synthetic: {seed: 1}}
markers:
  reference: {id: 0, size_mm: 60}
""")
    renderer, markers = Renderer(cfg, CAL), marker_set(cfg.markers)
    tracker = Tracker(markers, "DICT_4X4_50", CAL)
    valid = 0
    for i in range(10):
        image, truth = renderer.render(i / 40, 4000, 2.0, t_ns=i * 25_000_000)
        for name, limb in tracker.process(Frame(image, i, i * 25_000_000, 4000, 2.0)).limbs.items():
            if limb.valid:
                valid += 1
                assert np.linalg.norm(np.array(limb.pos_mm) - truth.limbs_ref_mm[name]) < 12.0
    assert valid >= 20


@needs_kernel
def test_the_kernel_refuses_profiles_it_cannot_measure():
    gray = np.zeros((50, 50), np.uint8)
    quads = np.array([[[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]]])
    for along, across in ((np.array([0.5]), np.array([0.0])), (np.zeros(0), np.linspace(-1, 1, 5))):
        with pytest.raises(ValueError):
            edges.compiled.measure(gray, quads, (along, across, 6), (0.35, 12.0), edges.LEVELS, (None, None, 0.0, 2.0),
                                   np.empty((1, 4, len(along), 2)), np.empty((1, 4, len(along)), np.bool_), True)


@needs_kernel
def test_a_degenerate_quad_reads_as_numpy_reads_it(faces, monkeypatch):
    # a zero-length edge makes NaN profiles: the marker's levels must read them as numpy's do
    det = MarkerDetector("DICT_4X4_50", {3}, CAL)
    img = faces[0]
    quad = img.corners_px.copy()
    quad[1] = quad[0]
    pts, good = det._edge_pass(img.image, quad[None])
    with monkeypatch.context() as m:
        m.setattr(edges, "compiled", None)
        pts0, good0 = det._edge_pass(img.image, quad[None])
    np.testing.assert_array_equal(good.sum(axis=-1), good0.sum(axis=-1))
    assert np.abs(pts - pts0)[good & good0].max() < 0.03


def test_light_falling_off_across_a_big_marker_does_not_pull_its_edges():
    # the simulated scene's lamp and vignetting shade the 60 mm reference (~180 px) unevenly: with
    # one median dark and bright level for the whole marker its worst corner came out 0.66-0.84 px
    # off; the levels' plane over the marker leaves 0.10-0.18, as under even light
    from movitd import config
    from movitd.sim.render import Renderer
    from movitd.vision.geometry import marker_set

    cfg = config.parse("camera: {backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 4000,\n"
                       "         synthetic: {seed: 0, scenario: normal}}\n"
                       "markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}}\n")
    renderer = Renderer(cfg, CAL)
    det = MarkerDetector("DICT_4X4_50", set(marker_set(cfg.markers).owner()), CAL)
    worst = []
    for t_s in (0.3, 0.7, 1.1):
        image, truth = renderer.render(t_s, 4000, cfg.camera.gain)
        found = {d.id: d for d in det.detect(image)}
        worst.append(np.abs(found[0].image - renderer.true_corners(truth)[0]).max())
    assert max(worst) < 0.3, worst


def test_a_detector_for_no_ids_reads_no_code():
    det = MarkerDetector("DICT_4X4_50", set(), CAL)
    quads = np.array([[[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]]])
    assert det.code_matches(np.zeros((50, 50), np.uint8), np.repeat(quads, 3, axis=0), [3, -1, 10**9]).tolist() \
        == [False, False, False]


@needs_kernel
def test_the_kernels_quad_sides_are_numpys(monkeypatch):
    quads = np.random.default_rng(5).uniform(0, 900, (7, 4, 2))
    sides = edges.quad_sides(quads)
    monkeypatch.setattr(edges, "compiled", None)
    np.testing.assert_allclose(sides, edges.quad_sides(quads), rtol=1e-14)
    assert sides.shape == (7, 4) and edges.quad_sides(np.zeros((0, 4, 2))).shape == (0, 4)


@needs_kernel
def test_the_kernels_inverse_of_a_fits_information_is_numpys():
    j = np.random.default_rng(6).normal(0, 50, (16, 6))
    info = j.T @ j
    cov = uncertainty.covariance_of(info, 0.3)
    np.testing.assert_allclose(cov, 0.09 * np.linalg.inv(info), rtol=1e-9, atol=1e-18)
    # a singular one (two corners' worth) gets the pseudo-inverse, not an inverse of rounding noise
    singular = j[:4].T @ j[:4]
    np.testing.assert_allclose(uncertainty.covariance_of(singular, 0.3), 0.09 * np.linalg.pinv(singular, rcond=1e-12),
                               rtol=1e-6, atol=1e-12)
