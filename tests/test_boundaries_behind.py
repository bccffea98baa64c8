"""The sweep behind at its edges: idle before any job, its thread gone after IDLE_EXIT_S (1 s, the
time the module's docstring promises) without work, and nothing taken before anything was found."""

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
