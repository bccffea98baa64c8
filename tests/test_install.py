"""`movitd install-service` into a temporary root, and the unit it installs as systemd reads it."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from movitd.install import install, render_unit, shipped, uninstall

REPO = Path(__file__).resolve().parents[1]
UNIT = REPO / "systemd" / "movitd.service"
needs_systemd_tools = pytest.mark.skipif(
    not (shutil.which("systemctl") and shutil.which("systemd-sysusers")),
    reason="systemctl / systemd-sysusers absent (apt-get install systemd; .ci/run does)")


def install_service(root, *extra):
    return subprocess.run([sys.executable, "-m", "movitd", "install-service", "--root", str(root), *extra],
                          capture_output=True, text=True, timeout=120)


def unit_settings(text):
    """[Service]/[Unit] keys -> list of values, as systemd would collect them."""
    out = {}
    for line in text.splitlines():
        m = re.match(r"^([A-Za-z]+)=(.*)$", line)
        if m:
            out.setdefault(m.group(1), []).append(m.group(2))
    return out


def test_the_packaged_unit_and_config_are_the_repository_files():
    assert shipped("movitd.service") == UNIT.read_text()
    assert shipped("movitd.yaml") == (REPO / "config" / "movitd.yaml").read_text()


@needs_systemd_tools
def test_install_service_creates_the_user_unit_config_and_enables_it(tmp_path):
    p = install_service(tmp_path)
    assert p.returncode == 0, p.stderr
    unit = tmp_path / "etc/systemd/system/movitd.service"
    wants = tmp_path / "etc/systemd/system/multi-user.target.wants/movitd.service"
    config = tmp_path / "etc/movitd/movitd.yaml"
    assert wants.is_symlink() and Path(wants.readlink()).name == "movitd.service"
    assert config.read_text() == (REPO / "config" / "movitd.yaml").read_text()
    passwd = (tmp_path / "etc/passwd").read_text()
    assert re.search(r"^movitd:x:\d+:\d+:[^:]*:/var/lib/movitd:/usr/sbin/nologin$", passwd, re.M)
    assert "ExecStart=" in p.stdout and "created the system user movitd" in p.stdout
    # ExecStart is the movitd that ran the installer, not the placeholder path
    exec_start = unit_settings(unit.read_text())["ExecStart"]
    assert exec_start == [f"{sys.executable} -m movitd run --config /etc/movitd/movitd.yaml"] or \
        exec_start == [f"{Path(sys.executable).parent / 'movitd'} run --config /etc/movitd/movitd.yaml"]
    assert unit.read_text().replace(exec_start[0], "") == \
        UNIT.read_text().replace("/opt/movitd/venv/bin/movitd run --config /etc/movitd/movitd.yaml", "")


@needs_systemd_tools
def test_install_service_twice_changes_nothing_and_says_so(tmp_path):
    assert install_service(tmp_path).returncode == 0
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    p = install_service(tmp_path)
    assert p.returncode == 0, p.stderr
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    assert "user movitd exists" in p.stdout and "was already enabled" in p.stdout
    assert "unchanged: " + str(tmp_path / "etc/movitd/movitd.yaml") in p.stdout


@needs_systemd_tools
def test_an_edited_config_is_never_overwritten_and_uninstall_keeps_it(tmp_path):
    assert install_service(tmp_path).returncode == 0
    config = tmp_path / "etc/movitd/movitd.yaml"
    edited = config.read_text().replace("fps: 40", "fps: 30")
    config.write_text(edited)
    p = install_service(tmp_path)
    assert p.returncode == 0 and config.read_text() == edited
    assert "kept " + str(config) + ": it was edited" in p.stdout
    assert (tmp_path / "etc/movitd/movitd.yaml.dist").read_text() == shipped("movitd.yaml")

    p = install_service(tmp_path, "--uninstall")
    assert p.returncode == 0, p.stderr
    assert not (tmp_path / "etc/systemd/system/movitd.service").exists()
    assert not (tmp_path / "etc/systemd/system/multi-user.target.wants/movitd.service").is_symlink()
    assert config.read_text() == edited and "kept the user movitd" in p.stdout
    assert install_service(tmp_path, "--uninstall").returncode == 0  # nothing left to do is not an error


@needs_systemd_tools
def test_uninstall_removes_a_config_left_as_shipped(tmp_path):
    install(tmp_path)
    report = uninstall(tmp_path)
    assert not (tmp_path / "etc/movitd/movitd.yaml").exists()
    assert any("removed" in line and "movitd.yaml" in line for line in report.lines)


def test_an_executable_under_a_home_directory_is_warned_about(tmp_path, monkeypatch):
    monkeypatch.setattr("movitd.install._create_user", lambda root, live, report: None)
    report = install(tmp_path, command="/root/movitd/.venv/bin/movitd", enable=False)
    assert any("ProtectHome=yes hides" in w for w in report.warnings)
    assert any("/etc/movitd/camera.yml is missing" in w for w in report.warnings)


needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                                   reason="systemd-analyze absent (apt-get install systemd; .ci/run does)")


@needs_analyze
def test_the_unit_passes_systemd_analyze_verify(tmp_path):
    # verify checks that ExecStart exists: the unit as install-service writes it, for this movitd
    unit = tmp_path / "movitd.service"
    unit.write_text(render_unit(f"{sys.executable} -m movitd"))
    p = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "movitd.service" not in p.stderr, p.stderr  # no warning about our unit either


def test_the_unit_is_a_watched_notify_service_that_never_gives_up_for_good():
    s = unit_settings(UNIT.read_text())
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
    assert s["ExecStart"] == ["/opt/movitd/venv/bin/movitd run --config /etc/movitd/movitd.yaml"]
    assert s["Restart"] == ["on-failure"] and s["RestartPreventExitStatus"] == ["2"]
    assert s["User"] == ["movitd"] and s["SupplementaryGroups"] == ["video dialout"]
    seconds = lambda v: float(v[0].rstrip("s"))  # noqa: E731
    assert seconds(s["WatchdogSec"]) > 10.0, "longer than the capture thread's longest back-off"
    # the start limit can only be hit if starts come faster than RestartSec allows
    assert int(s["StartLimitBurst"][0]) > seconds(s["StartLimitIntervalSec"]) / seconds(s["RestartSec"])
    assert s["ProtectSystem"] == ["strict"] and s["ProtectHome"] == ["yes"] and s["NoNewPrivileges"] == ["yes"]
    assert "PrivateDevices" not in s, "it would hide the camera"
    allowed = {v.split()[0] for v in s["DeviceAllow"]}
    assert {"char-video4linux", "char-media", "char-dma_heap", "/dev/vchiq", "char-ttyS", "char-ttyAMA"} <= allowed
    assert s["StateDirectory"] == ["movitd"]
