"""A window's search at its edges: halved once its largest face is 2 x WINDOW_FACE_PX (40 px) wide,
taking only faces within PERIMETER_RANGE (0.3-1.5) of the sizes it expects, halved or not, with the
threshold passes its faces need; and the plan before any frame, empty."""

from __future__ import annotations

import numpy as np
import pytest

from movitd.vision.detect import MarkerDetector
from movitd.vision.search import Search, Window

from test_boundaries_detect import render
from test_boundaries_search import CAL


def square(side: float, x0: float = 150.0, y0: float = 100.0) -> np.ndarray:
    return np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]])


@pytest.fixture(scope="module")
def search():
    return Search(MarkerDetector("DICT_4X4_50", {3}, CAL), CAL.size)


@pytest.mark.parametrize("largest, halved", [(80.0, True), (79.5, False)])
def test_a_window_is_halved_once_its_largest_face_is_80_px(search, largest, halved):
    gray = np.full((480, 640), 128, np.uint8)
    _, _, grow = search._in_window(gray, Window(0, 0, 400, 400, 60.0, largest))
    assert grow == (2.0 if halved else 1.0)


@pytest.mark.parametrize("side, found", [(90.0, True), (130.0, True), (140.0, False), (30.0, True), (24.0, False)])
def test_a_halved_window_takes_faces_from_0_3_to_1_5_times_the_perimeter_it_expects(search, side, found):
    """Expecting 90 px faces (halved: 45 px): perimeters from 108 to 540 full-frame px, 27-135 px sides."""
    window = Window(100, 50, 400, 350, 90.0, 90.0)
    got = search.find(render(square(side)), [window], acquire=False)
    assert [d.id for d in got] == ([3] if found else [])


class Passes:
    """The detector with the threshold passes that quads() was asked for recorded."""

    def __init__(self, detector):
        self.detector, self.asked = detector, []

    def quads(self, image, perimeter_px=None, thresholds="tuned"):
        self.asked.append(thresholds)
        return self.detector.quads(image, perimeter_px, thresholds)

    def __getattr__(self, name):
        return getattr(self.detector, name)


@pytest.mark.parametrize("limb, face_min, face_max, passes", [
    (True, 60.0, 90.0, "decimated"),  # a limb's window, halved: the halved pass (threshold offset for a box mean)
    (True, 30.0, 40.0, "decimated"),  # halved for a limb while its faces stay 15 px, as the acquisition's tiles
    (True, 29.0, 40.0, "tuned"),  # 29 px would be 14.5: not halved, and faces under 30 px get both passes
    (False, 60.0, 90.0, "window"),  # a flat marker's, halved: the 25 px pass alone
    (False, 40.0, 60.0, "window"),  # not halved, faces 30 px or more: the 25 px pass
    (False, 28.0, 40.0, "tuned"),  # faces under 30 px: the 5 px pass too
])
def test_each_window_gets_the_threshold_passes_its_faces_need(search, limb, face_min, face_max, passes):
    spy = Passes(search.detector)
    s = Search(spy, CAL.size)
    s.find(np.full((480, 640), 127, np.uint8), [Window(100, 50, 400, 350, face_min, face_max, limb)], acquire=False)
    assert spy.asked == [passes]


def test_the_plan_before_any_frame_searched_nothing():
    from movitd.vision.search import Acquisition, SearchPlan

    plan = SearchPlan()  # Tracker.last_plan until the first frame
    assert (plan.refind, plan.confirmed, plan.face_windows, plan.windows, plan.second_looks) == ((),) * 5
    assert plan.acquisition == Acquisition("none", (), 1) and plan.jumped is False
    assert sum(len(w) for w in (plan.face_windows, plan.windows, plan.second_looks)) == 0


class Behind:
    """The sweep's thread, done at once: each sweep submitted is finished by the next frame, finding
    nothing (or, with `finds`, something new)."""

    busy = False

    def __init__(self, finds: bool = False):
        self.finds, self.submitted = finds, []

    def submit(self, gray, boxes, d, perimeter, thresholds) -> bool:
        self.submitted.append(d)
        return True

    def take(self):
        return [], [(d, self.finds) for d in self.submitted[-1:]]


@pytest.mark.parametrize("finds, decimations", [(False, [2, 1, 2, 1]), (True, [2, 2, 2, 2])])
def test_a_fruitless_halved_sweep_behind_is_followed_by_one_at_full_size(search, finds, decimations):
    """Touching markers merge when halved: while halved sweeps find nothing new, every other one runs
    at full size; while they find, they stay halved."""
    s = Search(search.detector, CAL.size)
    s.smallest_face_px = 40.0  # faces seen so far: halving keeps them 20 px
    s.behind = Behind(finds)
    got = []
    for _ in range(4):
        s.find(np.full((480, 640), 127, np.uint8), [], acquire=True)
        assert s.last_acquisition.kind == "behind"
        got.append(s.last_acquisition.decimation)
    assert got == decimations == s.behind.submitted
