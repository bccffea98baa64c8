"""Delivery, what health reports per output, at its edges (on a clock the test moves): successes count
as a delivery once they have run quiet_s (1 s) without a failure, exactly 1 s included; a failure
starts the count again; and an output is blamed only after a failure since its last delivery (or its
start) and timeout_s without one."""

from __future__ import annotations

from movitd.sinks.base import Delivery

from streaming_helpers import Seconds


def test_successes_count_as_a_delivery_once_they_have_run_quiet_s():
    clock = Seconds(100.0)
    d = Delivery(clock=clock, quiet_s=1.0)
    assert (d.last_ok, d.last_fail, d.reason) == (None, None, "")
    d.ok()  # the first: maybe taken before a refusal came back
    clock.t = 100.999
    d.ok()
    assert d.last_ok is None
    clock.t = 101.0
    d.ok()
    assert d.last_ok == 101.0
    clock.t = 101.5
    d.ok()
    assert d.last_ok == 101.5


def test_a_failure_starts_the_quiet_run_again():
    clock = Seconds(100.0)
    d = Delivery(clock=clock, quiet_s=1.0)
    d.ok()
    clock.t = 100.6
    d.failed("connection refused")
    assert (d.last_fail, d.reason) == (100.6, "connection refused")
    for t in (100.7, 101.2, 101.69):  # successes again, but under a second since the first of them
        clock.t = t
        d.ok()
    assert d.last_ok is None
    clock.t = 101.7
    d.ok()
    assert d.last_ok == 101.7


def test_an_output_is_blamed_after_a_failure_and_timeout_s_without_a_delivery():
    clock = Seconds(100.0)
    d = Delivery(clock=clock, quiet_s=0.0)
    assert d.problem(2.0, 105.0) is None  # sent nothing, failed nothing: not blamed
    d.failed("no route")
    assert d.problem(2.0, 101.99) is None  # under timeout_s since the start
    assert d.problem(2.0, 102.0) == (100.0, "no route")  # since the start
    clock.t = 103.0
    d.ok()
    d.ok()  # delivered at 103
    assert d.last_ok == 103.0 and d.problem(2.0, 110.0) is None  # no failure since the delivery
    clock.t = 104.0
    d.failed("no route")
    assert d.problem(2.0, 104.99) is None and d.problem(2.0, 105.0) == (103.0, "no route")


def test_what_a_queue_drops_adds_up_over_clears_and_refusals():
    from movitd.sinks.base import QueuedWriter

    q = QueuedWriter("t", 10, lambda item: None)  # never started: the items stay queued
    for i in range(3):
        q.put(b"%d" % i)
    assert q.clear() == 3 and q.dropped == 3
    q.put(b"HELLO")
    assert q.keep_if(lambda first: first == b"HELLO") and q.dropped == 3 and len(q) == 1
    q.put(b"x")
    assert not q.keep_if(lambda first: first == b"nope") and q.dropped == 5 and len(q) == 0
