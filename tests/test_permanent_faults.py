"""Permanent faults end at once with exit 2 and the fix; transient ones are retried (README, "Faults")."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run(*args, env=None, timeout=30):
    # the repository alone on the path: tests/fakes (a picamera2 look-alike) must not be importable here
    base = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-m", "movitd", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env={**base, "PYTHONPATH": str(REPO), **(env or {})})


def config(tmp_path, camera="{backend: synthetic, mode: [640, 480]}", outputs=""):
    path = tmp_path / "m.yaml"
    path.write_text(f"camera: {camera}\nmarkers:\n  reference: {{id: 0, size_mm: 60}}\n"
                    f"outputs:\n{outputs or '  []'}\nhealth: {{enabled: false}}\n")
    return path


def test_missing_picamera2_exits_2_saying_how_to_install_it(tmp_path):
    try:
        import picamera2  # noqa: F401
        pytest.skip("picamera2 is installed here")
    except ImportError:
        pass
    p = run("run", "--config", config(tmp_path, "{backend: picamera2}"), "--lock-dir", tmp_path)
    assert p.returncode == 2, p.stderr
    assert "python3-picamera2" in p.stderr and "--system-site-packages" in p.stderr
    assert "Traceback" not in p.stderr and "retrying" not in p.stderr


def test_a_serial_output_in_a_folder_that_does_not_exist_exits_2(tmp_path):
    p = run("run", "--config", config(tmp_path, outputs="  - {type: serial, port: /dev/nope/ttyX}\n"),
            "--lock-dir", tmp_path)
    assert p.returncode == 2 and "/dev/nope/ttyX cannot exist" in p.stderr, p.stderr


def test_a_serial_output_that_is_a_plain_file_exits_2(tmp_path):
    (tmp_path / "not-a-tty").write_text("")
    p = run("run", "--config", config(tmp_path, outputs=f"  - {{type: serial, port: {tmp_path / 'not-a-tty'}}}\n"),
            "--lock-dir", tmp_path)
    assert p.returncode == 2 and "is not a serial device" in p.stderr, p.stderr


def test_an_images_folder_that_does_not_exist_exits_2(tmp_path):
    p = run("run", "--config", config(tmp_path, f"{{backend: images, path: {tmp_path / 'nothing'}}}"),
            "--lock-dir", tmp_path)
    assert p.returncode == 2 and "does not exist" in p.stderr, p.stderr


def test_listen_on_a_serial_device_that_is_not_there_exits_2_at_once():
    p = run("listen", "--serial", "/dev/ttyNOPE9", timeout=10)
    assert p.returncode == 2 and "no such device" in p.stderr and "Traceback" not in p.stderr
