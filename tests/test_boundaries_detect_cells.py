"""How the detector reads a face: each code cell from its four quarters alike (a cell is what covers
most of it, not one corner of it), and ArUco's own and halved passes over a whole frame, without a
perimeter limit."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from movitd.vision.detect import MarkerDetector

from test_boundaries_detect import CAL, DICT, SQUARE, placed

CELL = 32
TL, TR, BL, BR = (0, 0), (0, 1), (1, 0), (1, 1)  # (down, right) halves of a cell


def render_quarters(corners: np.ndarray, paint: dict, marker_id: int = 3) -> np.ndarray:
    """Marker `marker_id` (test_boundaries_detect.render's face) with quarters of code cells painted:
    paint[(row, col)] = {quarter: grey}."""
    code = cv2.aruco.generateImageMarker(DICT, marker_id, 6 * CELL)
    half = CELL // 2
    for (r, c), quarters in paint.items():
        for (down, right), grey in quarters.items():
            y, x = r * CELL + down * half, c * CELL + right * half
            code[y:y + half, x:x + half] = grey
    face = np.full((8 * CELL, 8 * CELL), 255, np.uint8)
    face[CELL:7 * CELL, CELL:7 * CELL] = code
    return placed(face, corners, CELL, 128)


@pytest.fixture(scope="module")
def detector():
    return MarkerDetector("DICT_4X4_50", {3}, CAL)


# two white cells of marker 3, each mostly white, (255 + 255 + 100 + 0) / 4 = 152 on the average of its
# quarters: white. Read from three of its quarters with one twice it would be black (either way round).
@pytest.mark.parametrize("dark", [(TL, BR), (BL, TR), (TR, BL), (BR, TL)])
def test_a_cell_reads_as_the_average_of_its_four_quarters(detector, dark):
    grey, black = dark
    paint = {cell: {grey: 100, black: 0} for cell in ((1, 1), (2, 4))}
    img = render_quarters(SQUARE, paint)
    assert detector.code_matches(img, SQUARE[None], [3]).tolist() == [True]
    # the same two cells wholly dark: two wrong cells, no longer marker 3
    dark_cells = {cell: {q: 0 for q in (TL, TR, BL, BR)} for cell in ((1, 1), (2, 4))}
    assert detector.code_matches(render_quarters(SQUARE, dark_cells), SQUARE[None], [3]).tolist() == [False]


@pytest.mark.parametrize("thresholds", ["stock", "window", "decimated"])
def test_a_whole_frames_search_without_a_perimeter_limit_finds_the_face(detector, thresholds):
    quads, ids = detector.quads(render_quarters(SQUARE, {}), None, thresholds)
    assert ids == [3] and np.abs(quads[0] - SQUARE).max() < 1.5


def test_track_takes_a_faces_size_from_all_four_sides():
    """A face turned so that its sides are 21, 24, 16 and 24.5 px: their mean is 21.4, over the 20 px
    limit, though its top and bottom alone (or either pair of opposite sides twice) would not be."""
    from movitd.vision.detect import TRACK_MIN_SIDE_PX
    from movitd.vision.edges import quad_sides
    from test_boundaries_detect import render

    quad = np.array([[300.0, 200.0], [321.0, 200.0], [321.0, 224.0], [305.0, 224.0]])
    sides = quad_sides(quad[None])[0]
    assert sides.sum() >= 4 * TRACK_MIN_SIDE_PX > sides[0] + 2 * sides[2] + sides[3]
    found = MarkerDetector("DICT_4X4_50", {3}, CAL).track(render(quad), quad[None], [3])
    assert [d.id for d in found] == [3] and np.abs(found[0].image - quad).max() < 0.5


@pytest.mark.parametrize("thresholds", ["stock", "window", "decimated"])
def test_a_search_without_a_perimeter_limit_forgets_the_last_windows_limit(detector, thresholds):
    img = render_quarters(SQUARE, {})
    assert detector.quads(img, (500.0, 900.0), thresholds)[1] == []  # a window expecting larger faces
    assert detector.quads(img, None, thresholds)[1] == [3]  # then the whole frame: every size again
    assert detector.quads(img, (100.0, 300.0), thresholds)[1] == []  # and one expecting smaller
    assert detector.quads(img, None, thresholds)[1] == [3]


def test_a_face_cut_by_the_border_that_fails_its_checks_is_dropped_and_the_next_face_still_found():
    """The cut face's corner 8 px off (ArUco's polygon put it there): with the border through it there is
    nothing to mend it from, so it is dropped, without the mend; the face after it in the list is kept."""
    from test_boundaries_detect import render

    det = MarkerDetector("DICT_4X4_50", {3, 4}, CAL)
    cut = np.array([[-30.0, 100.0], [70.0, 100.0], [70.0, 200.0], [-30.0, 200.0]])
    beside, inside = render(cut, marker_id=4), render(SQUARE, marker_id=3)
    img = np.where(inside != 127, inside, beside)  # (render's grey is 127)
    assert det.cut_by_border(img, cut[None]) == [True]
    bad = cut.copy()
    bad[2] += [8.0, 8.0]
    assert det.refine(img, bad[None], [4]) == []
    found = det.refine(img, np.stack([bad, SQUARE]), [4, 3])
    assert [d.id for d in found] == [3] and np.abs(found[0].image - SQUARE).max() < 0.1


@pytest.mark.parametrize("off_px, refound", [(12.0, True), (20.0, False)])
def test_track_leaves_a_face_whose_corner_moves_over_half_a_cell_in_the_fine_passes(detector, off_px, refound):
    """A predicted corner 12 px off (each way) is pulled in by the wide pass; 20 px off, the fine passes
    still move it over half a cell (8.3 px on this 100 px face; measured: 17 px off is the first left),
    and the window's full checks take it."""
    from test_boundaries_detect import render

    predicted = SQUARE.copy()
    predicted[2] += [off_px, off_px]
    found = detector.track(render(SQUARE), predicted[None], [3])
    assert len(found) == refound
    if refound:
        assert np.abs(found[0].image - SQUARE).max() < 0.1
