"""A reload keeps the health endpoint listening: `movitd status`, a status page, a monitor never
meet a closed port while the daemon restarts its session. A changed health config (another port)
is a new endpoint; the same one is handed from session to session on its open socket."""

import signal
import socket
import threading
import time

from service_helpers import DaemonProcess, wait_for


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config_text(sessions, port, fps, token_file=None):
    token = f", token_file: {token_file}" if token_file else ""
    return ("camera: {backend: synthetic, mode: [640, 480], fps: %g, synthetic: {seed: 2}}\n"
            "markers:\n  reference: {id: 0, size_mm: 60}\n"
            "outputs:\n  - {type: file, path: %s}\n"
            "health: {enabled: true, bind: 127.0.0.1, port: %d%s}\n") % (fps, sessions, port, token)


def status_code(port, token):
    import urllib.error
    import urllib.request
    request = urllib.request.Request(f"http://127.0.0.1:{port}/healthz", headers={"Authorization": f"Bearer {token}"})
    try:
        with urllib.request.urlopen(request, timeout=5) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


class Knocker:
    """Connects to the port every 10 ms and asks /healthz: counts answers and refused connections."""

    def __init__(self, port):
        self.port, self.answered, self.refused = port, 0, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.01):
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=5) as c:
                    c.sendall(b"GET /healthz HTTP/1.1\r\nHost: t\r\n\r\n")
                    if c.recv(12).startswith(b"HTTP/1.1"):
                        self.answered += 1
            except ConnectionRefusedError:
                self.refused.append(time.monotonic())
            except OSError:
                pass

    def stop(self):
        self._stop.set()
        self._thread.join(10)


def test_the_health_port_answers_all_through_three_reloads(tmp_path):
    port = free_port()
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text(config_text(tmp_path / "sessions", port, 30))
    d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
    knock = None
    try:
        assert d.wait_for("camera open", 60), d.stderr()
        knock = Knocker(port)
        assert wait_for(lambda: knock.answered >= 5, 10), d.stderr()
        for fps in (25, 30, 25):
            cfg.write_text(config_text(tmp_path / "sessions", port, fps))  # a real change: a new session
            mark = len(d.lines)
            d.p.send_signal(signal.SIGHUP)
            assert d.wait_for("restarting the session with it", 30, after=mark), d.stderr()
            assert d.wait_for("camera open", 30, after=mark), d.stderr()
        answered = knock.answered
        assert wait_for(lambda: knock.answered >= answered + 5, 10), "the endpoint answers after the reloads"
    finally:
        if knock is not None:
            knock.stop()
        d.p.send_signal(signal.SIGTERM)
        code = d.p.wait(20)
    assert knock.refused == [], f"{len(knock.refused)} connections refused during the reloads ({knock.answered} answered)"
    assert code == 0, d.stderr()


def test_a_reload_onto_another_port_moves_the_endpoint(tmp_path):
    a, b = free_port(), free_port()
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text(config_text(tmp_path / "sessions", a, 30))
    d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
    try:
        assert d.wait_for(f"health endpoint on http://127.0.0.1:{a}/", 60), d.stderr()
        cfg.write_text(config_text(tmp_path / "sessions", b, 30))
        mark = len(d.lines)
        d.p.send_signal(signal.SIGHUP)
        assert d.wait_for(f"health endpoint on http://127.0.0.1:{b}/", 30, after=mark), d.stderr()
        with socket.create_connection(("127.0.0.1", b), timeout=5):
            pass
        try:
            socket.create_connection(("127.0.0.1", a), timeout=5).close()
            old_open = True
        except ConnectionRefusedError:
            old_open = False
        assert not old_open, "the old port was closed"
    finally:
        d.p.send_signal(signal.SIGTERM)
        assert d.p.wait(20) == 0, d.stderr()


def test_a_reload_reads_the_token_file_again_on_the_same_endpoint(tmp_path):
    port, token = free_port(), tmp_path / "token"
    token.write_text("first-token\n")
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text(config_text(tmp_path / "sessions", port, 30, token))
    d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
    try:
        assert d.wait_for("camera open", 60), d.stderr()
        assert status_code(port, "first-token") != 401
        token.write_text("second-token\n")  # the token changed, the config's path to it did not
        cfg.write_text(config_text(tmp_path / "sessions", port, 25, token))
        mark = len(d.lines)
        d.p.send_signal(signal.SIGHUP)
        assert d.wait_for("camera open", 30, after=mark), d.stderr()
        assert status_code(port, "first-token") == 401
        assert status_code(port, "second-token") != 401
    finally:
        d.p.send_signal(signal.SIGTERM)
        assert d.p.wait(20) == 0, d.stderr()
