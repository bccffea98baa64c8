"""The search's arithmetic at its edges: decimation by powers of two only, windows from corners
(a face's side from its diagonal), merging, the tile count by area, the border as 'left the view'
(within a face of any of the four edges), and the border's schedule of BORDER_SEARCH_FRAMES."""

from __future__ import annotations

import numpy as np
import pytest

from movitd.calibration import CameraCalibration
from movitd.vision.detect import MarkerDetector
from movitd.vision.geometry import single_model
from movitd.vision.search import (BORDER_SEARCH_FRAMES, Outline, Pursuit, Search, Window, corners_window, decimated,
                                  merge_windows, object_window, points_window, power_of_two)

CAL = CameraCalibration(np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]]), np.zeros((1, 5)),
                        (640, 480))


def search(size=(640, 480), tiles: int = 12) -> Search:
    return Search(MarkerDetector("DICT_4X4_50", {0, 1}, CAL), size, tiles=tiles)


@pytest.mark.parametrize("d, p", [(0.3, 1), (1.0, 1), (1.6, 1), (1.99, 1), (2.0, 2), (3.9, 2), (4.0, 4), (7.99, 4), (8.0, 8)])
def test_decimation_is_the_largest_power_of_two_not_above(d, p):
    assert power_of_two(d) == p


def test_decimating_is_a_box_mean_over_whole_cells_and_refuses_other_factors():
    crop = np.arange(7 * 9, dtype=np.uint8).reshape(7, 9) * 3
    half = decimated(crop, 2)
    assert half.shape == (3, 4)
    assert half[0, 0] == round(crop[:2, :2].mean()) and half[2, 3] == round(crop[4:6, 6:8].mean())
    assert decimated(crop, 1) is crop
    with pytest.raises(ValueError, match="power of two"):
        decimated(crop, 3)


def test_a_window_around_corners_is_pad_faces_sides_around_them_a_side_being_the_diagonal_over_root_2():
    face = np.array([[[100.0, 200.0], [140.0, 200.0], [140.0, 240.0], [100.0, 240.0]]])  # 40 px, diagonal 56.6
    w = corners_window(face, 1.0, (640, 480))
    assert w.face_min_px == pytest.approx(40.0, rel=1e-3) and w.face_max_px == pytest.approx(40.0, rel=1e-3)
    assert (w.x0, w.y0) == (59, 159) and (w.x1, w.y1) == (181, 281)  # a side of 40.0004: int() of 59.9996
    assert corners_window(face, 0.0, (640, 480)) == Window(100, 200, 141, 241, w.face_min_px, w.face_max_px)


def test_a_window_around_several_faces_spans_them_all_and_expects_the_smallest_to_the_largest():
    small = np.array([[100.0, 200.0], [120.0, 200.0], [120.0, 220.0], [100.0, 220.0]])  # 20 px
    large = small * [1.0, 1.0] + [200.0, 50.0]
    large[1:3, 0] += 20.0
    large[2:, 1] += 20.0  # 40 px, from (300, 250) to (340, 290)
    w = corners_window(np.stack([small, large]), 0.5, (640, 480))
    assert w.face_min_px == pytest.approx(20.0, rel=1e-3) and w.face_max_px == pytest.approx(40.0, rel=1e-3)
    # padded by half the largest face's side (40.0004 from its diagonal: int() of 79.9998 is 79)
    assert (w.x0, w.y0, w.x1, w.y1) == (79, 179, 361, 311)
    assert points_window(np.stack([small, large]).reshape(-1, 2).tolist(), 0.5, (640, 480)) == w


def test_a_window_clipped_to_less_than_8_px_or_of_no_numbers_is_none():
    outside = np.array([[[-60.0, 10.0], [-20.0, 10.0], [-20.0, 50.0], [-60.0, 50.0]]])
    assert corners_window(outside, 0.0, (640, 480)) is None  # wholly left of the frame
    assert corners_window(outside + [26.5, 0.0], 0.0, (640, 480)) is None  # up to x = 6.5: 7 px of the frame
    assert corners_window(outside + [27.0, 0.0], 0.0, (640, 480)).x1 == 8  # up to x = 7: 8 px, kept
    assert corners_window(np.full((1, 4, 2), np.nan), 1.0, (640, 480)) is None


def test_windows_merge_when_their_union_is_smaller_than_the_two_and_only_touching_ones_stay_apart():
    a, b = Window(0, 0, 100, 100, 20, 30), Window(50, 0, 150, 100, 10, 40)
    assert merge_windows([a, b]) == [Window(0, 0, 150, 100, 10, 40)]
    touching = Window(100, 0, 200, 100, 20, 30)
    assert not a.overlaps(touching) and merge_windows([a, touching]) == [a, touching]
    corner = Window(90, 90, 300, 300, 20, 30)  # overlap 10x10, union 300x300 > the two: apart
    assert a.overlaps(corner) and merge_windows([a, corner]) == [a, corner]
    assert a.union(b).limb is False and Window(0, 0, 1, 1, 1, 1, True).union(Window(0, 0, 1, 1, 1, 1, True)).limb


@pytest.mark.parametrize("size", [(1296, 972), (640, 480), (1920, 1080), (320, 240)])
def test_tiles_cover_the_frame_and_their_count_goes_with_its_area(size):
    s = search(size)
    covered = np.zeros(size[::-1], bool)
    for x0, y0, x1, y1 in s.tiles:
        covered[y0:y1, x0:x1] = True
    assert covered.all()
    assert len(s.tiles) == {(1296, 972): 12, (640, 480): 4, (1920, 1080): 21, (320, 240): 1}[size]  # today's grids


@pytest.mark.parametrize("x, y, left", [(30.0, 200.0, True), (30.01, 200.0, False), (300.0, 30.0, True),
                                        (300.0, 30.01, False), (609.0, 200.0, True), (608.99, 200.0, False),
                                        (300.0, 449.0, True), (300.0, 448.99, False), (-5.0, 200.0, True)])
def test_an_object_lost_within_a_face_of_any_edge_has_left_the_view(x, y, left):
    assert search().left_view(x, y, 30.0) is left


def test_the_border_alone_is_searched_for_border_search_frames_then_the_sweep_again():
    s = search()
    s.focus(5.0, 200.0, 30.0)
    assert s.on_border
    for _ in range(BORDER_SEARCH_FRAMES - 1):
        s.next_boxes()
        assert s.on_border
    s.next_boxes()
    assert not s.on_border
    assert s.next_boxes() == [s.tiles[s.focus_tile]]  # the exit's tile first, then the sweep


def test_the_sweep_takes_the_tiles_in_turn_and_every_other_one_is_the_focus():
    s = search((1296, 972))
    assert [s.next_boxes()[0] for _ in range(12)] == s.tiles
    s.focus(1200.0, 900.0)
    assert not s.on_border
    got = [s.next_boxes()[0] for _ in range(4)]
    assert got[0] == got[2] == s.tiles[-1] and got[1] == s.tiles[0] and got[3] == s.tiles[1]
    assert s.next_boxes(whole=True) == [(0, 0, 1296, 972)]


def test_a_resting_frame_passes_over_a_plain_tile_never_a_lost_objects_own():
    s = search((1296, 972))
    s.focus(1200.0, 900.0, name="right_ankle")  # the last tile
    assert s.focus_due and s.next_boxes() == [s.tiles[-1]]
    assert not s.focus_due  # a plain turn next: a resting frame may pass over it
    s.rest()
    assert s.focus_due and s.next_boxes() == [s.tiles[-1]]  # the ankle's tile again
    assert s.next_boxes() == [s.tiles[0]]  # and the plain sweep where it was


def test_only_the_sweeps_plain_tile_may_rest_never_the_borders_exit_box_nor_a_lost_objects_tile():
    s = search()
    assert s.may_rest  # the plain sweep
    s.focus(5.0, 200.0, 30.0, name="left_wrist")  # left through the left edge
    for _ in range(BORDER_SEARCH_FRAMES):
        assert s.on_border and not s.may_rest  # the exit's box, every frame it is due
        s.next_boxes()
    assert s.focus_due and not s.may_rest  # then the exit's tile
    s.next_boxes()
    assert s.may_rest  # and a plain tile


def test_a_frame_busy_with_face_windows_rests_every_other_plain_tile_even_just_after_a_loss():
    pursuit = Pursuit()
    pursuit.lost["left_wrist"] = t = 1_000_000_000  # lost this frame: not resting yet by itself
    assert not pursuit.resting(t, "reference", True)
    busy = [pursuit.resting(t + k, "reference", True, busy=True) for k in range(4)]
    assert busy == [True, False, True, False]  # every other plain turn: never two rests in a row
    assert not pursuit.resting(t, "reference", False, busy=True)  # the reference not held: never
    pursuit.lost["reference"] = t
    assert not pursuit.resting(t, "reference", True, busy=True)  # the reference lost: never
    assert not Pursuit().resting(t, "reference", True, busy=True)  # nothing lost: nothing to rest


def test_each_lost_object_keeps_its_tile_and_the_focus_turns_take_them_in_turn():
    s = search((1296, 972))
    s.focus(1200.0, 900.0, name="right_ankle")  # the last tile
    s.focus(60.0, 40.0, name="left_wrist")  # the first
    # every lost object's tile in a row, then one tile of the plain sweep
    turns = [s.next_boxes()[0] for _ in range(6)]
    assert turns == [s.tiles[-1], s.tiles[0], s.tiles[0], s.tiles[-1], s.tiles[0], s.tiles[1]]
    s.unfocus("right_ankle")  # found again
    assert [s.next_boxes()[0] for _ in range(4)][0::2] == [s.tiles[0], s.tiles[0]]
    assert s.sweep()[0] == s.tiles[0]
    s.focus(None)  # nothing lost any more: the plain sweep
    assert s.focus_tile is None and s.sweep() == s.tiles


def test_an_object_window_clipped_by_the_frame_starts_at_its_first_row_and_column():
    import cv2

    outline = Outline.of(single_model("s", "single", 7, 40.0))
    R = np.diag([1.0, -1.0, -1.0])  # facing the camera
    k, dist = CAL.camera_matrix, CAL.dist_coeffs
    w = object_window(outline, R, np.array([-240.0, -170.0, 500.0]), k, dist, 10.0, (640, 480))
    assert w is not None and (w.x0, w.y0) == (0, 0)  # the pad reaches past the top-left corner
    far = object_window(outline, R, np.array([-700.0, 0.0, 500.0]), k, dist, 10.0, (640, 480))
    assert far is None  # wholly left of the frame
    inside = object_window(outline, R, np.array([0.0, 0.0, 500.0]), k, dist, 0.0, (640, 480))
    corners = cv2.projectPoints(outline.corners, np.zeros(3), np.array([0.0, 0.0, 500.0]), k, dist)[0].reshape(-1, 2)
    face = 600.0 * 40.0 / 500.0  # 48 px
    pad = 0.25 * face  # a flat marker: a quarter of a face around it
    assert inside.x0 == int(corners[:, 0].min() - pad) and inside.y1 == int(corners[:, 1].max() + pad) + 1
    assert inside.face_min_px == pytest.approx(face) == inside.face_max_px


@pytest.mark.parametrize("d", [2, 4])
def test_points_found_on_a_decimated_window_map_back_to_the_same_place_in_the_frame(d):
    """_to_frame's promise: pixel centres map as the box filter (INTER_AREA) places them."""
    from movitd.vision.search import _to_frame

    frame = np.zeros((120, 160), np.uint8)
    frame[40:48, 24:32] = 255  # a block whose centre is (27.5, 43.5) in the frame
    x0, y0 = 8, 16  # the window's offset
    small = decimated(frame[y0:, x0:], d).astype(float)
    ys, xs = np.nonzero(small)
    found = np.array([[[(xs * small[ys, xs]).sum() / small.sum(), (ys * small[ys, xs]).sum() / small.sum()]] * 4])
    back = _to_frame(found, 1.0 / d, x0, y0)
    assert back[0, 0] == pytest.approx([27.5, 43.5])


@pytest.mark.parametrize("face_min, halved", [(44.0, True), (43.0, False)])
def test_a_window_is_halved_only_while_its_smallest_face_stays_22_px(face_min, halved):
    """WINDOW_FACE_PX 40 for the largest face, MIN_SCALED_FACE_PX 22 for the smallest: 90 px faces
    would allow halving, a 43 px one would then be 21.5 px."""
    s = search()
    gray = np.full((480, 640), 128, np.uint8)
    _, _, grow = s._in_window(gray, Window(0, 0, 400, 400, face_min, 90.0))
    assert grow == (2.0 if halved else 1.0)


def test_an_exit_beyond_the_frame_is_taken_at_the_frames_last_pixel():
    """The exit's box reaches BORDER_EXIT_FACES (2.5) faces around where the object was last, clamped
    into the frame first (x 0..639, y 0..479 at 640x480)."""
    s = search()
    s.focus(-50.0, 200.0, 30.0)
    assert s.next_boxes()[0] == (0, 125, 76, 276)
    s.focus(700.0, 200.0, 30.0)
    assert s.next_boxes()[0] == (564, 125, 640, 276)
    s.focus(300.0, 900.0, 30.0)
    assert s.next_boxes()[0] == (225, 404, 376, 480)
