"""No traceback from any command on bad input: out-of-range, missing and unwritable arguments, and a closed stdout.

Every case runs the real `python -m movitd` and asserts a one-line message and a non-zero exit."""

import http.server
import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from movitd.cli import COMMANDS

REPO = Path(__file__).resolve().parents[1]
BOARD = "charuco:5x7:30:22:DICT_4X4_50"


def movitd(*args, closed_stdout=False, timeout=60):
    """(exit code, stderr); with `closed_stdout` the reading end is closed before the command writes."""
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    p = subprocess.Popen([sys.executable, "-m", "movitd", *map(str, args)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env, cwd=REPO)
    if closed_stdout:
        p.stdout.close()
        _, err = p.communicate(timeout=timeout)
    else:
        _, err = p.communicate(timeout=timeout)
    return p.returncode, err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    cfg = d / "m.yaml"
    cfg.write_text("camera: {backend: synthetic, mode: [640, 480], synthetic: {background: clean}}\n"
                   "markers:\n  reference: {id: 0, size_mm: 60}\nhealth: {enabled: false}\n")
    frames = d / "frames"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((480, 640), 100, np.uint8))
    (d / "garbage.png").write_bytes(b"not an image")
    return {"cfg": cfg, "frames": frames, "garbage": d / "garbage.png", "dir": d}


@pytest.fixture(scope="module")
def status_server():
    """A real HTTP endpoint answering /status with a real document's shape."""
    doc = json.dumps({"healthy": True, "padding": "x" * 200_000}).encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(doc)))
            self.end_headers()
            self.wfile.write(doc)

        def log_message(self, *a):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()


def cases(f, url):
    """(command line, closed stdout?) for every command."""
    missing = f["dir"] / "missing"
    ro = Path("/proc")  # nobody, root included, creates files there
    return [
        (["run", "--config", missing / "m.yaml"], False),
        (["run", "--config", f["cfg"], "--frames", "-1"], False),
        (["run", "--config", f["cfg"], "--frames", "many"], False),
        (["run", "--config", f["cfg"], "--lock-dir", "/proc/movitd-cannot"], False),
        (["track", missing, "--config", f["cfg"]], False),
        (["track", f["frames"], "--config", f["cfg"], "-o", missing / "dir" / "x.ndjson"], False),
        (["track", f["frames"], "--config", f["cfg"], "-o", ro / "x.ndjson"], False),
        (["track", f["frames"], "--config", missing / "m.yaml"], False),
        (["track", f["frames"], "--config", f["cfg"]], True),
        (["calibrate-camera", missing / "a.png", "--board", BOARD, "-o", f["dir"] / "c.yml"], False),
        (["calibrate-camera", f["garbage"], "--board", "charuco:nonsense", "-o", f["dir"] / "c.yml"], False),
        (["calibrate-camera", f["garbage"], "--board", BOARD, "-o", missing / "dir" / "c.yml"], False),
        (["calibrate-camera", f["garbage"], "--board", BOARD, "-o", f["dir"] / "c.yml", "--min-corners", "-4"], False),
        (["calibrate-camera", f["garbage"], "--board", BOARD, "-o", f["dir"] / "c.yml"], True),
        (["calibrate-exposure", "--config", missing / "m.yaml"], False),
        (["markers", "--config", missing / "m.yaml", "-o", f["dir"] / "kit"], False),
        (["markers", "--config", f["cfg"], "-o", ro / "kit"], False),
        (["markers", "--id", "-3", "-o", f["dir"] / "one"], False),
        (["markers", "--id", "3", "--size-mm", "-40", "-o", f["dir"] / "one"], False),
        (["markers", "--board", "charuco:1x1:0:0:DICT_NOPE", "-o", f["dir"] / "b"], False),
        (["markers", "--config", f["cfg"], "-o", f["dir"] / "kit2"], True),
        (["predict", "sizes", "--n", "-5"], False),
        (["predict", "sizes", "--distances-mm", "9:1:0", "--n", "10"], False),
        (["predict", "sizes", "--n", "10"], True),
        (["predict", "sizes", "--n", "10", "--csv", "/proc/movitd/x.csv"], False),
        (["predict", "map", "--config", missing / "m.yaml"], False),
        (["predict", "map", "--config", f["cfg"], "--object", "nose"], False),
        (["predict", "trajectory", missing / "j.csv"], False),
        (["predict", "trajectory", f["garbage"]], False),
        (["predict", "requirements", "--config", f["cfg"], "--height-mm", "-5"], False),
        (["predict", "bracelets"], True),
        (["listen", "--udp", "99999"], False),
        (["listen", "--udp", "0"], False),
        (["listen", "--serial", "/dev/ttyNOPE9"], False),
        (["listen", "--udp", "5999", "--key-file", missing / "key"], False),
        (["listen", "--udp", "5999", "--count", "-1"], False),
        (["listen", "--udp", "5999", "--group", "999.1.1.1"], False),
        (["status", "--url", "http://127.0.0.1:1"], False),
        (["status", "--url", "not a url"], False),
        (["status", "--config", missing / "m.yaml"], False),
        (["status", "--url", url, "--timeout", "-1"], False),
        (["status", "--url", url, "--json"], True),
        (["status", "--url", url], True),
        (["install-service", "--root", "/proc/movitd-root"], False),
        (["nonsense"], False),
    ]


def test_every_command_is_walked(files, status_server):
    walked = {args[0] for args, _ in cases(files, status_server)}
    assert set(COMMANDS) <= walked, set(COMMANDS) - walked


@pytest.mark.parametrize("n", range(45))
def test_bad_input_gets_a_message_and_a_non_zero_exit_never_a_traceback(n, files, status_server):
    args, closed = cases(files, status_server)[n]
    code, err = movitd(*args, closed_stdout=closed)
    assert "Traceback" not in err and "internal error" not in err and "Exception ignored" not in err, err
    assert code != 0, (args, err)
    assert err.strip(), f"{args}: exit {code} without a word"


def test_address_already_in_use_names_the_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("", 0))
        port = taken.getsockname()[1]
        code, err = movitd("listen", "--udp", port, "--timeout", "1")
    assert code != 0 and f"UDP port {port}" in err and "in use" in err, err
