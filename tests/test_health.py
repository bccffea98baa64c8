"""The health/status endpoint with real parts: a real tracking loop on the simulated camera feeding
the StatusBoard, a real HTTP server on loopback, real requests (urllib, raw sockets, a client
process of 50 threads), real JPEG decoding, the real `movitd status` command."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import types
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from movitd import calibration as calib
from movitd import config
from movitd.camera import make_camera
from movitd.capture import Capture, FrameQueue
from movitd.exposure import plan_exposure
from movitd.health import HealthServer, HealthServerError
from movitd.health import metrics
from movitd.health.pi import PiSensors, decode_throttled
from movitd.health.view import Overlay
from movitd.pipeline import Tracker
from movitd.records import NOT_SEEN, FrameRecord, ObjectState, ReferenceState
from movitd.status import FPS_WINDOW_S, LiveFrame, StatusBoard
from movitd.camera.base import Frame
from movitd.stream import Streamer
from movitd.vision.geometry import marker_set
from streaming_helpers import wait_for

REPO = Path(__file__).resolve().parents[1]
FPS = 15.0  # well inside what a loaded 2-core machine renders and tracks at 648x486

LIVE_CONFIG = f"""
camera:
  backend: synthetic
  mode: [648, 486]
  fps: {FPS}
  synthetic: {{seed: 3, realtime: true, blur_samples: 2}}
markers:
  reference: {{id: 0, size_mm: 60}}
outputs:
  - {{type: udp, host: 127.0.0.1, port: 9, format: json}}
health: {{port: 8080}}
"""


def live_config(**health) -> config.Config:
    cfg = config.parse(LIVE_CONFIG, "live.yaml")
    return dataclasses.replace(cfg, health=dataclasses.replace(cfg.health, port=0, **health))


class LiveLoop:
    """The daemon's loop, as service.py runs it: camera thread -> newest frame -> Tracker -> Streamer,
    and the StatusBoard fed on the way. Counts frames per second so a test can compare rates."""

    def __init__(self, cfg: config.Config):
        self.cfg = cfg
        self.calibration = calib.for_camera(cfg.camera.calibration, cfg.camera.mode)
        markers = marker_set(cfg.markers)
        exposure = plan_exposure(cfg, markers)
        self.tracker = Tracker(markers, cfg.markers.dictionary, self.calibration)
        self.streamer = Streamer(cfg)
        self.board = StatusBoard(cfg, self.calibration)
        self.queue = FrameQueue(depth=1)
        self.capture = Capture(make_camera(cfg, self.calibration, exposure.exposure_us), self.queue,
                               on_state=self.board.on_camera)
        self.times: list[float] = []  # the board's own stamp of each frame it was handed
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tracking", daemon=True)

    def __enter__(self) -> "LiveLoop":
        self.streamer.start()
        self.capture.start()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        self.capture.stop()
        self.streamer.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            frame = self.queue.get(timeout=0.1)
            if frame is None:
                continue
            try:
                t0 = time.perf_counter()
                record = self.tracker.process(frame)
                self.streamer.frame(record)
                self.board.on_frame(frame, record, (time.perf_counter() - t0) * 1e3,
                                    self.tracker.last_detections, self.tracker.last_reference_pose)
                self.board.on_dropped(self.queue.dropped)
                self.times.append(self.board.last_frame_t)
            finally:
                frame.release()
            self.streamer.tick()

    def wait_frames(self, n: int, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.times) < n:
            assert time.monotonic() < deadline, f"only {len(self.times)} frames in {timeout_s} s"
            time.sleep(0.05)

    def rate(self, seconds: float) -> float:
        """Frames per second over the next `seconds`."""
        n0, t0 = len(self.times), time.monotonic()
        time.sleep(seconds)
        return (len(self.times) - n0) / (time.monotonic() - t0)


def handed_rates(times: list[float], t_asked: float, t_answered: float) -> tuple[float, float]:
    """The least and the most the board's achieved rate can be for frames handed to it at `times`,
    asked at some moment between `t_asked` and `t_answered`: intervals over time within FPS_WINDOW_S."""
    moments = [t_asked, t_answered] + [x for x in times if t_asked <= x <= t_answered] + \
        [x + FPS_WINDOW_S + 1e-9 for x in times if t_asked <= x + FPS_WINDOW_S <= t_answered]
    rates = []
    for now in moments:
        recent = [x for x in times if now - FPS_WINDOW_S <= x <= now]
        rates.append((len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) >= 2 and recent[-1] > recent[0] else 0.0)
    return min(rates), max(rates)


@pytest.fixture(scope="module")
def live():
    """A tracking loop and its endpoint, shared by the tests that only read."""
    cfg = live_config()
    with LiveLoop(cfg) as loop:
        server = HealthServer(cfg.health, loop.board, loop.streamer, request_timeout_s=1.0, write_timeout_s=2.0)
        server.start()
        loop.wait_frames(10)
        try:
            yield loop, server
        finally:
            server.stop()


def get(url: str, headers: dict | None = None, timeout: float = 10.0) -> tuple[int, dict, bytes]:
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=timeout) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def raw(port: int, data: bytes, timeout: float = 5.0) -> bytes:
    """Send bytes as they are, read until the server closes."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(data)
        chunks = []
        while True:
            chunk = s.recv(65536)
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)


# --- what the board concludes (hand-made records, a clock the test moves) -----------------------

class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def record(seq: int, reference: bool, limbs: dict[str, bool]) -> FrameRecord:
    seen = ObjectState(True, (1.0, 2.0, 3.0), (1,), 0.2, (10.0, 20.0, 400.0))
    return FrameRecord(seq, seq * 25_000_000, 4000, 2.0, ReferenceState(reference, 0.1 if reference else None),
                       {name: seen if v else NOT_SEEN for name, v in limbs.items()})


def frame(seq: int, image: np.ndarray | None = None) -> Frame:
    return Frame(np.zeros((486, 648), np.uint8) if image is None else image, seq, seq * 25_000_000, 4000, 2.0)


def board_with_clock() -> tuple[StatusBoard, Clock, config.Config]:
    cfg = live_config()
    clock = Clock()
    return StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode), clock=clock), clock, cfg


LIMBS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")


def test_tracked_percent_is_over_the_last_ten_seconds_and_last_seen_is_an_age():
    board, clock, _ = board_with_clock()
    # 10 s of left_wrist always, right_wrist every other frame, ankles never; then 10 s of nothing
    for i in range(150):
        board.on_frame(frame(i), record(i, True, {"left_wrist": True, "right_wrist": i % 2 == 0,
                                                  "left_ankle": False, "right_ankle": False}), 5.0)
        clock.t += 1 / FPS
    s = board.summary()
    assert s["limbs"]["left_wrist"]["tracked_pct"] == 100.0
    assert s["limbs"]["right_wrist"]["tracked_pct"] == pytest.approx(50.0, abs=0.5)
    assert s["limbs"]["left_ankle"]["tracked_pct"] == 0.0 and s["limbs"]["left_ankle"]["last_seen_s"] is None
    assert s["reference"]["tracked_pct"] == 100.0
    assert s["camera"]["fps"] == pytest.approx(FPS, rel=1e-6)
    for i in range(150, 300):
        board.on_frame(frame(i), record(i, True, dict.fromkeys(LIMBS, False)), 5.0)
        clock.t += 1 / FPS
    s = board.summary()
    assert s["limbs"]["left_wrist"]["tracked_pct"] == 0.0
    assert s["limbs"]["left_wrist"]["last_seen_s"] == pytest.approx(151 / FPS, abs=0.01)  # seen last in frame 149
    assert s["state"] == "nothing-tracked"


def test_processing_quantiles_skipped_frames_and_dropped_frames_are_reported():
    board, clock, _ = board_with_clock()
    for i in range(100):
        seq = i if i < 50 else i + 7  # 7 frames never reached the loop
        board.on_frame(frame(seq), record(seq, True, dict.fromkeys(LIMBS, True)), float(i + 1))
        clock.t += 0.05
    board.on_dropped(3)
    s = board.summary()
    assert s["processing_ms"]["p50"] == 50.0 and s["processing_ms"]["p95"] == 95.0
    assert s["camera"]["skipped_frames"] == 7 and s["camera"]["dropped_frames"] == 3
    assert s["camera"]["exposure_us"] == 4000 and s["camera"]["gain"] == 2.0


def test_healthz_reasons_say_what_is_wrong():
    board, clock, cfg = board_with_clock()
    assert board.health() == (False, "no frame yet (camera starting, 0.0 s since start)")
    board.on_camera("streaming", "synthetic")
    board.on_frame(frame(0), record(0, False, dict.fromkeys(LIMBS, False)), 5.0)
    assert board.health() == (False, "reference marker not seen since start")
    board.on_frame(frame(1), record(1, True, dict.fromkeys(LIMBS, False)), 5.0)
    assert board.health() == (True, "ok")
    clock.t += cfg.health.reference_timeout_s + 0.5
    board.on_frame(frame(2), record(2, False, dict.fromkeys(LIMBS, False)), 5.0)
    ok, reason = board.health()
    assert not ok and reason.startswith("reference marker not seen for 2.5 s")
    board.on_frame(frame(3), record(3, True, dict.fromkeys(LIMBS, False)), 5.0)
    clock.t += cfg.camera.timeout_s + 1.0
    assert board.health() == (False, f"no frame for {cfg.camera.timeout_s + 1.0:.1f} s (camera streaming)")
    board.on_camera("failed", "camera timeout")
    assert board.health() == (False, "camera failed: camera timeout")
    assert board.summary()["state"] == "camera-failed"


def test_the_live_view_copies_pixels_a_few_times_a_second_into_reused_buffers():
    board, clock, _ = board_with_clock()
    image = np.zeros((486, 648), np.uint8)
    buffers = set()
    kept = 0
    for i in range(200):
        image[:] = i % 256
        board.on_frame(frame(i, image), record(i, True, dict.fromkeys(LIMBS, True)), 5.0)
        clock.t += 0.05  # 20 fps: a copy every 5th frame at 4 Hz
        live = board.live_view()
        if live is not None and live.record.seq == i:
            kept += 1
            assert live.image[0, 0] == i % 256 and live.image is not image  # the board's own copy
            buffers.add(id(live.image))
    assert 30 <= kept <= 41  # 10 s at <= 4 Hz (every 5th or 6th frame, as float steps fall)
    assert len(buffers) <= 3  # a triple buffer, never a new array per frame


# --- the server with the real loop ---------------------------------------------------------------

def test_healthz_status_metrics_and_the_view_answer_while_tracking(live):
    loop, server = live
    code, headers, body = get(server.url + "/healthz")
    assert (code, body) == (200, b"ok\n")
    t_asked = time.monotonic()
    code, headers, body = get(server.url + "/status")
    t_answered = time.monotonic()
    assert code == 200 and headers["Content-Type"] == "application/json"
    s = json.loads(body)
    assert s["healthy"] and s["state"] in ("tracking", "nothing-tracked") and s["version"]
    assert len(s["config_digest"]) == 16
    cam = s["camera"]
    assert cam["mode"] == [648, 486] and cam["fps_configured"] == FPS and cam["state"] == "streaming"
    # the rate of the frames the loop handed over, whatever rate a loaded machine keeps up
    assert wait_for(lambda: loop.times[-1] > t_answered)  # every frame handed before the answer is listed
    low, high = handed_rates(list(loop.times), t_asked, t_answered)
    assert cam["fps"] > 0 and low - 0.01 <= cam["fps"] <= high + 0.01  # /status rounds to 0.01
    assert cam["exposure_us"] > 0 and cam["gain"] > 0
    assert set(s["limbs"]) == set(LIMBS)
    assert all(0 <= o["tracked_pct"] <= 100 for o in s["limbs"].values())
    assert s["reference"]["valid"] and s["reference"]["tracked_pct"] > 50
    assert s["processing_ms"]["p50"] > 0 and s["processing_ms"]["p95"] >= s["processing_ms"]["p50"]
    (sink,) = s["sinks"].values()
    assert sink["sent"] > 0 and {"failed", "dropped", "raw"} <= set(sink)
    assert "cpu_temp_c" in s["pi"] and "throttled" in s["pi"]
    assert s["thread_ids"][str(loop._thread.native_id)] == "tracking"  # the kernel's id of each thread, named
    code, headers, body = get(server.url + "/view.jpg")
    assert code == 200 and headers["Content-Type"] == "image/jpeg"
    image = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (486, 648, 3)
    b, g, r = (image[..., i].astype(int) for i in range(3))
    assert np.count_nonzero((g - r > 80) & (g - b > 80)) > 50  # the green labels of tracked limbs


PROM_LINE = re.compile(r'^(?P<name>[a-zA-Z_:][a-zA-Z0-9_:]*)(\{(?P<labels>[a-zA-Z_][a-zA-Z0-9_]*="(\\.|[^"\\])*"'
                       r'(,[a-zA-Z_][a-zA-Z0-9_]*="(\\.|[^"\\])*")*)\})? (?P<value>[-+]?(\d+(\.\d*)?([eE][-+]?\d+)?|Inf|NaN))$')


def test_metrics_are_prometheus_text_with_the_status_numbers(live):
    loop, server = live
    code, headers, body = get(server.url + "/metrics")
    assert code == 200 and headers["Content-Type"].startswith("text/plain; version=0.0.4")
    text = body.decode()
    assert text.endswith("\n")
    typed, samples = {}, {}
    for line in text.splitlines():
        if line.startswith("# TYPE "):
            _, _, name, kind = line.split(" ")
            assert name not in typed, f"{name} declared twice"
            typed[name] = kind
        elif not line.startswith("# HELP "):
            m = PROM_LINE.match(line)
            assert m, f"not Prometheus text: {line!r}"
            assert m["name"] in typed, f"{m['name']} sampled before its TYPE"
            samples[(m["name"], m["labels"])] = float(m["value"])
    assert samples[("movitd_up", None)] == 1.0
    assert samples[("movitd_fps_configured", None)] == FPS
    for limb in LIMBS:
        assert 0.0 <= samples[("movitd_limb_tracked_ratio", f'limb="{limb}"')] <= 1.0
    assert samples[("movitd_processing_seconds", 'quantile="0.95"')] > 0
    assert any(name == "movitd_sink_sent_total" and value > 0 for (name, _), value in samples.items())
    assert typed["movitd_frames_total"] == "counter"


def test_the_status_page_has_the_numbers_and_the_view(live):
    loop, server = live
    code, headers, body = get(server.url + "/")
    assert code == 200 and headers["Content-Type"].startswith("text/html")
    page = body.decode()
    assert 'src="/view.jpg"' in page and "left_wrist" in page and f"of {FPS}" in page


def test_malformed_requests_are_refused_and_the_server_goes_on(live):
    loop, server = live
    port = server.port

    def status_of(data: bytes) -> int:
        answer = raw(port, data)
        return int(answer.split(b" ", 2)[1]) if answer else 0

    assert status_of(b"garbage\r\n\r\n") == 400
    assert status_of(b"GET /status\r\n\r\n") == 400  # no version
    assert status_of(b"GET  /status HTTP/1.1\r\n\r\n") == 400
    assert status_of(b"GET status HTTP/1.1\r\n\r\n") == 400
    assert status_of(b"GET /status HTTP/2.0\r\n\r\n") == 505
    assert status_of(b"POST /status HTTP/1.1\r\nContent-Length: 5\r\n\r\nhello") == 405  # read-only
    assert status_of(b"DELETE / HTTP/1.1\r\n\r\n") == 405
    assert status_of(b"GET /nothing HTTP/1.1\r\n\r\n") == 404
    assert status_of(b"GET /healthz HTTP/1.1\r\nX: " + b"a" * 20000 + b"\r\n\r\n") == 431
    assert status_of(b"GET /\xff\xfe HTTP/1.1\r\n\r\n") == 404
    assert status_of(b"\x00\x01\x02\r\n\r\n") == 400
    assert status_of(b"GET /healthz HTTP/1.1\r\n") == 408  # never finishes its head
    head = raw(port, b"HEAD /status HTTP/1.1\r\nHost: x\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 200") and head.endswith(b"\r\n\r\n")  # HEAD: no body
    assert get(server.url + "/healthz")[0] == 200
    assert server.counters["bad_requests"] >= 9


def test_clients_that_never_send_or_never_read_are_dropped_without_holding_anyone_up(live):
    loop, server = live
    silent = [socket.create_connection(("127.0.0.1", server.port)) for _ in range(10)]
    stuck = []
    for _ in range(10):  # ask for the view again and again, never read a byte
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
        s.connect(("127.0.0.1", server.port))
        s.sendall(b"GET /view.jpg HTTP/1.1\r\n\r\n")
        stuck.append(s)
    try:
        t0 = time.monotonic()
        assert get(server.url + "/status", timeout=5)[0] == 200
        assert time.monotonic() - t0 < 2.0  # not queued behind anybody
        deadline = time.monotonic() + 10
        while len(server._conns) > 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(server._conns) == 0, "silent and stuck clients are closed at their deadlines"
    finally:
        for s in silent + stuck:
            s.close()
    assert get(server.url + "/healthz")[0] == 200


# The clients stand for 50 browsers on other machines (bench/http_clients.py): they run in their
# own process, niced so that on a 2-core test machine their own CPU does not count against the
# tracking loop, and ask in rounds, all 50 at once, every 100 ms; a pest thread meanwhile sends
# malformed requests and keeps connections that never read.
CLIENTS = REPO / "bench" / "http_clients.py"


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def test_fifty_concurrent_clients_and_pests_leave_the_tracking_rate_within_five_percent(live):
    loop, server = live
    attempts = []
    # other work on a shared machine moves the rate between two windows by itself: a stalling
    # server fails every attempt, a neighbour's burst of load only one
    for _ in range(3):
        baseline = loop.rate(5.0)  # 5 s windows: one frame more or less is 1.3 % at 15 fps
        clients = subprocess.Popen([sys.executable, str(CLIENTS), server.url, "6.0", "50", "--pests", "--nice", "10"],
                                   stdout=subprocess.PIPE, text=True)
        served = server.counters["requests"]
        assert wait_for(lambda: server.counters["requests"] >= served + 50, 10), "the 50 are not connecting"
        loaded = loop.rate(5.0)
        out, _ = clients.communicate(timeout=60)
        result = json.loads(out)
        total = sum(result["codes"].values())
        assert result["codes"].get("200", 0) == total, (result["codes"], server.counters)  # all 50 were served
        assert total >= 50 * 10, f"only {total} requests in 6 s"  # at least 10 rounds of 50 at once
        attempts.append(f"{baseline:.2f} fps alone, {loaded:.2f} fps with 50 clients ({total} requests in 6 s; "
                        "ms p50/p95/max " + ", ".join(f"{p} {percentile(v, 50):.0f}/{percentile(v, 95):.0f}/"
                                                       f"{max(v):.0f}" for p, v in result["ms"].items()) + ")")
        if loaded >= 0.95 * baseline:
            break
    print("\ntracking " + "; then ".join(attempts))
    assert loaded >= 0.95 * baseline, "tracking slowed by more than 5 %: " + "; ".join(attempts)


def test_a_flood_of_requests_gets_no_more_than_the_servers_cpu_share():
    cfg = live_config()
    board = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode))
    server = HealthServer(cfg.health, board, cpu_share=0.02)
    server.start()
    try:
        t0 = time.monotonic()
        codes = []
        while server.counters["throttled_s"] == 0 and time.monotonic() - t0 < 30:  # the 50 ms burst used up
            codes.append(get(server.url + "/metrics")[0])
        codes += [get(server.url + "/metrics")[0] for _ in range(100)]  # and on, held back
    finally:
        server.stop()  # joins the server thread: its last accounting is done
    wall = time.monotonic() - t0
    cpu_s, held_s = server.counters["cpu_s"], server.counters["throttled_s"]
    assert set(codes) == {200}
    print(f"\n{len(codes)} requests in {wall:.1f} s: server CPU {cpu_s:.3f} s, held back {held_s:.2f} s")
    assert held_s > 0
    assert cpu_s <= 0.05 + 0.02 * wall + 0.02  # the bucket's 50 ms, then 2 % of the wall time


def test_one_request_at_a_time_answers_fast_while_tracking(live):
    loop, server = live
    times = {}
    for path in ("/healthz", "/status", "/metrics"):
        ms = []
        for _ in range(20):
            t0 = time.perf_counter()
            assert get(server.url + path)[0] == 200
            ms.append((time.perf_counter() - t0) * 1e3)
        times[path] = ms
    print("\n" + ", ".join(f"{p} p50 {percentile(v, 50):.1f} ms max {max(v):.1f} ms" for p, v in times.items()))
    assert all(percentile(v, 50) < 500 for v in times.values())  # generous: a loaded CI machine must pass


# --- authentication, binding, set-up mistakes ----------------------------------------------------

def test_a_token_file_requires_the_bearer_token_on_every_route(tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text("s3cret-token\n")
    cfg = live_config(token_file=token_file)
    board = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode))
    server = HealthServer(cfg.health, board)
    server.start()
    try:
        for path in ("/healthz", "/status", "/metrics", "/", "/view.jpg"):
            code, headers, _ = get(server.url + path)
            assert code == 401 and headers["WWW-Authenticate"].startswith("Bearer")
        assert get(server.url + "/status", {"Authorization": "Bearer wrong"})[0] == 401
        assert get(server.url + "/status", {"Authorization": "Bearer s3cret-token"})[0] == 200
        assert get(server.url + "/status?token=s3cret-token")[0] == 200  # the page in a browser
        code, _, page = get(server.url + "/?token=s3cret-token")
        assert code == 200 and b'src="/view.jpg?token=s3cret-token"' in page
        assert get(server.url + "/healthz", {"Authorization": "Bearer s3cret-token"})[0] == 503  # no frames
    finally:
        server.stop()


def test_set_up_mistakes_are_said_plainly(tmp_path):
    cfg = live_config()
    board = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode))
    first = HealthServer(cfg.health, board)
    first.start()
    try:
        busy = dataclasses.replace(cfg.health, port=first.port)
        with pytest.raises(HealthServerError, match=rf"health: cannot listen on 127.0.0.1:{first.port}: Address already in use"):
            HealthServer(busy, board).start()
    finally:
        first.stop()
    empty = tmp_path / "empty"
    empty.write_text("\n")
    with pytest.raises(HealthServerError, match="must hold one token"):
        HealthServer(dataclasses.replace(cfg.health, token_file=empty), board).start()
    with pytest.raises(HealthServerError, match="cannot read"):
        HealthServer(dataclasses.replace(cfg.health, token_file=tmp_path / "absent"), board).start()


def test_binding_beyond_localhost_is_said_in_the_log(caplog, tmp_path):
    cfg = live_config(bind="0.0.0.0")
    board = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode))
    server = HealthServer(cfg.health, board)
    with caplog.at_level("INFO", logger="movitd.health.server"):
        server.start()
    server.stop()
    assert "reachable from the network; set health.token_file to require a token" in caplog.text
    done = run_status("--config", str(write_config(tmp_path, "health: {enabled: false}")))
    assert done.returncode == 2 and "health.enabled: false: the daemon serves no status" in done.stderr


def test_a_disabled_endpoint_does_not_listen(caplog):
    cfg = live_config(enabled=False)
    server = HealthServer(cfg.health, StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode)))
    with caplog.at_level("INFO", logger="movitd.health.server"):
        server.start()
    server.stop()
    assert server.address is None and "health endpoint off (health.enabled: false)" in caplog.text


def test_a_failing_route_is_answered_503_and_logged_and_the_rest_go_on(caplog):
    cfg = live_config()
    board = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode))

    def broken(stats=None):
        raise RuntimeError("a bug")

    board.summary = broken
    server = HealthServer(cfg.health, board)
    server.start()
    try:
        code, _, body = get(server.url + "/status")
        assert (code, body) == (503, b"internal error (logged)\n")
        assert get(server.url + "/healthz")[0] == 503  # answered: no frames yet
        assert "RuntimeError: a bug" in caplog.text
    finally:
        server.stop()


def write_config(tmp_path: Path, health: str) -> Path:
    path = tmp_path / "movitd.yaml"
    path.write_text(LIVE_CONFIG.replace("health: {port: 8080}", health))
    return path


@pytest.mark.parametrize("health, message", [
    ("{bind: robot.local}", "live.yaml:11: health.bind: must be an IP address"),
    ("{port: 0}", "live.yaml:11: health.port: must be a port number 1..65535, got 0"),
    ("{prot: 8080}", "live.yaml:11: health.prot: unknown key (did you mean 'port'?)"),
    ("{enabled: yes please}", "live.yaml:11: health.enabled: must be true or false"),
])
def test_the_health_section_is_validated_like_the_rest(health, message):
    text = LIVE_CONFIG.replace("health: {port: 8080}", f"health: {health}")
    with pytest.raises(config.ConfigError) as e:
        config.parse(text, "live.yaml")
    assert str(e.value).startswith(message)


def test_health_is_on_by_default_on_localhost_and_in_the_demo_config():
    default = config.parse("markers: {reference: {id: 0, size_mm: 60}}").health
    assert (default.enabled, default.bind, default.port, default.token_file) == (True, "127.0.0.1", 8080, None)
    demo = config.load(REPO / "config" / "demo.yaml").health
    assert demo.enabled and demo.bind == "127.0.0.1"


# --- the Pi's sensors -----------------------------------------------------------------------------

def test_pi_temperature_and_throttling_come_from_sysfs_or_vcgencmd(tmp_path):
    thermal = tmp_path / "temp"
    thermal.write_text("61234\n")
    sysfs = tmp_path / "get_throttled"
    sysfs.write_text("50005\n")
    assert PiSensors(thermal, sysfs).read() == {"cpu_temp_c": 61.2, "throttled": decode_throttled(0x50005)}
    flags = decode_throttled(0x50005)
    assert flags["under_voltage"] and flags["throttled"] and flags["under_voltage_occurred"]
    assert not flags["arm_freq_capped"] and flags["raw"] == "0x50005"
    vcgencmd = tmp_path / "vcgencmd"
    vcgencmd.write_text("#!/bin/sh\n[ \"$1\" = get_throttled ] && echo throttled=0x80008\n")
    vcgencmd.chmod(0o755)
    read = PiSensors(thermal, tmp_path / "absent", vcgencmd=str(vcgencmd)).read()
    assert read["throttled"]["soft_temp_limit"] and read["throttled"]["soft_temp_limit_occurred"]
    assert PiSensors(tmp_path / "absent", tmp_path / "absent", vcgencmd=None).read() == \
        {"cpu_temp_c": None, "throttled": None}


# --- the overlay with what the tracker found ------------------------------------------------------

def test_the_overlay_draws_marker_outlines_and_the_reference_axes():
    cfg = live_config()
    cal = calib.for_camera(None, cfg.camera.mode)
    markers = marker_set(cfg.markers)
    tracker = Tracker(markers, cfg.markers.dictionary, cal)
    camera = make_camera(cfg, cal, plan_exposure(cfg, markers).exposure_us)
    camera.open()
    f = camera.read()
    camera.close()
    detections = tracker.detector.detect(f.image)
    assert len(detections) >= 5
    # the reference's camera-frame pose, straight from OpenCV (IPPE on the 60 mm square)
    (ref_det,) = [d for d in detections if d.id == 0]
    h = 30.0
    square = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    ok, rvec, tvec = cv2.solvePnP(square, ref_det.ideal, cal.camera_matrix, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    assert ok
    pose = types.SimpleNamespace(R=cv2.Rodrigues(rvec)[0], t=tvec.ravel())
    rec = tracker.process(f)
    plain = Overlay(cfg, cal).draw(LiveFrame(f.image, rec, 1, 0.0))
    drawn = Overlay(cfg, cal).draw(LiveFrame(f.image, rec, 1, 0.0, detections, pose))
    changed = np.any(plain != drawn, axis=2)
    assert changed.sum() > 1000
    b, g, r = (drawn[..., i].astype(int) for i in range(3))
    assert np.count_nonzero((r > 200) & (g < 60) & (b < 60)) > 30  # the reference's red x axis
    # the reference axes start at the reference marker's centre
    cx, cy = np.round(ref_det.image.mean(axis=0)).astype(int)
    assert changed[cy - 3:cy + 4, cx - 3:cx + 4].any()


# --- `movitd status` ------------------------------------------------------------------------------

def run_status(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "movitd", "status", *args], capture_output=True, text=True,
                          timeout=60, env=env, cwd=REPO)


def test_movitd_status_prints_the_summary_for_ssh(live):
    loop, server = live
    done = run_status("--url", server.url)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert out.startswith("movitd ") and ", healthy (up " in out.splitlines()[0]
    assert f"of {FPS:g} fps" in out and "648x486" in out and "reference  seen" in out
    assert all(limb in out for limb in LIMBS) and "output     udp 127.0.0.1:9 json" in out
    as_json = run_status("--url", server.url, "--json")
    assert json.loads(as_json.stdout)["camera"]["mode"] == [648, 486]


def test_movitd_status_exit_codes_without_an_answer_and_when_unhealthy(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nobody listens there once closed
    done = run_status("--url", f"http://127.0.0.1:{port}", "--timeout", "2")
    assert done.returncode == 3 and "no answer from" in done.stderr
    cfg = live_config()
    server = HealthServer(cfg.health, StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode)))
    server.start()
    try:
        yaml_file = write_config(tmp_path, f"health: {{port: {server.port}}}")
        done = run_status("--config", str(yaml_file))  # the address from the config's health section
        assert done.returncode == 1 and "NOT HEALTHY: no frame yet" in done.stdout
    finally:
        server.stop()


def test_status_metrics_render_without_frames():
    cfg = live_config()
    board = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode))
    s = board.summary()
    assert s["state"] == "starting" and s["processing_ms"]["p50"] is None
    s["pi"] = {"cpu_temp_c": None, "throttled": None}
    text = metrics.render(s)
    assert "movitd_up 0.0" in text and "movitd_processing_seconds" not in text
