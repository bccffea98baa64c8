"""A face seen once, of an object with no velocity, is followed to the next frame by its appearance."""

import cv2
import numpy as np

from movitd.vision.appearance import Appearances


def _frame(offset, seed=3):
    # a 4x4 ArUco face (6 cells across its black square, 9 px a cell) on a textured, noisy floor
    rng = np.random.default_rng(seed)
    floor = cv2.GaussianBlur(rng.integers(40, 200, (480, 640), dtype=np.uint8), (0, 0), 3)
    face = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), 7, 54)
    white = np.full((72, 72), 255, np.uint8)
    white[9:63, 9:63] = face
    x, y = 300 + offset[0], 200 + offset[1]
    image = floor.copy()
    image[y - 9:y + 63, x - 9:x + 63] = white
    image = np.clip(image + rng.normal(0, 4, image.shape), 0, 255).astype(np.uint8)
    corners = np.array([[x, y], [x + 54, y], [x + 54, y + 54], [x, y + 54]], np.float64) - 0.5
    return image, corners


def test_a_face_is_found_where_it_moved_within_a_decimation_step():
    before, corners = _frame((0, 0))
    appearances = Appearances(cells=6)
    appearances.remember(before, 100, [(7, corners)])
    for move in ((11, -7), (-17, 4), (0, 19), (3, 2)):
        after, truth = _frame(move, seed=4)
        moved = appearances.moved(after, 100, 7, corners)
        assert moved is not None
        assert np.abs(moved - truth).max() <= 4.0  # the matching's decimation; the re-find catches half a cell (4.5 px)


def test_nothing_is_made_up_for_a_face_that_is_gone_or_was_not_seen_then():
    before, corners = _frame((0, 0))
    appearances = Appearances(cells=6)
    appearances.remember(before, 100, [(7, corners)])
    floor, _ = _frame((-250, 0), seed=4)  # moved far beyond reach: only floor where it was
    assert appearances.moved(floor, 100, 7, corners) is None
    assert appearances.moved(before, 75, 7, corners) is None  # remembered at another frame
    assert appearances.moved(before, 100, 8, corners) is None  # another face
