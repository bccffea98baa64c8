"""The daemon as systemd runs it: a subprocess, stopped by SIGTERM, reloaded by SIGHUP."""

import json
import signal
import subprocess
import sys
import time

import pytest

from service_helpers import DaemonProcess, wait_for


def config_text(sessions, interval_s=0.5, fps=30):
    return ("camera: {backend: synthetic, mode: [640, 480], fps: %g, synthetic: {seed: 2}}\n"
            "markers:\n  reference: {id: 0, size_mm: 60}\n"
            "outputs:\n  - {type: file, path: %s}\n"
            "status: {interval_s: %g}\n") % (fps, sessions, interval_s)


class Daemon(DaemonProcess):
    """`movitd run --config CFG` in a subprocess, its stderr collected line by line."""

    def __init__(self, cfg):
        super().__init__("run", "--config", cfg)


@pytest.fixture
def daemon_factory():
    started = []

    def start(cfg):
        d = Daemon(cfg)
        started.append(d)
        return d
    yield start
    for d in started:
        d.stop()


def session_lines(folder):
    files = sorted(folder.glob("movitd-*.ndjson"))
    return files, [json.loads(line) for f in files for line in f.read_text().splitlines()]


def frames_in(folder):
    return sum(m["class"] == "FRAME" for m in session_lines(folder)[1]) if folder.exists() else 0


@pytest.fixture
def tracking(tmp_path, daemon_factory):
    """A daemon writing its session to tmp_path/sessions, once it has tracked 30 frames."""
    sessions = tmp_path / "sessions"
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text(config_text(sessions))
    d = daemon_factory(cfg)
    assert wait_for(lambda: frames_in(sessions) >= 30), "\n".join(d.lines)
    return d, sessions, cfg


def test_sigterm_exits_0_within_2_s_with_the_session_file_complete(tracking):
    d, sessions, _ = tracking
    t0 = time.monotonic()
    d.p.send_signal(signal.SIGTERM)
    code = d.p.wait(timeout=30)
    took = time.monotonic() - t0
    d.stop()
    assert code == 0, "\n".join(d.lines)
    assert took < 2.0, f"SIGTERM took {took:.2f} s"
    files, messages = session_lines(sessions)
    assert len(files) == 1
    # every line whole (the writer drained, the file synced), ending with the session's last word
    assert files[0].read_bytes().endswith(b"\n")
    assert messages[0]["class"] == "HELLO" and messages[-1] == {**messages[-1], "class": "STATUS", "state": "stopped"}
    frames = [m for m in messages if m["class"] == "FRAME"]
    said = next(line for line in d.lines if "movitd stopped after" in line)
    assert f"after {len(frames)} frames" in said, said
    assert [m["msg_seq"] for m in messages] == list(range(len(messages))), "no message lost"


def test_a_second_sigterm_during_shutdown_does_not_hang_it(tracking):
    d, sessions, _ = tracking
    d.p.send_signal(signal.SIGTERM)
    time.sleep(0.02)
    d.p.send_signal(signal.SIGTERM)
    d.p.send_signal(signal.SIGINT)
    assert d.p.wait(timeout=10) == 0
    assert session_lines(sessions)[1][-1]["state"] == "stopped"


def test_sighup_with_a_broken_config_keeps_the_running_one_and_a_good_one_replaces_it(tracking):
    d, sessions, cfg = tracking

    good = cfg.read_text()
    cfg.write_text(good.replace("size_mm: 60", "size_mm: -60"))  # a mistake made while editing
    mark = len(d.lines)
    d.p.send_signal(signal.SIGHUP)
    assert d.wait_for("keeping the running config", after=mark), "\n".join(d.lines)
    rejected = next(line for line in d.lines[mark:] if "keeping the running config" in line)
    assert f"SIGHUP: {cfg}:3: markers.reference.size_mm: must be > 0, got -60" in rejected
    before = frames_in(sessions)
    assert wait_for(lambda: frames_in(sessions) >= before + 10), "tracking goes on with the old config"
    assert len(session_lines(sessions)[0]) == 1, "the same session: nothing was restarted"

    cfg.write_text(good.replace("fps: 30", "fps: 25"))  # fixed, and a real change
    mark = len(d.lines)
    d.p.send_signal(signal.SIGHUP)
    assert d.wait_for("restarting the session with it", after=mark), "\n".join(d.lines)
    assert wait_for(lambda: len(session_lines(sessions)[0]) == 2 and
                      any(m["class"] == "FRAME" for m in json_lines(session_lines(sessions)[0][1])))
    hello = json_lines(session_lines(sessions)[0][1])[0]
    assert hello["class"] == "HELLO" and hello["fps"] == 25
    d.p.send_signal(signal.SIGTERM)
    assert d.p.wait(timeout=10) == 0


def json_lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_a_config_mistake_at_start_exits_2_for_systemd_not_to_restart(tmp_path):
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text("markers:\n  reference: {id: 0, size_mm: 60}\nstatus: {interval_s: -1}\n")
    p = subprocess.run([sys.executable, "-m", "movitd", "run", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "movitd.yaml:3: status.interval_s: must be > 0" in p.stderr
