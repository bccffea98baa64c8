"""The detector's thresholds, each just inside and just outside, on faces rendered in pixel space
(no lens): a code with one wrong cell and with two, a contrast of 25 grey levels and of 24, a face
foreshortened to 0.41 and to 0.39, one edge scattered beyond EDGE_SCATTER_PX, the frame's border."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from movitd.calibration import CameraCalibration
from movitd.vision.detect import (BORDER_PX, CODE_MAX_WRONG_CELLS, CODE_MIN_CONTRAST, EDGE_SCATTER_PX,
                                  TRACK_MIN_FORESHORTENING, TRACK_MIN_SIDE_PX, DetectorOptions,
                                  MarkerDetector, foreshortening)

W, H = 640, 480
CAL = CameraCalibration(np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]]), np.zeros((1, 5)), (W, H))
DICT = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
SQUARE = np.array([[270.0, 190.0], [370.0, 190.0], [370.0, 290.0], [270.0, 290.0]])  # the black square, 100 px


def render(corners: np.ndarray, marker_id: int = 3, white: int = 255, black: int = 0, flip=(), wavy_px: int = 0,
           cell: int = 32) -> np.ndarray:
    """A MoViT face (6-cell black square, 1q white border) warped onto `corners` (TL, TR, BR, BL of the
    black square), lightly blurred. `flip`: (row, col) cells painted the other colour; `wavy_px`: the
    top edge pushed in and out by that many pixels of the face, every half cell."""
    code = cv2.aruco.generateImageMarker(DICT, marker_id, 6 * cell)
    for r, c in flip:
        code[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell] ^= 255
    face = np.full((8 * cell, 8 * cell), 255, np.uint8)
    face[cell:7 * cell, cell:7 * cell] = code
    for k, x0 in enumerate(range(cell, 7 * cell, cell // 2)) if wavy_px else ():
        if k % 2:
            face[cell - wavy_px:cell, x0:x0 + cell // 2] = 0
        else:
            face[cell:cell + wavy_px, x0:x0 + cell // 2] = 255
    return placed(np.where(face > 127, white, black).astype(np.uint8), corners, cell, (white + black) // 2)


def placed(face: np.ndarray, corners: np.ndarray, cell: int, grey: int) -> np.ndarray:
    """A face image (8 x 8 cells of `cell` px, the black square's corners 1 cell in) warped onto
    `corners` in a W x H frame of `grey`, lightly blurred."""
    src = np.float32([[cell, cell], [7 * cell, cell], [7 * cell, 7 * cell], [cell, 7 * cell]]) - 0.5
    homography = cv2.getPerspectiveTransform(src, np.float32(corners))
    img = np.full((H, W), grey, np.uint8)
    warped = cv2.warpPerspective(face, homography, (W, H), flags=cv2.INTER_AREA)
    inside = cv2.warpPerspective(np.full_like(face, 255), homography, (W, H), flags=cv2.INTER_NEAREST)
    img[inside > 0] = warped[inside > 0]
    return cv2.GaussianBlur(img, (0, 0), 0.8)


@pytest.fixture(scope="module")
def detector():
    return MarkerDetector("DICT_4X4_50", {3}, CAL)


def test_the_rendered_face_is_found_where_it_was_drawn(detector):
    found = detector.detect(render(SQUARE))
    assert [d.id for d in found] == [3] and np.abs(found[0].image - SQUARE).max() < 0.05


def test_the_code_limits_are_one_wrong_cell_and_25_grey_levels():
    assert (CODE_MAX_WRONG_CELLS, CODE_MIN_CONTRAST) == (1, 25.0)


@pytest.mark.parametrize("flip, reads", [((), True), (((2, 2),), True), (((0, 2),), True),
                                         (((2, 2), (3, 3)), False), (((0, 2), (2, 2)), False)])
def test_a_code_with_one_wrong_cell_still_reads_and_with_two_does_not(detector, flip, reads):
    """(0, 2) is a cell of the black border: it counts as a cell like the code's."""
    assert detector.code_matches(render(SQUARE, flip=flip), SQUARE[None], [3]).tolist() == [reads]


@pytest.mark.parametrize("white, black, reads", [(140, 115, True), (140, 116, False), (255, 0, True)])
def test_a_code_needs_25_grey_levels_between_white_and_black(detector, white, black, reads):
    assert detector.code_matches(render(SQUARE, white=white, black=black), SQUARE[None], [3]).tolist() == [reads]


def test_a_code_is_read_as_its_own_id_only(detector):
    other = MarkerDetector("DICT_4X4_50", {3, 4}, CAL)
    img = render(SQUARE)
    assert other.code_matches(img, np.stack([SQUARE, SQUARE]), [3, 4]).tolist() == [True, False]
    assert detector.code_matches(img, SQUARE[None], [4]).tolist() == [False]  # not configured
    assert detector.code_matches(img, SQUARE[None, [1, 2, 3, 0]], [3]).tolist() == [False]  # turned a quarter
    # ids the dictionary lacks (50 codes) or no dictionary has: read as no code, beside one that reads
    lacking = MarkerDetector("DICT_4X4_50", {3, 60}, CAL)
    assert lacking.code_matches(img, np.stack([SQUARE] * 3), [3, 60, -1]).tolist() == [True, False, False]


@pytest.mark.parametrize("ratio, refound", [(TRACK_MIN_FORESHORTENING + 0.01, True),
                                             (TRACK_MIN_FORESHORTENING - 0.01, False)])
def test_track_refinds_a_face_foreshortened_to_0_21_and_leaves_one_at_0_19(detector, ratio, refound):
    """Turned far (under MIN_FORESHORTENING, 0.4) a face is still re-found, for the record: the fit
    leaves it out beside squarer faces, and no object is held by it alone (pipeline)."""
    quad = np.array([[300.0, 190.0], [300.0 + 100 * ratio, 190.0], [300.0 + 100 * ratio, 290.0], [300.0, 290.0]])
    assert foreshortening(quad[None]) == pytest.approx([ratio])
    found = detector.track(render(quad), quad[None], [3])
    assert len(found) == refound
    if refound:
        assert np.abs(found[0].image - quad).max() < 0.1


@pytest.mark.parametrize("wavy_px, refound", [(0, True), (1, True), (2, False)])
def test_track_leaves_a_face_with_one_scattered_edge_to_the_full_checks(detector, wavy_px, refound):
    """One edge wavy, three straight: the check takes the worst edge, not the edges' mean."""
    img = render(SQUARE, wavy_px=wavy_px)
    assert len(detector.track(img, SQUARE[None], [3])) == refound
    found = detector.detect(img)  # the full corner checks keep it, straight edges win
    assert len(found) == 1 and np.abs(found[0].image - SQUARE).max() < 1.0


def test_a_found_face_the_re_find_does_not_confirm_is_kept_as_read_without_the_full_checks(detector):
    """Search.find_faces: faces the fit leaves out need no mend, only their id and where they are."""
    img = render(SQUARE, wavy_px=2)  # track() leaves it to the full checks
    read = SQUARE + 0.7  # ArUco's corners, a little off
    kept = detector.refine(img, read[None], [3], np.array([1.0]), checked=False)
    assert [d.id for d in kept] == [3] and np.array_equal(kept[0].image, read) and kept[0].sigma_px is None
    checked = detector.refine(img, read[None], [3], np.array([1.0]))
    assert len(checked) == 1 and np.abs(checked[0].image - SQUARE).max() < 1.0


@pytest.mark.parametrize("x0, cut", [(0.5, True), (1.0 - 1e-6, True), (1.0 + 1e-6, False), (5.0, False)])
def test_a_face_within_a_pixel_of_the_frames_border_is_cut_by_it(detector, x0, cut):
    quad = SQUARE + (x0 - SQUARE[:, 0].min()) * np.array([1.0, 0.0])
    gray = np.zeros((H, W), np.uint8)
    assert detector.cut_by_border(gray, quad[None]) == [cut]
    right = SQUARE + (W - 1 - x0 - SQUARE[:, 0].max()) * np.array([1.0, 0.0])
    assert detector.cut_by_border(gray, right[None]) == [cut]
    assert BORDER_PX == 1.0


def test_the_edge_scatter_limit_is_half_a_pixel():
    assert EDGE_SCATTER_PX == 0.5


@pytest.mark.parametrize("side_px, refound", [(TRACK_MIN_SIDE_PX + 2.0, True), (TRACK_MIN_SIDE_PX - 1.0, False)])
def test_track_leaves_faces_under_20_px_to_the_windows(detector, side_px, refound):
    quad = np.array([[300.0, 200.0], [300.0 + side_px, 200.0], [300.0 + side_px, 200.0 + side_px], [300.0, 200.0 + side_px]])
    found = detector.track(render(quad), quad[None], [3])
    assert len(found) == refound


@pytest.mark.parametrize("marker_id", [0, 49])
def test_the_first_and_last_ids_of_the_dictionary_read_back(marker_id):
    det = MarkerDetector("DICT_4X4_50", {marker_id}, CAL)
    img = render(SQUARE, marker_id=marker_id)
    assert det.code_matches(img, SQUARE[None], [marker_id]).tolist() == [True]
    assert [d.id for d in det.track(img, SQUARE[None], [marker_id])] == [marker_id]
    assert [d.id for d in det.detect(img)] == [marker_id]


@pytest.mark.parametrize("thresholds", ["tuned", "window", "stock", "decimated"])
def test_every_threshold_mode_finds_a_clean_face_within_its_perimeter_limits(detector, thresholds):
    img = render(SQUARE)
    quads, ids = detector.quads(img, (300.0, 500.0), thresholds)
    assert ids == [3] and np.abs(quads[0] - SQUARE).max() < 1.5
    assert detector.quads(img, (500.0, 900.0), thresholds)[1] == []  # a 400 px perimeter is below the limits
    assert detector.quads(img, (100.0, 300.0), thresholds)[1] == []  # and above these


def test_arucos_own_refinements_are_what_refine_asks_for():
    img = render(SQUARE)
    corners = {}
    for refine in ("none", "subpix", "contour"):
        det = MarkerDetector("DICT_4X4_50", {3}, CAL, DetectorOptions(refine=refine))
        (found,) = det.detect(img)
        corners[refine] = found.image
        assert np.abs(found.image - SQUARE).max() < 1.5
    assert not np.allclose(corners["none"], corners["subpix"], atol=1e-3)
    assert not np.allclose(corners["none"], corners["contour"], atol=1e-3)


@pytest.mark.parametrize("covered, refound", [(0.5, True), (0.6, False)])
def test_track_needs_three_of_the_coarse_passs_six_profiles_on_every_edge(detector, covered, refound):
    """Half the top edge painted over leaves 3 of its 6 coarse profiles (measured): still re-found;
    six tenths leave 2."""
    img = render(SQUARE)
    img[180:200, 270:int(270 + covered * 100)] = 255
    assert detector.code_matches(img, SQUARE[None], [3]).tolist() == [True]  # the code still reads
    found = detector.track(img, SQUARE[None], [3])
    assert len(found) == refound
    if refound:
        assert np.abs(found[0].image - SQUARE).max() < 0.1
