"""Where the acquisition looks for a lost object: the tile nearest where it was lost, and for one that
left the view the border's band, two faces deep (of the faces that left), never under 16 px, and
never over half the frame."""

from __future__ import annotations

import pytest

from movitd.vision.search import BORDER_SEARCH_FRAMES

from test_boundaries_search import search


def band_depth(face_px: float, size=(640, 480)) -> int:
    """How deep the border's pieces reach in from their edge (each is longer than it is deep), over the
    border's whole schedule."""
    w, h = size
    s = search(size)
    s.focus(w - 5.0, h / 2, face_px)  # left through the right edge
    assert s.on_border
    depths = []
    for _ in range(BORDER_SEARCH_FRAMES):
        for x0, y0, x1, y1 in s.next_boxes()[1:]:  # after the exit's box, a piece of the band
            assert x0 == 0 or y0 == 0 or x1 == w or y1 == h
            depths.append(min(x1 - x0, y1 - y0))
    assert depths
    return max(depths)


@pytest.mark.parametrize("face_px, depth", [(50.0, 100), (30.4, 60), (8.0, 16), (5.0, 16), (200.0, 240)])
def test_the_border_band_is_two_faces_deep_at_least_16_px_at_most_half_the_frame(face_px, depth):
    assert band_depth(face_px) == depth


@pytest.mark.parametrize("size", [(640, 480), (1296, 972)])
def test_the_focus_is_the_tile_whose_centre_is_nearest_where_the_object_was_lost(size):
    for k, (x0, y0, x1, y1) in enumerate(search(size).tiles):
        s = search(size)
        s.focus((x0 + x1) / 2, (y0 + y1) / 2)  # lost at a tile's centre (well inside the view)
        assert s.next_boxes()[0] == s.tiles[k]


def test_a_face_found_in_the_borders_piece_keeps_its_own_corners_beside_a_tracked_one_in_the_exit_box():
    """The exit's box holds a face already tracked (4), the band's first piece a new one (3): both boxes
    are searched (the tracked face is no reason to wait), and the new face is reported where it is."""
    import numpy as np

    from movitd.vision.detect import MarkerDetector
    from movitd.vision.search import Search

    from test_boundaries_detect import render
    from test_boundaries_search import CAL

    new = np.array([[30.0, 15.0], [80.0, 15.0], [80.0, 65.0], [30.0, 65.0]])  # in the top band's first piece
    tracked = new + [530.0, 185.0]  # (560-610, 200-250): in the exit's box
    a, b = render(new, marker_id=3), render(tracked, marker_id=4)
    gray = np.where(b != 127, b, a)  # (render's grey is 127)
    s = Search(MarkerDetector("DICT_4X4_50", {3, 4}, CAL), CAL.size)
    s.focus(635.0, 240.0, 40.0)  # left through the right edge
    assert s.on_border
    found = s.find(gray, [], acquire=True, known={4})
    assert len(s.last_acquisition.boxes) == 2  # the exit's box and a piece
    assert [d.id for d in found] == [3] and np.abs(found[0].image - new).max() < 0.1


@pytest.mark.parametrize("face_px, across, down", [(40.0, 4, 3), (30.0, 5, 4), (100.0, 2, 1)])
def test_the_border_band_is_cut_into_pieces_as_long_as_the_exit_box_is_wide(face_px, across, down):
    """The exit's box is 2 x 2.5 faces wide: the top and bottom edges take ceil(640 / 5 faces) pieces
    each, the sides ceil(480 / 5 faces), none longer than that and the 1.5 faces they overlap by."""
    w, h = 640, 480
    s = search((w, h))
    s.focus(w - 5.0, h / 2, face_px)
    pieces = set()
    for _ in range(BORDER_SEARCH_FRAMES):
        pieces.update(s.next_boxes()[1:])
    assert len(pieces) == 2 * across + 2 * down
    assert max(max(x1 - x0, y1 - y0) for x0, y0, x1, y1 in pieces) <= 6.5 * face_px + 1


@pytest.mark.parametrize("size, tiles, face", [((640, 480), 12, 54), ((1296, 972), 12, 110), ((1296, 972), 4, 110)])
def test_the_tiles_overlap_so_a_face_up_to_the_overlap_lies_wholly_in_one(size, tiles, face):
    """ACQUIRE_TILE_OVERLAP_PX, 110 px at 1296x972 and in proportion elsewhere (54 at 640x480)."""
    import numpy as np

    w, h = size
    s = search(size, tiles=tiles)
    assert len(s.tiles) > 1
    rng = np.random.default_rng(0)
    for _ in range(400):
        x, y = rng.uniform(0, w - face), rng.uniform(0, h - face)
        assert any(x0 <= x and x + face <= x1 and y0 <= y and y + face <= y1 for x0, y0, x1, y1 in s.tiles), (x, y)
