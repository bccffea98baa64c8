"""What the StatusBoard concludes, at the edges of its limits: the camera's timeout and the
reference's, each just inside and just outside (set apart, so a swap shows), the windows' edges,
nearest-rank quantiles and the sink counters' sums."""

from __future__ import annotations

import dataclasses

import pytest

from movitd import calibration as calib
from movitd.status import FPS_WINDOW_S, WINDOW_S, StatusBoard, _quantile, sink_counters

from test_health import LIMBS, Clock, frame, live_config, record

NONE = dict.fromkeys(LIMBS, False)


def board(camera_timeout_s: float = 1.0, reference_timeout_s: float = 4.0) -> tuple[StatusBoard, Clock]:
    cfg = live_config(reference_timeout_s=reference_timeout_s)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, timeout_s=camera_timeout_s))
    clock = Clock()
    b = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode), clock=clock)
    b.on_camera("streaming", "synthetic")
    return b, clock


def test_frames_are_stale_after_the_camera_timeout_not_the_reference_timeout():
    b, clock = board(camera_timeout_s=1.0, reference_timeout_s=4.0)
    b.on_frame(frame(0), record(0, True, NONE), 5.0)
    clock.t += 1.0  # exactly the camera's limit: still fresh
    assert b.health() == (True, "ok")
    clock.t += 0.25
    assert b.health() == (False, "no frame for 1.2 s (camera streaming)")
    assert b.summary()["state"] == "stalled"


def test_the_reference_may_be_missed_for_its_own_timeout_while_frames_flow():
    b, clock = board(camera_timeout_s=1.0, reference_timeout_s=4.0)
    b.on_frame(frame(0), record(0, True, NONE), 5.0)
    for i in range(1, 9):  # frames every 0.5 s without the reference, 4 s of them
        clock.t += 0.5
        b.on_frame(frame(i), record(i, False, NONE), 5.0)
    assert b.health() == (True, "ok")  # 4.0 s: exactly the reference's limit
    clock.t += 0.5
    b.on_frame(frame(9), record(9, False, NONE), 5.0)
    assert b.health() == (False, "reference marker not seen for 4.5 s (limit 4 s)")
    assert b.summary()["state"] == "no-reference"


def test_a_reference_timeout_shorter_than_the_camera_timeout_is_its_own():
    b, clock = board(camera_timeout_s=3.0, reference_timeout_s=0.5)
    b.on_frame(frame(0), record(0, True, NONE), 5.0)
    clock.t += 0.5
    b.on_frame(frame(1), record(1, False, NONE), 5.0)
    assert b.health() == (True, "ok")
    clock.t += 0.25
    b.on_frame(frame(2), record(2, False, NONE), 5.0)
    assert b.health() == (False, "reference marker not seen for 0.8 s (limit 0.5 s)")


@pytest.mark.parametrize("state", ["failed", "ended", "stopped"])
def test_camera_trouble_comes_first_whatever_the_frames_say(state):
    b, _ = board()
    b.on_frame(frame(0), record(0, True, dict.fromkeys(LIMBS, True)), 5.0)
    b.on_camera(state, "")
    assert b.health() == (False, f"camera {state}")
    assert b.summary()["state"] == f"camera-{state}"
    b.on_camera("streaming")
    assert b.summary()["state"] == "tracking"


def test_states_for_a_person():
    b, _ = board()
    assert b.summary()["state"] == "starting"
    b.on_frame(frame(0), record(0, True, NONE), 5.0)
    assert b.summary()["state"] == "nothing-tracked"
    b.on_frame(frame(1), record(1, True, {**NONE, "right_ankle": True}), 5.0)
    assert b.summary()["state"] == "tracking"


def test_skipped_frames_are_the_gaps_in_frame_numbers():
    b, clock = board()
    for seq in (10, 11, 12, 15, 16, 20):
        b.on_frame(frame(seq), record(seq, True, NONE), 5.0)
        clock.t += 0.01
    assert b.summary()["camera"]["skipped_frames"] == 2 + 3


def test_the_frame_rate_is_intervals_over_time_within_its_window():
    b, clock = board()
    for i in range(11):  # 11 frames, 10 intervals of 0.1 s
        b.on_frame(frame(i), record(i, True, NONE), 5.0)
        clock.t += 0.1
    clock.t -= 0.1
    assert b.summary()["camera"]["fps"] == pytest.approx(10.0)
    clock.t += FPS_WINDOW_S - 0.5  # the first frames leave the rate's window
    assert b.summary()["camera"]["fps"] == pytest.approx(10.0)


def test_one_frame_in_the_window_has_no_rate():
    b, _ = board()
    b.on_frame(frame(0), record(0, True, NONE), 5.0)
    assert b.summary()["camera"]["fps"] == 0.0


def test_a_frame_exactly_window_s_old_is_still_counted_and_one_older_is_not():
    b, clock = board()
    b.on_frame(frame(0), record(0, True, dict.fromkeys(LIMBS, True)), 5.0)
    clock.t += 1.0
    b.on_frame(frame(1), record(1, True, NONE), 5.0)
    clock.t += WINDOW_S - 1.0  # frame 0 is now exactly WINDOW_S old
    s = b.summary()
    assert s["frames_in_window"] == 2 and s["limbs"]["left_wrist"]["tracked_pct"] == 50.0
    clock.t += 0.5
    s = b.summary()
    assert s["frames_in_window"] == 1 and s["limbs"]["left_wrist"]["tracked_pct"] == 0.0
    assert s["limbs"]["left_wrist"]["last_seen_s"] == pytest.approx(WINDOW_S + 0.5)


@pytest.mark.parametrize("values, q, expected", [
    ([1.0], 0.5, 1.0), ([1.0, 2.0], 0.5, 1.0), ([1.0, 2.0, 3.0], 0.5, 2.0), ([1.0, 2.0, 3.0, 4.0], 0.5, 2.0),
    ([float(i) for i in range(1, 21)], 0.95, 19.0), ([float(i) for i in range(1, 21)], 0.96, 20.0),
    ([float(i) for i in range(1, 101)], 0.95, 95.0), ([], 0.5, None), ([3.0, 4.0], 0.0, 3.0), ([3.0, 4.0], 1.0, 4.0),
])
def test_quantiles_are_nearest_rank(values, q, expected):
    assert _quantile(values, q) == expected


def test_sink_counters_sum_by_meaning_and_ignore_flags_and_text():
    raw = {"sent": 5, "written": 2, "bytes": 999, "errors": 1, "write_timeouts": 2, "unreachable": 3, "refused": 4,
           "dropped_queue": 10, "dropped_disconnected": 20, "would_block": 30, "not_ready": 40, "connected": True,
           "lost": 7, "file": "/x", "queued": 3}
    out = sink_counters({"sinks": {"s": raw}})
    assert out == {"s": {"sent": 7, "failed": 10, "dropped": 100, "raw": raw}}
    assert sink_counters(None) == {} and sink_counters({"sinks": None}) == {}


def test_ages_are_given_to_the_millisecond():
    b, clock = board()
    b.on_frame(frame(0), record(0, True, dict.fromkeys(LIMBS, True)), 5.0)
    clock.t += 0.12345
    s = b.summary()
    assert s["camera"]["last_frame_s"] == 0.123 and s["limbs"]["left_wrist"]["last_seen_s"] == 0.123
    assert s["reference"]["last_seen_s"] == 0.123


def test_the_window_keeps_ten_seconds_at_half_again_the_configured_rate():
    b, clock = board()  # 15 fps configured: 225 frames kept
    for i in range(400):  # 40 fps for 10 s: more than the ring holds
        b.on_frame(frame(i), record(i, True, NONE), 5.0)
        clock.t += 0.025
    assert b.summary()["frames_in_window"] == int(15 * WINDOW_S * 1.5)


def test_the_live_view_reuses_three_buffers_and_leaves_the_held_one_alone():
    import numpy as np

    b, clock = board()
    kept = []  # held on to, so that no buffer's id can be reused by a new array
    for i in range(30):
        image = np.full((486, 648), i, np.uint8)
        b.on_frame(frame(i, image), record(i, True, NONE), 5.0)
        clock.t += 0.3  # beyond VIEW_PERIOD_S: every frame is kept
        live = b.live_view()
        assert live.image[0, 0] == i and live.image is not image
        kept.append(live.image)
        b.on_frame(frame(100 + i, np.full((486, 648), 200, np.uint8)), record(100 + i, True, NONE), 5.0)
        clock.t += 0.3
        assert live.image[0, 0] == i  # the next frame's copy went elsewhere
    assert len({id(x) for x in kept}) <= 3
