"""The health server's limits, each just inside and just outside, over real sockets: the request
head's 8192 bytes, max_clients, the token (a prefix or an empty one is no token), HEAD's body."""

from __future__ import annotations

import socket
import time

import pytest

from movitd import calibration as calib
from movitd.health import HealthServer, HealthServerError
from movitd.health.server import MAX_HEAD_BYTES, is_loopback, read_token
from movitd.status import StatusBoard

from test_health import Clock, live_config, raw


@pytest.fixture
def server(request):
    options = dict(getattr(request, "param", {}))
    token = options.pop("token", None)
    cfg = live_config()
    if token is not None:
        path = request.getfixturevalue("tmp_path") / "token"
        path.write_text(token + "\n")
        cfg = live_config(token_file=path)
    s = HealthServer(cfg.health, StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode), clock=Clock()), **options)
    s.start()
    yield s
    s.stop()


def status_of(answer: bytes) -> int:
    return int(answer.split(b" ", 2)[1])


def test_the_head_limit_is_8192_bytes():
    assert MAX_HEAD_BYTES == 8192


def test_a_head_of_exactly_8192_bytes_is_read_and_one_byte_more_is_refused(server):
    start = b"GET /healthz HTTP/1.1\r\nX-Pad: "
    exact = start + b"a" * (MAX_HEAD_BYTES - len(start))
    assert len(exact) == MAX_HEAD_BYTES
    assert status_of(raw(server.port, exact + b"\r\n\r\n")) == 503  # healthz answers (no frame yet)
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(exact)  # the whole limit, no end of head yet: the server waits for more
        s.settimeout(0.3)
        with pytest.raises(socket.timeout):
            s.recv(100)
        s.settimeout(5)
        s.sendall(b"b")  # one byte over
        assert status_of(s.recv(100)) == 431
    assert server.counters["bad_requests"] == 1


@pytest.mark.parametrize("server", [{"max_clients": 2}], indirect=True)
def test_max_clients_are_served_at_once_and_the_next_waits_for_room(server):
    silent = [socket.create_connection(("127.0.0.1", server.port)) for _ in range(2)]
    try:
        third = socket.create_connection(("127.0.0.1", server.port), timeout=5)
        third.sendall(b"GET /healthz HTTP/1.1\r\n\r\n")
        third.settimeout(0.5)
        with pytest.raises(socket.timeout):  # in the kernel's backlog: two are open
            third.recv(100)
        assert server.counters["throttled_s"] == 0.0  # and the server waited without spinning on it
        silent[0].close()
        third.settimeout(5)
        assert status_of(third.recv(100)) == 503
        third.close()
    finally:
        for s in silent:
            s.close()


@pytest.mark.parametrize("server", [{"token": "s3cret-token"}], indirect=True)
@pytest.mark.parametrize("header, code", [
    ("Authorization: Bearer s3cret-token", 503), ("Authorization: Bearer  s3cret-token ", 503),
    ("Authorization: Bearer s3cret", 401), ("Authorization: Bearer ", 401), ("Authorization: Bearer s3cret-token2", 401),
    ("Authorization: bearer s3cret-token", 401), ("Authorization: s3cret-token", 401), ("X: y", 401),
])
def test_only_the_whole_token_opens(server, header, code):
    assert status_of(raw(server.port, f"GET /healthz HTTP/1.1\r\n{header}\r\n\r\n".encode())) == code


@pytest.mark.parametrize("server", [{"token": "s3cret-token"}], indirect=True)
@pytest.mark.parametrize("query, code", [("?token=s3cret-token", 503), ("?token=s3cret", 401), ("?token=", 401),
                                         ("?other=s3cret-token", 401)])
def test_a_token_in_the_query_opens_too_for_a_browser(server, query, code):
    assert status_of(raw(server.port, f"GET /healthz{query} HTTP/1.1\r\n\r\n".encode())) == code


def test_head_answers_with_the_length_of_the_body_it_leaves_out(server):
    got = raw(server.port, b"HEAD /healthz HTTP/1.1\r\n\r\n")
    got_get = raw(server.port, b"GET /healthz HTTP/1.1\r\n\r\n")
    head, _, body = got.partition(b"\r\n\r\n")
    head_get, _, body_get = got_get.partition(b"\r\n\r\n")
    assert body == b"" and body_get
    assert f"Content-Length: {len(body_get)}".encode() in head and b"Content-Length" in head_get


@pytest.mark.parametrize("line, code", [
    (b"POST /healthz HTTP/1.1", 405), (b"GET /healthz HTTP/2.0", 505), (b"GET /healthz", 400),
    (b"GET healthz HTTP/1.1", 400), (b"GET /nope HTTP/1.1", 404), (b"GET  /healthz HTTP/1.1", 400),
])
def test_requests_outside_the_read_only_routes_get_their_own_codes(server, line, code):
    got = raw(server.port, line + b"\r\n\r\n")
    assert status_of(got) == code
    if code == 405:
        assert b"Allow: GET, HEAD" in got


def test_a_header_line_without_a_colon_or_folded_is_malformed(server):
    assert status_of(raw(server.port, b"GET /healthz HTTP/1.1\r\nNoColon\r\n\r\n")) == 400
    assert status_of(raw(server.port, b"GET /healthz HTTP/1.1\r\nA: b\r\n folded: c\r\n\r\n")) == 400
    assert status_of(raw(server.port, b"GET /healthz HTTP/1.1\r\nA: b\r\n\r\n")) == 503


def test_answer_quantiles_are_taken_by_index():
    cfg = live_config()
    s = HealthServer(cfg.health, StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode)))
    assert s.answer_quantiles() == {"answer_ms_p50": None, "answer_ms_p95": None, "answer_ms_max": None}
    s.answer_ms.extend(float(v) for v in range(20, 0, -1))
    assert s.answer_quantiles() == {"answer_ms_p50": 11.0, "answer_ms_p95": 20.0, "answer_ms_max": 20.0}
    s.answer_ms.extend([21.0])
    assert s.answer_quantiles() == {"answer_ms_p50": 11.0, "answer_ms_p95": 20.0, "answer_ms_max": 21.0}


@pytest.mark.parametrize("host, loop", [("localhost", True), ("127.0.0.1", True), ("127.1.2.3", True), ("::1", True),
                                        ("0.0.0.0", False), ("192.0.2.7", False), ("::", False), ("pi.local", False)])
def test_loopback_addresses(host, loop):
    assert is_loopback(host) is loop


def test_a_token_file_holds_one_word(tmp_path):
    path = tmp_path / "t"
    path.write_text("  abc \n")
    assert read_token(path) == "abc"
    for text, why in (("", "an empty file"), ("\n \n", "an empty file"), ("a b", "several words")):
        path.write_text(text)
        with pytest.raises(HealthServerError, match=why):
            read_token(path)
    with pytest.raises(HealthServerError, match="cannot read"):
        read_token(tmp_path / "missing")


@pytest.mark.parametrize("server", [{"token": "s3cret-token"}], indirect=True)
def test_the_status_line_carries_the_reason_phrase(server):
    assert raw(server.port, b"GET /healthz HTTP/1.1\r\n\r\n").startswith(b"HTTP/1.1 401 Unauthorized\r\n")
    assert raw(server.port, b"GET /nope?token=s3cret-token HTTP/1.1\r\n\r\n").startswith(b"HTTP/1.1 404 Not Found\r\n")
    assert raw(server.port, b"GET /healthz?token=s3cret-token HTTP/1.1\r\n\r\n").startswith(
        b"HTTP/1.1 503 Service Unavailable\r\n")


def test_each_request_is_counted_once(server):
    raw(server.port, b"GET /healthz HTTP/1.1\r\n\r\n")
    raw(server.port, b"GET /nope HTTP/1.1\r\n\r\n")
    assert server.counters["requests"] == 2 and server.counters["bad_requests"] == 0


def test_the_cpu_budget_makes_the_thread_wait_for_what_it_overspent_at_its_share():
    from movitd.health.server import _CpuBudget

    budget = _CpuBudget(share=0.05, burst_s=0.0)
    end = time.thread_time() + 0.05
    while time.thread_time() < end:  # 50 ms of this thread's CPU
        pass
    # (50 ms - 5 % of the wall time) / 5 %: about a second on an idle machine, > 0.3 s unless the
    # 50 ms of CPU took over 0.7 s of wall time
    assert budget.pause_s() > 0.3


def test_an_ipv6_endpoint_url_has_brackets():
    cfg = live_config(bind="::1")
    s = HealthServer(cfg.health, StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode)))
    try:
        s.start()
    except HealthServerError:
        pytest.skip("no IPv6 loopback here")
    try:
        assert s.url == f"http://[::1]:{s.port}"
        assert status_of(raw_to(s.url, b"GET /healthz HTTP/1.1\r\n\r\n")) == 503
    finally:
        s.stop()


def raw_to(url: str, data: bytes) -> bytes:
    host, port = url[len("http://["):].split("]:")
    with socket.create_connection((host, int(port)), timeout=5) as s:
        s.sendall(data)
        return b"".join(iter(lambda: s.recv(65536), b""))


class BrokenStreamer:
    def stats(self):
        raise RuntimeError("stats broke")


def test_the_status_document_says_when_the_streamer_has_no_numbers():
    cfg = live_config()
    board = StatusBoard(cfg, calib.for_camera(None, cfg.camera.mode))
    assert HealthServer(cfg.health, board).status()["streamer"] is None
    doc = HealthServer(cfg.health, board, BrokenStreamer()).status()
    assert doc["streamer"] == {"stats_error": "RuntimeError('stats broke')"} and doc["sinks"] == {}
