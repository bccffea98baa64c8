"""Healthy means the robot gets its data: a required output that delivers nothing turns /healthz to 503
and `movitd status` to exit 1, naming the output, since when and why; it is healthy again once it delivers."""

import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

from service_helpers import DaemonProcess, UdpCollector, wait_for

from movitd.sinks.base import Delivery


def free_port(kind=socket.SOCK_STREAM):
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config(path, outputs, health_port, timeout_s=1.0):
    path.write_text("camera: {backend: synthetic, mode: [640, 480], fps: 30, synthetic: {seed: 2, background: clean}}\n"
                    "markers:\n  reference: {id: 0, size_mm: 60}\n"
                    f"outputs:\n{outputs}"
                    f"health: {{port: {health_port}, output_timeout_s: {timeout_s}}}\n")
    return path


def healthz(port):
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()
    except OSError as e:
        return None, str(e)


def status(port):
    return subprocess.run([sys.executable, "-m", "movitd", "status", "--url", f"http://127.0.0.1:{port}"],
                          capture_output=True, text=True, timeout=30)


@pytest.fixture
def running(tmp_path):
    started = []

    def start(cfg):
        d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run")
        started.append(d)
        return d
    yield start
    for d in started:
        d.stop()


def test_udp_into_a_port_nobody_listens_on_is_503_naming_it_and_healthy_once_a_receiver_listens(tmp_path, running):
    udp, http = free_port(socket.SOCK_DGRAM), free_port()
    d = running(config(tmp_path / "m.yaml", f"  - {{type: udp, host: 127.0.0.1, port: {udp}, format: json}}\n", http))
    assert wait_for(lambda: healthz(http)[0] == 503 and "delivered nothing" in healthz(http)[1]), d.stderr()
    t_first_answer = time.monotonic()
    code, text = healthz(http)
    assert f"output udp 127.0.0.1:{udp} json (unicast) delivered nothing since start" in text
    assert "refused: nobody listens" in text
    assert t_first_answer - d.started < 30
    s = status(http)
    assert s.returncode == 1 and f"udp 127.0.0.1:{udp}" in s.stdout and "DELIVERS NOTHING" in s.stdout, s.stdout
    assert d.wait_for("delivered nothing since start"), d.stderr()  # said in the log (and to systemd's STATUS)
    with urllib.request.urlopen(f"http://127.0.0.1:{http}/", timeout=5) as r:  # the set-up page says why too
        assert "DELIVERS NOTHING for" in r.read().decode()

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", udp))
    try:
        t0 = time.monotonic()
        assert wait_for(lambda: healthz(http)[0] == 200, 10), healthz(http)
        assert time.monotonic() - t0 < 3.0  # back within quiet_s (1 s) and a status refresh
        assert status(http).returncode == 0
        assert d.wait_for("delivers again")
        rx.close()  # and gone again: degraded within output_timeout_s, now "since" a time of day
        t0 = time.monotonic()
        assert wait_for(lambda: healthz(http)[0] == 503, 10), healthz(http)
        assert time.monotonic() - t0 < 1.0 + 2.0
        assert "delivered nothing since " in healthz(http)[1] and "since start" not in healthz(http)[1]
    finally:
        rx.close()


def test_a_serial_line_that_does_not_open_is_503_naming_it(tmp_path, running):
    http = free_port()
    d = running(config(tmp_path / "m.yaml", "  - {type: serial, port: /dev/ttyNOPE9}\n", http))
    assert wait_for(lambda: healthz(http)[0] == 503 and "serial /dev/ttyNOPE9" in healthz(http)[1]), d.stderr()
    assert "cannot open" in healthz(http)[1]
    assert status(http).returncode == 1


def test_a_receiver_that_listens_keeps_the_daemon_healthy(tmp_path, running):
    rx, http = UdpCollector(), free_port()
    try:
        d = running(config(tmp_path / "m.yaml", f"  - {{type: udp, host: 127.0.0.1, port: {rx.port}}}\n", http))
        assert wait_for(lambda: healthz(http)[0] == 200), (healthz(http), d.stderr())
        time.sleep(1.5)  # longer than output_timeout_s
        assert healthz(http)[0] == 200
    finally:
        rx.close()


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_every_other_send_accepted_is_not_delivery():
    """UDP to a closed port: the kernel takes one datagram, refuses the next (the ICMP of the first)."""
    clock = Clock()
    d = Delivery(clock, quiet_s=1.0)
    for _ in range(100):
        clock.t += 0.025
        d.ok()
        clock.t += 0.025
        d.failed("refused")
    assert d.problem(2.0) == (100.0, "refused")
    for _ in range(39):  # then a receiver: 39 clean sends in 0.975 s are not yet a second without failure
        clock.t += 0.025
        d.ok()
    assert d.problem(2.0) is not None
    clock.t += 0.05
    d.ok()
    assert d.problem(2.0) is None


def test_an_output_that_was_sent_nothing_is_not_blamed():
    clock = Clock()
    d = Delivery(clock)
    clock.t += 60
    assert d.problem(2.0) is None


def test_systemd_status_says_degraded_naming_the_output(tmp_path):
    pytest.importorskip("systemd.daemon", reason="systemd-python is not installed (.ci/run builds it)")
    from test_notify import NotifySocket
    sock = NotifySocket(tmp_path / "notify")
    udp = free_port(socket.SOCK_DGRAM)
    cfg = config(tmp_path / "m.yaml", f"  - {{type: udp, host: 127.0.0.1, port: {udp}, format: binary}}\n", free_port())
    d = DaemonProcess("run", "--config", cfg, "--lock-dir", tmp_path / "run", env={"NOTIFY_SOCKET": str(tmp_path / "notify")})
    try:
        assert wait_for(lambda: any(v.startswith("degraded: output udp 127.0.0.1:") for v in sock.values("STATUS")),
                        30), (sock.values("STATUS"), d.stderr())
        line = next(v for v in sock.values("STATUS") if v.startswith("degraded"))
        assert f"port {udp}" in line and "delivered nothing since start" in line
    finally:
        d.stop()
        sock.close()


def test_status_shows_a_refused_reload_and_a_digest_that_follows_every_key(tmp_path, running):
    rx, http = UdpCollector(), free_port()
    try:
        cfg = config(tmp_path / "m.yaml", f"  - {{type: udp, host: 127.0.0.1, port: {rx.port}}}\n", http)
        d = running(cfg)
        assert wait_for(lambda: healthz(http)[0] == 200), d.stderr()
        before = json_status(http)
        good = cfg.read_text()
        cfg.write_text(good + "motion: {max_speed_mm_s: -3}\n")  # fails its checks
        d.p.send_signal(signal.SIGHUP)
        assert wait_for(lambda: (json_status(http).get("reload") or {}).get("accepted") is False, 30), d.stderr()
        s = status(http)
        assert "reload" in s.stdout and "refused" in s.stdout and "max_speed_mm_s" in s.stdout, s.stdout
        assert json_status(http)["running_config"] == before["running_config"]  # still the old config

        cfg.write_text(good.replace("camera: {", "camera: {gain: 3.5, "))  # only the gain changes
        d.p.send_signal(signal.SIGHUP)
        assert wait_for(lambda: (json_status(http).get("reload") or {}).get("accepted") is True, 30), d.stderr()
        after = json_status(http)
        assert after["running_config"] != before["running_config"]
        assert after["config_digest"] == before["config_digest"]  # the markers' (HELLO's) digest is unchanged
        assert "accepted" in status(http).stdout
    finally:
        rx.close()


def json_status(port):
    import json
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=2) as r:
            return json.loads(r.read())
    except OSError:
        return {}
