"""The detector's tuning as measured (bench/bench_detector.py): ArUco's thresholds and refinement
window, and DetectorOptions' defaults. Retuning them is a change to make on purpose, with the bench's
numbers beside it; these tests make it visible. And an id the dictionary lacks is never matched."""

from __future__ import annotations

import cv2
import numpy as np

from movitd.vision.detect import DetectorOptions, MarkerDetector, _detector_parameters

from test_boundaries_detect import CAL, SQUARE, render


def test_two_adaptive_threshold_windows_5_and_25_px_offset_10_grey_levels():
    p = _detector_parameters(DetectorOptions())
    assert (p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep) == (5, 25, 20)
    assert p.adaptiveThreshConstant == 10 and p.minDistanceToBorder == 0
    assert p.cornerRefinementMethod == cv2.aruco.CORNER_REFINE_NONE  # our edge fit refines instead


def test_arucos_own_refinements_look_3_px_around_each_corner():
    for refine, method in (("subpix", cv2.aruco.CORNER_REFINE_SUBPIX), ("contour", cv2.aruco.CORNER_REFINE_CONTOUR)):
        p = _detector_parameters(DetectorOptions(refine=refine))
        assert p.cornerRefinementMethod == method and p.cornerRefinementWinSize == 3


def test_the_prototypes_detector_is_arucos_defaults_untouched():
    stock, p = cv2.aruco.DetectorParameters(), _detector_parameters(DetectorOptions(aruco_defaults=True))
    names = ("adaptiveThreshWinSizeMin", "adaptiveThreshWinSizeMax", "adaptiveThreshWinSizeStep",
             "adaptiveThreshConstant", "minDistanceToBorder", "cornerRefinementMethod", "cornerRefinementWinSize")
    assert [getattr(p, n) for n in names] == [getattr(stock, n) for n in names]


def test_the_edge_fit_defaults_to_12_profiles_an_edge_reaching_0_35_q_in_one_pass():
    assert DetectorOptions() == DetectorOptions(refine="edges", samples_per_edge=12, profile_halfwidth_q=0.35,
                                                passes=1, aruco_defaults=False)


def test_an_id_equal_to_the_dictionarys_size_is_configured_without_harm_and_never_found():
    det = MarkerDetector("DICT_4X4_50", {3, 50}, CAL)  # DICT_4X4_50 holds ids 0-49
    img = render(SQUARE, marker_id=3)
    assert [d.id for d in det.detect(img)] == [3]
    assert det.code_matches(img, SQUARE[None], [50]).tolist() == [False]
    assert det.track(img, SQUARE[None], [50]) == []
