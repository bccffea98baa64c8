"""The detector's limits hold on both of its paths: the compiled kernel and the numpy fallback that runs
where the kernel is not built (each decision is written twice, and each copy is tested at its edge):
a code with one wrong cell and with two, 25 grey levels of contrast and 24, a re-find of a clean face,
of one with a scattered edge, a square's fit. (The foreshortening limit is checked before the paths
part: test_boundaries_detect's.)"""

from __future__ import annotations

import numpy as np
import pytest

from movitd.vision import detect as detect_module
from movitd.vision.detect import MarkerDetector
from movitd.vision.edges import compiled

from test_boundaries_detect import CAL, SQUARE, render


@pytest.fixture(params=["kernel", "numpy"])
def detector(request, monkeypatch):
    if request.param == "kernel" and compiled is None:
        pytest.skip("the compiled kernel is not built")
    if request.param == "numpy":
        monkeypatch.setattr(detect_module, "compiled", None)
    return MarkerDetector("DICT_4X4_50", {3}, CAL)


@pytest.mark.parametrize("flip, reads", [((), True), (((2, 2),), True), (((2, 2), (3, 3)), False)])
def test_one_wrong_cell_reads_and_two_do_not(detector, flip, reads):
    assert detector.code_matches(render(SQUARE, flip=flip), SQUARE[None], [3]).tolist() == [reads]


@pytest.mark.parametrize("white, black, reads", [(140, 115, True), (140, 116, False)])
def test_a_code_needs_25_grey_levels(detector, white, black, reads):
    assert detector.code_matches(render(SQUARE, white=white, black=black), SQUARE[None], [3]).tolist() == [reads]


def test_a_clean_face_is_refound_where_it_is(detector):
    predicted = SQUARE + [1.5, -1.0]  # last frame's corners, a little off
    (found,) = detector.track(render(SQUARE), predicted[None], [3])
    assert found.id == 3 and np.abs(found.image - SQUARE).max() < 0.1 and 0 < found.sigma_px < 0.1


@pytest.mark.parametrize("wavy_px, refound", [(1, True), (2, False)])
def test_a_face_with_one_scattered_edge_is_left_to_the_full_checks(detector, wavy_px, refound):
    assert len(detector.track(render(SQUARE, wavy_px=wavy_px), SQUARE[None], [3])) == refound


def test_a_reference_face_must_fit_a_square(detector):
    assert detector.square_fits_px(np.array([SQUARE])).tolist()[0] < 0.01
    bent = SQUARE.copy()
    bent[1] += [0.0, 8.0]
    assert detector.square_fits_px(np.array([bent])).tolist()[0] > 1.0
