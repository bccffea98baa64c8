"""The sweep behind at its edges: idle before any job, its thread gone after IDLE_EXIT_S (1 s, the
time the module's docstring promises) without work, nothing taken before anything was found; one
sweep at a time on a daemon thread, each finished sweep saying whether it found anything, its finds
in frame pixels, and the worker's CPU time adding up (with a stand-in for search.boxed_quads); the
frame copied once a sweep, into one buffer every sweep reuses."""

from __future__ import annotations

from movitd.vision import behind
from movitd.vision.behind import BehindSearch
from movitd.vision.detect import MarkerDetector

from test_boundaries_search import CAL


def test_the_thread_waits_one_second_for_work_before_it_ends():
    assert behind.IDLE_EXIT_S == 1.0


def test_before_any_job_the_sweep_is_idle_has_no_thread_and_nothing_to_give():
    b = BehindSearch(MarkerDetector("DICT_4X4_50", {0}, CAL), lambda *a: (None, []))
    assert b.busy is False and b._thread is None
    assert b.take() == ([], []) and b.jobs == 0


class Find:
    """search.boxed_quads' stand-in: finds id 7 in crops whose first pixel is 255, spends `cpu_s` of
    CPU on each, and waits for `go` first when told to."""

    def __init__(self, cpu_s: float = 0.0, hold: bool = False):
        import threading

        self.cpu_s, self.go, self.calls, self.crops = cpu_s, threading.Event(), 0, []
        if not hold:
            self.go.set()

    def __call__(self, detector, crop, x0, y0, d, perimeter, thresholds):
        import time

        import numpy as np

        self.go.wait(10)
        self.calls += 1
        self.crops.append(crop)
        end = time.thread_time() + self.cpu_s
        while time.thread_time() < end:
            pass
        found = crop[0, 0] == 255
        return (np.zeros((1, 4, 2)) + [x0, y0], [7]) if found else (np.zeros((0, 4, 2)), [])


def sweep(find) -> BehindSearch:
    return BehindSearch(MarkerDetector("DICT_4X4_50", {7}, CAL), find)


def test_a_sweep_is_started_only_when_none_is_under_way_and_says_so():
    import numpy as np

    from streaming_helpers import wait_for

    find = Find(hold=True)
    b = sweep(find)
    gray = np.zeros((100, 100), np.uint8)
    assert b.submit(gray, [(0, 0, 50, 50)], 2, (10.0, 100.0), "decimated") is True
    assert b.busy is True
    assert b.submit(gray, [(50, 50, 100, 100)], 2, (10.0, 100.0), "decimated") is False  # one under way
    assert b._thread.daemon  # a tracker dropped mid-sweep never keeps the process alive
    find.go.set()
    assert wait_for(lambda: b.busy is False)
    assert b.take() == ([], [(2, False)]) and find.calls == 1 and b.jobs == 1


def test_each_finished_sweep_says_whether_it_found_anything_and_its_finds_in_frame_pixels():
    import numpy as np

    from streaming_helpers import wait_for

    b = sweep(Find())
    gray = np.zeros((100, 100), np.uint8)
    gray[60, 60] = 255
    assert b.submit(gray, [(0, 0, 50, 50), (60, 60, 100, 100)], 1, (10.0, 100.0), "stock")
    assert wait_for(lambda: b.jobs == 1)
    finds, done = b.take()
    assert done == [(1, True)] and len(finds) == 1 and finds[0][1] == [7]
    assert np.array_equal(finds[0][0][0, 0], [60, 60])  # the crop's offset back in frame pixels
    assert b.submit(gray, [(0, 0, 50, 50)], 2, (10.0, 100.0), "decimated")
    assert wait_for(lambda: b.jobs == 2)
    assert b.take() == ([], [(2, False)])


def test_the_workers_cpu_time_adds_up_over_its_sweeps():
    import numpy as np

    from streaming_helpers import wait_for

    b = sweep(Find(cpu_s=0.03))
    assert b.cpu_s == 0.0
    gray = np.zeros((100, 100), np.uint8)
    spent = []
    for k in (1, 2):
        assert b.submit(gray, [(0, 0, 50, 50)], 2, (10.0, 100.0), "decimated")
        assert wait_for(lambda: b.jobs == k)
        spent.append(b.cpu_s)
    assert 0.03 <= spent[0] < 0.06 and 0.03 <= spent[1] - spent[0] < 0.06  # (thread CPU: the load does not count)


def test_the_sweep_reads_its_own_copy_of_the_frame_not_the_cameras_buffer():
    """The camera takes its buffer back once the frame is processed, while the sweep is still under way."""
    import numpy as np

    from streaming_helpers import wait_for

    find = Find(hold=True)
    b = sweep(find)
    gray = np.zeros((100, 100), np.uint8)
    gray[60, 60] = 255
    assert b.submit(gray, [(0, 0, 50, 50), (60, 60, 100, 100)], 1, (10.0, 100.0), "stock")
    gray[:] = 0  # the buffer overwritten by the next frame
    find.go.set()
    assert wait_for(lambda: b.jobs == 1)
    finds, done = b.take()
    assert done == [(1, True)] and [ids for _, ids in finds] == [[7]]


def test_each_sweep_copies_the_frame_once_into_the_buffer_the_sweeps_share():
    """Its tiles are views of one copy, not a copy each (they overlap), and the next sweep reuses it."""
    import numpy as np

    from streaming_helpers import wait_for

    find = Find()
    b = sweep(find)
    boxes = [(0, 0, 60, 60), (40, 0, 100, 60), (0, 40, 60, 100), (40, 40, 100, 100)]
    for k, value in enumerate((10, 20), start=1):
        gray = np.full((100, 100), value, np.uint8)
        assert b.submit(gray, boxes, 2, (10.0, 100.0), "decimated")
        assert wait_for(lambda: b.jobs == k)
    shared = find.crops[0].base
    assert shared is not None and shared.shape == (100, 100)
    assert all(crop.base is shared for crop in find.crops) and len(find.crops) == 8
    assert [int(crop[0, 0]) for crop in find.crops] == [20] * 8  # the buffer holds the second frame now
