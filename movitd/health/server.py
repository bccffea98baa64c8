"""The health/status HTTP server: one thread, one `selectors` loop, every socket non-blocking.

Why not http.server: its ThreadingHTTPServer starts a thread per connection with no bound, and
its handlers block on a slow client. A Pi 3 has four cores and ~900 MB; the tracking loop needs
them. Here a single thread serves everything: at most `max_clients` connections are open (more
wait in the kernel's listen backlog until one closes), a request head larger than MAX_HEAD_BYTES is refused, a
client gets `request_timeout_s` to send its request and `write_timeout_s` to take the answer,
and every answer closes the connection. A client that connects and never sends, or never reads,
costs one socket and its pending bytes until its deadline, and never blocks anyone else.
The tracking loop shares the interpreter with this thread, and every moment this thread runs
Python is a moment the loop may wait for the GIL when it comes back from an OpenCV call. So the
work per request is kept small (the status document is built at most every STATUS_MAX_AGE_S and
its JSON, Prometheus and HTML forms are cached with it), and the thread keeps to a CPU budget
(`cpu_share` of one core, by its own CPU clock): a flood of requests waits in the kernel's
backlog, which slows the answers, not the tracking.
No third-party dependency: the stdlib is on every Pi already, and these are four GET routes.

Read-only: GET and HEAD only; nothing a request carries changes the daemon's state.
"""

from __future__ import annotations

import collections
import email.utils
import hmac
import ipaddress
import json
import logging
import selectors
import socket
import threading
import time
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ..config import HealthConfig
from ..status import StatusBoard
from . import metrics, page
from .pi import PiSensors
from .view import LiveView

log = logging.getLogger(__name__)

MAX_HEAD_BYTES = 8192
STATUS_MAX_AGE_S = 0.2  # /status, /metrics and / show numbers at most this old
REASONS = {200: "OK", 400: "Bad Request", 401: "Unauthorized", 404: "Not Found", 405: "Method Not Allowed",
           408: "Request Timeout", 414: "URI Too Long", 431: "Request Header Fields Too Large",
           503: "Service Unavailable", 505: "HTTP Version Not Supported"}


class HealthServerError(RuntimeError):
    """The endpoint cannot start (port in use, token file unreadable): a set-up mistake, said plainly."""


def read_token(path: Path) -> str:
    try:
        token = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as e:
        raise HealthServerError(f"health.token_file: cannot read {path}: {getattr(e, 'strerror', None) or e}") from None
    if not token or any(c.isspace() for c in token):
        raise HealthServerError(f"health.token_file: {path} must hold one token (no spaces), got "
                                f"{'an empty file' if not token else 'several words'}")
    return token


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class _Conn:
    sock: socket.socket
    peer: Any
    deadline: float
    inbuf: bytearray = field(default_factory=bytearray)
    out: memoryview | None = None  # the answer, while it is being written
    draining: bool = False  # answer written, reading until the client closes (or the deadline)


@dataclass
class Response:
    status: int
    body: bytes
    content_type: str = "text/plain; charset=utf-8"
    headers: tuple[tuple[str, str], ...] = ()


def _text(status: int, text: str, headers: tuple[tuple[str, str], ...] = ()) -> Response:
    return Response(status, (text.rstrip("\n") + "\n").encode(), headers=headers)


class _CpuBudget:
    """A token bucket of CPU seconds for one thread: refilled at `share` per wall second, up to 50 ms.

    What the bucket guards is the interpreter lock, so CPU time spent inside OpenCV with the lock
    released (the live view's drawing and JPEG encoding, on another core of the Pi) is given back
    as `exempt_s`."""

    def __init__(self, share: float, burst_s: float = 0.05):
        self.share, self.burst_s = share, burst_s
        self.tokens = burst_s
        self._wall = time.monotonic()
        self._cpu = self.cpu_start = time.thread_time()

    def pause_s(self, exempt_s: float = 0.0) -> float:
        """Account the CPU used since the last call (less `exempt_s`); how long to sleep to get back within budget."""
        wall, cpu = time.monotonic(), time.thread_time()
        used = max(0.0, cpu - self._cpu - exempt_s)
        self.tokens = min(self.burst_s, self.tokens + (wall - self._wall) * self.share - used)
        self._wall, self._cpu = wall, cpu
        return 0.0 if self.tokens >= 0 else -self.tokens / self.share


def thread_names() -> dict[str, int]:
    """The process's Python threads by name, e.g. whether the acquisition's sweep (movitd-acquire) runs now:
    some threads come and go by design, and a count from /proc cannot tell them from a leak."""
    names = collections.Counter(t.name for t in threading.enumerate())
    return dict(sorted(names.items()))


def thread_ids() -> dict[str, str]:
    """The kernel's id of each Python thread (`top -H`, /proc/PID/task/ID) -> its name: Python 3.11 leaves
    every thread's /proc name "python3", so this is how a look at one thread's CPU time finds the thread."""
    return {str(t.native_id): t.name for t in threading.enumerate() if t.native_id is not None}


class HealthServer:
    def __init__(self, cfg: HealthConfig, board: StatusBoard, streamer: Any | None = None, *,
                 max_clients: int = 64, request_timeout_s: float = 5.0, write_timeout_s: float = 10.0,
                 pi: PiSensors | None = None, view_fps: float = 4.0, cpu_share: float = 0.05):
        self.cfg = cfg
        self.board = board
        self.streamer = streamer  # anything with stats() -> {"sinks": {...}, ...}; optional
        self.max_clients = max_clients
        self.request_timeout_s = request_timeout_s
        self.write_timeout_s = write_timeout_s
        self.pi = pi if pi is not None else PiSensors()
        self.view = LiveView(board, max_fps=view_fps)
        self.cpu_share = cpu_share
        self._doc: dict | None = None
        self._doc_t = -1e9
        self._bodies: dict[str, bytes] = {}  # the cached document's renderings
        self.answer_ms: collections.deque[float] = collections.deque(maxlen=512)  # request read -> answer sent
        self._date: tuple[int, str] = (0, "")  # the Date header, formatted once a second
        self.token: str | None = None
        self.counters = {"requests": 0, "bad_requests": 0, "unauthorized": 0,
                         "timeouts": 0, "errors": 0, "throttled_s": 0.0, "cpu_s": 0.0}
        self._sel: selectors.DefaultSelector | None = None
        self._listener: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._conns: dict[int, _Conn] = {}
        self._stop = False
        self._accepting = False
        self._thread: threading.Thread | None = None
        self.address: tuple[str, int] | None = None

    # --- lifecycle ---

    def start(self) -> None:
        """Listen and serve in a daemon thread; raises HealthServerError if that cannot be done.

        With `health.enabled: false` it only says so: the caller need not check."""
        cfg = self.cfg
        if not cfg.enabled:
            log.info("health endpoint off (health.enabled: false)")
            return
        if cfg.token_file is not None:
            self.token = read_token(cfg.token_file)
        host = "127.0.0.1" if cfg.bind == "localhost" else cfg.bind
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, cfg.port))
            sock.listen(128)
            sock.setblocking(False)
        except OSError as e:
            sock.close()
            raise HealthServerError(f"health: cannot listen on {host}:{cfg.port}: {e.strerror or e}") from None
        self._listener = sock
        self.address = sock.getsockname()[:2]
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(sock, selectors.EVENT_READ, "listen")
        self._accepting = True
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._stop = False
        if not is_loopback(host):
            log.warning("health endpoint on %s:%d is reachable from the network%s", host, self.port,
                        " (bearer token required)" if self.token else "; set health.token_file to require a token")
        else:
            log.info("health endpoint on http://%s:%d/", host, self.port)
        self._thread = threading.Thread(target=self._run, name="movitd-health", daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def attach(self, board: StatusBoard, streamer: Any | None = None) -> None:
        """Serve another session's board from now on, on the same socket (a reload keeps the port open).

        The token file is read again: the same path may hold a new token (Setup.of has checked it)."""
        if self.cfg.token_file is not None:
            self.token = read_token(self.cfg.token_file)
        view = LiveView(board, max_fps=1.0 / self.view.min_period_s, clock=self.view.clock)
        view.render_cpu_s = self.view.render_cpu_s  # the CPU budget counts on from it
        self.board, self.streamer, self.view = board, streamer, view
        self._doc, self._bodies = None, {}

    @property
    def port(self) -> int:
        return self.address[1] if self.address else self.cfg.port

    @property
    def url(self) -> str:
        host = self.address[0] if self.address else self.cfg.bind
        return f"http://{f'[{host}]' if ':' in host else host}:{self.port}"

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop = True
        if self._wake_w is not None:
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    # --- the loop ---

    def _run(self) -> None:
        sel = self._sel
        assert sel is not None
        budget = _CpuBudget(self.cpu_share)
        view_cpu = self.view.render_cpu_s
        try:
            while not self._stop:
                rendered = self.view.render_cpu_s
                pause = budget.pause_s(rendered - view_cpu)
                view_cpu = rendered
                self.counters["cpu_s"] = time.thread_time() - budget.cpu_start
                if pause > 0:  # over budget: let the backlog wait, not the tracking loop
                    self.counters["throttled_s"] += pause
                    time.sleep(pause)
                self._gate()
                now = time.monotonic()
                timeout = min((c.deadline for c in self._conns.values()), default=now + 1.0) - now
                for key, events in sel.select(max(0.0, min(timeout, 1.0))):
                    if key.data == "listen":
                        self._accept()
                    elif key.data == "wake":
                        continue
                    else:
                        conn = self._conns.get(key.fd)
                        if conn is not None:
                            self._service(conn, events)
                self._expire(time.monotonic())
        except Exception:  # the endpoint must never take the daemon down; say why it went quiet
            log.exception("health endpoint stopped on an unexpected error")
        finally:
            for conn in list(self._conns.values()):
                self._close(conn)
            for s in (self._listener, self._wake_r, self._wake_w):
                if s is not None:
                    try:
                        sel.unregister(s)
                    except (KeyError, ValueError):
                        pass
                    s.close()
            sel.close()

    def _gate(self) -> None:
        """Listen for new connections only while there is room for them."""
        assert self._listener is not None and self._sel is not None
        room = len(self._conns) < self.max_clients
        if room and not self._accepting:
            self._sel.register(self._listener, selectors.EVENT_READ, "listen")
        elif not room and self._accepting:
            self._sel.unregister(self._listener)
        self._accepting = room

    def _accept(self) -> None:
        assert self._listener is not None and self._sel is not None
        while len(self._conns) < self.max_clients:
            try:
                sock, peer = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:  # EMFILE and friends: keep serving those we have
                self.counters["errors"] += 1
                log.warning("health endpoint: accept failed: %s", e)
                return
            sock.setblocking(False)
            conn = _Conn(sock, peer, time.monotonic() + self.request_timeout_s)
            self._conns[sock.fileno()] = conn
            self._sel.register(sock, selectors.EVENT_READ, "conn")

    def _service(self, conn: _Conn, events: int) -> None:
        try:
            if events & selectors.EVENT_READ:
                data = conn.sock.recv(4096)
                if not data:
                    self._close(conn)
                    return
                if conn.draining:
                    return
                if conn.out is None:
                    conn.inbuf += data
                    end = conn.inbuf.find(b"\r\n\r\n")
                    if end < 0 and len(conn.inbuf) > MAX_HEAD_BYTES:
                        self.counters["bad_requests"] += 1
                        self._answer(conn, _text(431, "request head too large"), head_only=False)
                    elif end >= 0:
                        t0 = time.perf_counter()
                        self._answer(conn, *self._handle(bytes(conn.inbuf[:end])))
                        self.answer_ms.append((time.perf_counter() - t0) * 1e3)
            if events & selectors.EVENT_WRITE and conn.out is not None:
                self._write(conn)
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:  # reset by the peer, and the like: that client is gone
            self._close(conn)
        except Exception:  # a bug met by one request: drop that client, serve the others
            self.counters["errors"] += 1
            log.exception("health endpoint: request from %s failed", conn.peer)
            self._close(conn)

    def _answer(self, conn: _Conn, response: Response, head_only: bool) -> None:
        conn.out = memoryview(self._encode(response, head_only))
        conn.deadline = time.monotonic() + self.write_timeout_s
        assert self._sel is not None
        self._sel.modify(conn.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, "conn")
        self._write(conn)

    def _write(self, conn: _Conn) -> None:
        assert conn.out is not None and self._sel is not None
        n = conn.sock.send(conn.out)
        conn.out = conn.out[n:]
        if len(conn.out) == 0:
            # all sent: half-close and wait for the client's close, so that unread request bytes
            # (a body we ignore) do not turn our close into a reset that loses the answer
            conn.out = None
            conn.draining = True
            conn.deadline = min(conn.deadline, time.monotonic() + 1.0)
            try:
                conn.sock.shutdown(socket.SHUT_WR)
            except OSError:
                self._close(conn)
                return
            self._sel.modify(conn.sock, selectors.EVENT_READ, "conn")
            conn.out = None

    def _expire(self, now: float) -> None:
        for conn in [c for c in self._conns.values() if c.deadline <= now]:
            if not conn.draining and conn.out is None:
                self.counters["timeouts"] += 1
                try:  # a client that sent nothing (complete) in time: tell it, if it listens
                    conn.sock.send(self._encode(_text(408, "request timeout"), head_only=False))
                except OSError:
                    pass
            elif not conn.draining:
                self.counters["timeouts"] += 1  # never took its answer
            self._close(conn)

    def _close(self, conn: _Conn) -> None:
        self._conns.pop(conn.sock.fileno(), None)
        if self._sel is not None:
            try:
                self._sel.unregister(conn.sock)
            except (KeyError, ValueError):
                pass
        conn.sock.close()

    def _http_date(self) -> str:
        now = int(time.time())
        if now != self._date[0]:
            self._date = (now, email.utils.formatdate(now, usegmt=True))
        return self._date[1]

    def _encode(self, r: Response, head_only: bool) -> bytes:
        head = [f"HTTP/1.1 {r.status} {REASONS.get(r.status, '')}", f"Date: {self._http_date()}",
                "Server: movitd", f"Content-Type: {r.content_type}", f"Content-Length: {len(r.body)}",
                "Cache-Control: no-store", "X-Content-Type-Options: nosniff", "Connection: close",
                *(f"{k}: {v}" for k, v in r.headers)]
        return ("\r\n".join(head) + "\r\n\r\n").encode("latin-1") + (b"" if head_only else r.body)

    # --- requests ---

    def _handle(self, head: bytes) -> tuple[Response, bool]:
        """(response, head_only) for one request head (without the blank line)."""
        self.counters["requests"] += 1
        line, _, rest = head.partition(b"\r\n")
        parts = line.split(b" ")
        if len(parts) != 3 or not parts[1] or not parts[2].startswith(b"HTTP/"):
            self.counters["bad_requests"] += 1
            return _text(400, "malformed request line"), False
        method, target, version = (p.decode("latin-1") for p in parts)
        if not version.startswith("HTTP/1."):
            self.counters["bad_requests"] += 1
            return _text(505, "HTTP/1.x only"), False
        if method not in ("GET", "HEAD"):
            self.counters["bad_requests"] += 1
            return _text(405, "read-only: GET or HEAD", (("Allow", "GET, HEAD"),)), False
        head_only = method == "HEAD"
        if not target.startswith("/"):
            self.counters["bad_requests"] += 1
            return _text(400, "the target must be a path"), head_only
        authorization = None
        for header in rest.split(b"\r\n") if rest else ():
            name, colon, value = header.partition(b":")
            if not colon or not name or name != name.strip():  # no colon, or obsolete line folding
                self.counters["bad_requests"] += 1
                return _text(400, "malformed header line"), head_only
            if name.lower() == b"authorization":
                authorization = value.strip().decode("latin-1")
        url = urllib.parse.urlsplit(target)
        query = urllib.parse.parse_qs(url.query)
        if self.token is not None and not self._authorized(authorization, query.get("token")):
            self.counters["unauthorized"] += 1
            return _text(401, "a bearer token is required", (("WWW-Authenticate", 'Bearer realm="movitd"'),)), head_only
        try:
            return self._route(url.path, query), head_only
        except Exception:
            self.counters["errors"] += 1
            log.exception("health endpoint: %s failed", url.path)
            return _text(503, "internal error (logged)"), head_only

    def _authorized(self, header: str | None, query_token: list[str] | None) -> bool:
        assert self.token is not None
        offered = None
        if header and header.startswith("Bearer "):
            offered = header[len("Bearer "):].strip()
        elif query_token:
            offered = query_token[0]  # the set-up page in a browser, which cannot add a header to <img>
        return offered is not None and hmac.compare_digest(offered.encode(), self.token.encode())

    def status(self) -> dict:
        """The /status document."""
        stats = None
        if self.streamer is not None:
            try:
                stats = self.streamer.stats()
            except Exception as e:
                stats = {"stats_error": repr(e)}
        doc = self.board.summary(stats)
        doc["pi"] = self.pi.read()
        doc["threads"] = thread_names()
        doc["thread_ids"] = thread_ids()
        doc["http"] = {**self.counters, "throttled_s": round(self.counters["throttled_s"], 3),
                       "cpu_s": round(self.counters["cpu_s"], 3), **self.answer_quantiles(),
                       "clients": len(self._conns), "view_renders": self.view.renders,
                       "view_render_ms_last": None if self.view.render_ms_last is None
                       else round(self.view.render_ms_last, 2)}
        return doc

    def answer_quantiles(self) -> dict:
        """The server's own time per answer (head read -> answer handed to the kernel), last 512."""
        ms = sorted(self.answer_ms)
        if not ms:
            return {"answer_ms_p50": None, "answer_ms_p95": None, "answer_ms_max": None}
        return {"answer_ms_p50": round(ms[len(ms) // 2], 3), "answer_ms_p95": round(ms[int(len(ms) * 0.95)], 3),
                "answer_ms_max": round(ms[-1], 3)}

    def _rendered(self, key: str, render: Callable[[dict], str]) -> bytes:
        """One rendering of the status document, built at most every STATUS_MAX_AGE_S."""
        now = time.monotonic()
        if self._doc is None or now - self._doc_t >= STATUS_MAX_AGE_S:
            self._doc, self._doc_t = self.status(), now
            self._bodies.clear()
        body = self._bodies.get(key)
        if body is None:
            body = self._bodies[key] = render(self._doc).encode()
        return body

    def _route(self, path: str, query: dict[str, list[str]]) -> Response:
        if path == "/healthz":
            ok, reason = self.board.health()
            return _text(200 if ok else 503, reason if ok else f"unhealthy: {reason}")
        if path == "/status":
            return Response(200, self._rendered("json", lambda d: json.dumps(d, indent=1)), "application/json")
        if path == "/metrics":
            return Response(200, self._rendered("metrics", metrics.render), metrics.CONTENT_TYPE)
        if path in ("/", "/index.html"):
            token = query.get("token", [None])[0] if self.token is not None else None  # authorized already
            return Response(200, self._rendered(f"page {token}", lambda d: page.render(d, token)),
                            "text/html; charset=utf-8")
        if path == "/view.jpg":
            jpeg = self.view.jpeg()
            if jpeg is None:
                return _text(503, "no frame yet")
            return Response(200, jpeg, "image/jpeg")
        return _text(404, "not found; try /, /status, /metrics or /healthz")
