"""What the health server says, word for word, and what it counts, once each: its set-up errors and
warnings, the headers of every answer, the bodies of its refusals, the counters, the cached document's
age, and a server held back by its CPU share that goes on serving."""

from __future__ import annotations

import dataclasses
import json
import logging
import socket
import types

import pytest

from movitd import calibration as calib
from movitd.health import HealthServer, HealthServerError
from movitd.health import server as server_module
from movitd.health.server import MAX_HEAD_BYTES, STATUS_MAX_AGE_S, read_token
from movitd.status import StatusBoard

from test_boundaries_health import status_of
from test_health import Clock, live_config, raw


def make(cfg=None, **options) -> HealthServer:
    cfg = cfg or live_config()
    return HealthServer(cfg.health, StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode), clock=Clock()), **options)


@pytest.fixture
def server():
    s = make()
    s.start()
    yield s
    s.stop()


def parts(answer: bytes) -> tuple[list[bytes], bytes]:
    head, _, body = answer.partition(b"\r\n\r\n")
    return head.split(b"\r\n"), body


# --- set-up: errors and warnings in full ---

@pytest.mark.parametrize("text, why", [("", "an empty file"), ("a b\n", "several words")])
def test_a_bad_token_file_is_named_with_what_is_wrong(tmp_path, text, why):
    path = tmp_path / "token"
    path.write_text(text)
    with pytest.raises(HealthServerError) as e:
        read_token(path)
    assert str(e.value) == f"health.token_file: {path} must hold one token (no spaces), got {why}"


def test_a_port_in_use_is_named_with_the_systems_reason():
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    port = taken.getsockname()[1]
    try:
        with pytest.raises(HealthServerError) as e:
            cfg = live_config()
            make(dataclasses.replace(cfg, health=dataclasses.replace(cfg.health, port=port))).start()
    finally:
        taken.close()
    assert str(e.value) == f"health: cannot listen on 127.0.0.1:{port}: Address already in use"


@pytest.mark.parametrize("token, tail", [(None, "; set health.token_file to require a token"),
                                         ("s3cret", " (bearer token required)")])
def test_an_endpoint_open_to_the_network_says_so(tmp_path, caplog, token, tail):
    options = {"bind": "0.0.0.0"}
    if token:
        (tmp_path / "t").write_text(token)
        options["token_file"] = tmp_path / "t"
    s = make(live_config(**options))
    with caplog.at_level(logging.INFO, logger="movitd.health"):
        s.start()
    try:
        said = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert said == [f"health endpoint on 0.0.0.0:{s.port} is reachable from the network{tail}"]
    finally:
        s.stop()


def test_the_daemons_live_view_renders_at_most_4_times_a_second_and_the_server_takes_5_percent():
    s = make()  # as service.py makes it
    assert s.view.min_period_s == 0.25 and s.cpu_share == 0.05


# --- answers: headers, refusals' bodies ---

def test_every_answer_carries_the_same_headers(server):
    lines, _ = parts(raw(server.port, b"GET /nope HTTP/1.1\r\n\r\n"))
    assert lines[0] == b"HTTP/1.1 404 Not Found" and lines[1].startswith(b"Date: ")
    assert lines[2:] == [b"Server: movitd", b"Content-Type: text/plain; charset=utf-8", b"Content-Length: 48",
                         b"Cache-Control: no-store", b"X-Content-Type-Options: nosniff", b"Connection: close"]


def test_a_head_too_large_is_refused_with_a_body_that_says_so(server):
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(b"GET / HTTP/1.1\r\nX: " + b"a" * MAX_HEAD_BYTES)
        got = b"".join(iter(lambda: s.recv(65536), b""))
    assert status_of(got) == 431 and parts(got)[1] == b"request head too large\n"


def test_an_empty_request_head_is_malformed_at_once(server):
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(b"\r\n\r\n")
        s.settimeout(server.request_timeout_s / 2)  # not left to time out (408)
        got = b"".join(iter(lambda: s.recv(65536), b""))
    assert status_of(got) == 400 and parts(got)[1] == b"malformed request line\n"


@pytest.mark.parametrize("request_, body", [
    (b"GET /healthz\r\n\r\n", b"malformed request line\n"),
    (b"GET /healthz HTTP/2.0\r\n\r\n", b"HTTP/1.x only\n"),
    (b"PUT /healthz HTTP/1.1\r\n\r\n", b"read-only: GET or HEAD\n"),
    (b"GET healthz HTTP/1.1\r\n\r\n", b"the target must be a path\n"),
    (b"GET /healthz HTTP/1.1\r\nNoColon\r\n\r\n", b"malformed header line\n"),
])
def test_each_bad_request_is_answered_with_its_reason_and_counted_once(server, request_, body):
    got = raw(server.port, request_)
    assert parts(got)[1] == body
    assert server.counters["bad_requests"] == 1 and server.counters["requests"] == 1


def test_each_unauthorized_request_is_counted(tmp_path):
    (tmp_path / "t").write_text("s3cret")
    s = make(live_config(token_file=tmp_path / "t"))
    s.start()
    try:
        for _ in range(3):
            assert status_of(raw(s.port, b"GET /healthz HTTP/1.1\r\n\r\n")) == 401
    finally:
        s.stop()
    assert s.counters["unauthorized"] == 3


def test_the_status_document_is_indented_by_one_space(server):
    body = parts(raw(server.port, b"GET /status HTTP/1.1\r\n\r\n"))[1]
    assert body == json.dumps(json.loads(body), indent=1).encode()


def test_the_status_document_says_how_the_server_itself_does():
    s = make()
    s.answer_ms.extend([1.23456, 2.34567])
    http = s.status()["http"]
    assert http["answer_ms_p50"] == 2.346 and http["answer_ms_p95"] == 2.346 and http["answer_ms_max"] == 2.346
    s.answer_ms.clear()
    s.answer_ms.append(1.23456)
    assert s.answer_quantiles()["answer_ms_p50"] == 1.235
    assert {"clients": 0, "view_renders": 0, "view_render_ms_last": None}.items() <= http.items()


# --- the cached document: at most STATUS_MAX_AGE_S old ---

def test_the_status_document_is_built_again_once_it_is_0_2_s_old(monkeypatch):
    now = Clock()
    monkeypatch.setattr(server_module, "time", types.SimpleNamespace(monotonic=now))
    s = make()
    built = []
    real = s.status
    monkeypatch.setattr(s, "status", lambda: built.append(now.t) or real())
    t0 = now.t
    first = s._rendered("json", json.dumps)
    now.t = t0 + STATUS_MAX_AGE_S - 0.001
    assert s._rendered("json", json.dumps) is first and len(built) == 1
    now.t = t0 + STATUS_MAX_AGE_S
    s._rendered("json", json.dumps)
    assert len(built) == 2


# --- held back by its CPU share, it goes on serving ---

def test_a_server_held_back_by_its_cpu_share_counts_the_wait_and_goes_on_serving():
    s = make(cpu_share=0.01)  # 50 ms of burst, then 1 % of a core: a 1 ms overspend waits 0.1 s
    s.start()
    try:
        for _ in range(5000):
            assert status_of(raw(s.port, b"GET /status HTTP/1.1\r\n\r\n")) == 200
            if s.counters["throttled_s"] > 0:
                break
        assert s.counters["throttled_s"] > 0, "5000 requests never used 50 ms of the server's CPU"
        assert status_of(raw(s.port, b"GET /healthz HTTP/1.1\r\n\r\n")) == 503  # still there (no frame yet)
    finally:
        s.stop()


# --- a failed accept (out of file descriptors) is counted once, said, and the next client served ---

class FailingOnce:
    """The listening socket, whose next accept() fails as it does when the process is out of fds."""

    def __init__(self, sock):
        self.sock, self.failed = sock, False

    def accept(self):
        if not self.failed:
            self.failed = True
            raise OSError(24, "Too many open files")
        return self.sock.accept()

    def __getattr__(self, name):
        return getattr(self.sock, name)


def test_a_failed_accept_is_counted_once_said_and_the_client_is_served_after(caplog):
    s = make()
    with caplog.at_level(logging.WARNING, logger="movitd.health"):
        s.start()
        try:
            s._listener = FailingOnce(s._listener)
            assert status_of(raw(s.port, b"GET /healthz HTTP/1.1\r\n\r\n")) == 503
        finally:
            s.stop()
    assert s._listener.failed and s.counters["errors"] == 1
    assert [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING] == [
        "health endpoint: accept failed: [Errno 24] Too many open files"]
