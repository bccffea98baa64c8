"""The board's account of a required output that delivers nothing, in words: which, since when (the
start, or the wall-clock time of its last delivery), for how long, why; and its frame count from 0."""

from __future__ import annotations

import time

from movitd.sinks.base import Delivery

from test_boundaries_status import NONE, board
from test_health import frame, record


def test_an_output_that_never_delivered_is_named_since_start_with_its_reason():
    b, clock = board()
    udp = Delivery(clock=clock, quiet_s=0.0)
    b.watch_outputs([("udp 127.0.0.1:5005", udp)])
    udp.failed("connection refused")
    clock.t += 2.5  # past health.output_timeout_s (2 s)
    assert b.output_problems() == ["output udp 127.0.0.1:5005 delivered nothing since start (2.5 s): connection refused"]
    assert b.health()[0] is False


def test_an_output_that_delivered_once_is_named_since_the_wall_clock_time_of_that_delivery():
    b, clock = board()
    serial = Delivery(clock=clock, quiet_s=0.0)
    b.watch_outputs([("serial /dev/ttyUSB0", serial)])
    serial.ok()
    serial.ok()  # a delivery (after quiet_s of successes)
    clock.t += 1.0
    serial.failed("write timeout")
    clock.t += 2.0  # 3 s since the delivery
    before = time.time()
    (said,) = b.output_problems()
    after = time.time()
    walls = {time.strftime("%H:%M:%S", time.localtime(t - 3.0)) for t in (before, after)}  # the delivery's time
    assert said in {f"output serial /dev/ttyUSB0 delivered nothing since {w} (3.0 s): write timeout" for w in walls}


def test_the_frame_count_starts_at_0():
    b, clock = board()
    assert b.summary()["frames"] == 0
    for i in range(3):
        b.on_frame(frame(i), record(i, True, NONE), 5.0)
    assert b.summary()["frames"] == 3


def test_the_status_documents_outputs_say_whether_each_delivers_how_long_ago_and_why():
    b, clock = board()
    udp = Delivery(clock=clock, quiet_s=0.0)
    b.watch_outputs([("udp 127.0.0.1:5005", udp)])
    udp.ok()
    udp.ok()  # delivered
    clock.t += 0.12345
    assert b.summary()["outputs"] == {"udp 127.0.0.1:5005": {
        "required": True, "delivering": True, "last_delivered_s": 0.123, "since_s": None, "reason": ""}}
    udp.failed("connection refused")
    clock.t += 2.0
    assert b.summary()["outputs"]["udp 127.0.0.1:5005"] == {
        "required": True, "delivering": False, "last_delivered_s": 2.123, "since_s": 2.1, "reason": "connection refused"}


def test_a_limb_seen_in_the_last_frame_is_valid_in_the_status_document_and_one_unseen_is_not():
    from test_health import LIMBS

    b, clock = board()
    seen = {name: k % 2 == 0 for k, name in enumerate(LIMBS)}
    b.on_frame(frame(0), record(0, True, seen), 5.0)
    limbs = b.summary()["limbs"]
    assert {name: limbs[name]["valid"] for name in LIMBS} == seen


def test_uptime_is_in_tenths_of_a_second():
    b, clock = board()
    clock.t += 12.3456
    assert b.summary()["uptime_s"] == 12.3


def test_the_camera_section_says_its_state_and_detail_as_the_capture_reported_them():
    b, clock = board()
    camera = b.summary()["camera"]
    assert (camera["state"], camera["detail"]) == ("streaming", "synthetic")
    b.on_camera("reopening", "frontend has timed out")
    camera = b.summary()["camera"]
    assert (camera["state"], camera["detail"]) == ("reopening", "frontend has timed out")
