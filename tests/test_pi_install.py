"""hw/README.md's Pi install, read as commands: what each step needs from the one before it.

Replayed for real in a Debian arm64 root (see the issue's notes); here, what a stock Raspberry Pi
OS Lite makes of the commands as written, so a change to them or to the [pi] extra cannot drift.
"""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def install_commands() -> list[list[str]]:
    """The commands of hw/README.md §3's first code block, split as the shell would."""
    text = (ROOT / "hw" / "README.md").read_text()
    section = text[text.index("## 3. Python, picamera2 and movitd"):text.index("## 4.")]
    block = re.search(r"```\n(.*?)```", section, re.S).group(1)
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


def apt_packages() -> set[str]:
    (apt,) = [c for c in install_commands() if "apt" in c and "install" in c]
    return {w for w in apt[apt.index("install") + 1:] if not w.startswith("-")}


def pi_extra() -> list[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return project["optional-dependencies"]["pi"]


def test_systemd_python_comes_built_from_apt_not_from_pypi_source():
    """PyPI has systemd-python only as an sdist: building it would need libsystemd-dev, pkg-config, gcc."""
    assert any(r.startswith("systemd-python") for r in pi_extra())
    assert "python3-systemd" in apt_packages()  # Raspberry Pi OS's build of it: nothing to compile on a Pi 3
    (venv,) = [c for c in install_commands() if "venv" in c]
    assert "--system-site-packages" in venv  # without it pip cannot see python3-systemd (nor picamera2)


def test_every_step_that_writes_to_opt_runs_as_root():
    for command in install_commands():
        if any(w.startswith("/opt/") for w in command) and ("venv" in command or "install" in command):
            assert command[0] == "sudo", command


def test_picamera2_comes_without_its_desktop_recommends():
    (apt,) = [c for c in install_commands() if "apt" in c and "install" in c]
    assert "--no-install-recommends" in apt  # Lite: no Qt or OpenGL for preview windows
    assert {"python3-picamera2", "python3-venv"} <= apt_packages()
