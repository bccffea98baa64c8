"""The sinks' shared parts at their edges: the log's rate limit at exactly its interval, the
bounded queue at exactly its length, and what a reconnect's clear() counts."""

from __future__ import annotations

import logging
import threading

from movitd.sinks.base import QueuedWriter, RateLimitedLog

from streaming_helpers import Seconds, wait_for



def test_a_failure_is_logged_at_once_then_once_per_interval_with_the_count_suppressed(caplog):
    clock = Seconds(0.0)
    rl = RateLimitedLog(logging.getLogger("t.rl"), interval_s=10.0, clock=clock)
    rl.warning("refused", "refused")
    for clock.t in (1.0, 5.0, 9.999):
        rl.warning("refused", "refused")
    assert [r.getMessage() for r in caplog.records] == ["refused"]
    clock.t = 10.0  # exactly the interval after the last report
    rl.warning("refused", "refused")
    assert caplog.records[-1].getMessage() == "refused (3 more since the last report)"
    clock.t = 20.0
    rl.warning("refused", "refused")
    assert caplog.records[-1].getMessage() == "refused"  # nothing suppressed in between
    rl.warning("other", "another kind")
    assert caplog.records[-1].getMessage() == "another kind"  # kinds are limited apart


def test_a_recovery_is_logged_once_only_for_a_reported_failure_quiet_for_quiet_s(caplog):
    clock = Seconds(0.0)
    caplog.set_level(logging.INFO, logger="t.rec")
    rl = RateLimitedLog(logging.getLogger("t.rec"), interval_s=10.0, clock=clock)
    rl.recovered("open", "open again")
    assert caplog.records == []  # nothing was reported
    rl.warning("open", "cannot open")
    clock.t = 1.0
    rl.recovered("open", "open again", quiet_s=1.5)
    assert [r.getMessage() for r in caplog.records] == ["cannot open"]
    clock.t = 1.5
    rl.recovered("open", "open again", quiet_s=1.5)
    assert [r.getMessage() for r in caplog.records] == ["cannot open", "open again"]
    rl.recovered("open", "open again", quiet_s=1.5)
    assert len(caplog.records) == 2
    rl.warning("open", "cannot open")  # reported at once again: the recovery reset the limit
    assert caplog.records[-1].getMessage() == "cannot open"


def test_the_queue_holds_exactly_maxlen_and_put_drops_the_oldest_without_blocking():
    written, gate, started = [], threading.Event(), threading.Event()

    def write(item):
        started.set()
        gate.wait(10)
        written.append(item)

    w = QueuedWriter("t", 3, write).start()
    w.put(b"0")
    assert started.wait(10)  # b"0" is being written
    for i in range(1, 4):
        w.put(b"%d" % i)
    assert len(w) == 3 and w.dropped == 0  # exactly full
    w.put(b"4")
    assert len(w) == 3 and w.dropped == 1
    gate.set()
    w.close()
    assert written == [b"0", b"2", b"3", b"4"]


def test_clear_drops_what_waits_and_counts_it():
    gate, started = threading.Event(), threading.Event()

    def write(item):
        started.set()
        gate.wait(10)

    w = QueuedWriter("t", 10, write).start()
    w.put(b"a")
    assert started.wait(10)
    w.put(b"b")
    w.put(b"c")
    assert w.clear() == 2 and len(w) == 0 and w.dropped == 2
    assert w.clear() == 0 and w.dropped == 2
    gate.set()
    w.close()


def test_a_write_that_raises_does_not_stop_the_writer(caplog):
    written = []

    def write(item):
        if item == b"bad":
            raise RuntimeError("a sink's bug")
        written.append(item)

    w = QueuedWriter("t", 10, write).start()
    for item in (b"a", b"bad", b"b"):
        w.put(item)
    assert wait_for(lambda: written == [b"a", b"b"])
    w.close()
    assert [r.getMessage() for r in caplog.records] == ["writer thread t: unexpected error; going on"]
    assert caplog.records[0].exc_info[0] is RuntimeError


def test_the_idle_call_runs_first_and_while_nothing_is_queued():
    calls = []
    w = QueuedWriter("t", 10, lambda item: None, idle=lambda: calls.append(1), idle_s=0.01).start()
    assert wait_for(lambda: len(calls) >= 3)
    w.close()


def test_a_warning_carries_a_traceback_only_when_asked_and_its_extra_fields(caplog):
    rl = RateLimitedLog(logging.getLogger("t.extra"), clock=Seconds(0.0))
    assert rl.interval_s == 10.0
    rl.warning("a", "plain", sink="udp x")
    assert not caplog.records[-1].exc_info and caplog.records[-1].sink == "udp x"
    try:
        raise OSError("boom")
    except OSError:
        rl.warning("b", "with traceback", exc_info=True)
    assert caplog.records[-1].exc_info[0] is OSError


def test_a_queued_item_is_written_at_once_not_after_the_idle_period():
    written = []
    w = QueuedWriter("t", 10, written.append, idle_s=60.0).start()
    w.put(b"now")
    assert wait_for(lambda: written == [b"now"], 5.0)
    w.put(b"and now")
    assert wait_for(lambda: written == [b"now", b"and now"], 5.0)
    w.close()


def test_an_idle_writer_waits_idle_s_between_idle_calls_instead_of_spinning():
    calls = []
    w = QueuedWriter("t", 10, lambda item: None, idle=lambda: calls.append(1), idle_s=0.1).start()
    assert wait_for(lambda: len(calls) >= 2)
    n = len(calls)
    assert not wait_for(lambda: len(calls) > n + 20, 0.5)  # about 5 in 0.5 s, never hundreds
    w.close()
