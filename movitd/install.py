"""Put movitd under systemd on this machine (or into a root directory, for tests and images).

What it does, each step saying what it found and did, and each a no-op when already done:
the `movitd` system user (systemd-sysusers, else useradd), the unit in /etc/systemd/system/ with
ExecStart pointing at the movitd that runs this (after checking that this movitd's interpreter
gets READY=1 to a NOTIFY_SOCKET: a Type=notify unit that cannot notify would be killed at
TimeoutStartSec and restarted forever), /etc/movitd/movitd.yaml (an edited config is
never overwritten: the shipped one goes beside it as movitd.yaml.dist), and `systemctl enable`.
Uninstalling disables and removes the unit; the user, an edited config and the session files
in /var/lib/movitd stay, and it says so.
"""

from __future__ import annotations

import os
import pwd
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import yaml

UNIT = "movitd.service"
USER = "movitd"
UNIT_DIR = Path("etc/systemd/system")
WANTS = UNIT_DIR / "multi-user.target.wants" / UNIT
CONFIG = Path("etc/movitd/movitd.yaml")
SYSUSERS = Path("etc/sysusers.d/movitd.conf")
SYSUSERS_TEXT = ('# movitd install-service: the service user; the unit adds the groups video and dialout\n'
                 f'u {USER} - "MoViT tracking daemon" /var/lib/movitd /usr/sbin/nologin\n')
HIDDEN_BY_PROTECT_HOME = (Path("/root"), Path("/home"), Path("/run/user"))


class InstallError(RuntimeError):
    """A step failed; the message says which and why."""


@dataclass
class Report:
    """What was done, line by line, as the command prints it."""

    lines: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def did(self, text: str) -> None:
        self.lines.append(text)

    def warn(self, text: str) -> None:
        self.warnings.append(text)


def shipped(name: str) -> str:
    """The unit or the production config as shipped with this movitd."""
    return resources.files("movitd").joinpath("shipped", name).read_text(encoding="utf-8")


def movitd_command() -> str:
    """How systemd should start the movitd that is running this (the venv's script, else -m)."""
    script = Path(sys.executable).parent / "movitd"
    return str(script) if script.is_file() else f"{sys.executable} -m movitd"


def render_unit(command: str) -> str:
    text, n = re.subn(r"^ExecStart=\S+", f"ExecStart={command}", shipped(UNIT), count=1, flags=re.M)
    if n != 1:
        raise InstallError(f"the shipped {UNIT} has no ExecStart line")
    return text


def check_notify(python: str = sys.executable, timeout_s: float = 30.0) -> str:
    """Run `python -m movitd.notify` under a NOTIFY_SOCKET of our own; what it sent, or InstallError.

    The same interpreter and the same notify path as the unit's ExecStart, so what passes here is
    what systemd will get."""
    with tempfile.TemporaryDirectory(prefix="movitd-notify-") as tmp, \
            socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as listener:
        address = str(Path(tmp) / "notify")
        listener.bind(address)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("NOTIFY_SOCKET", "WATCHDOG_"))}
        env["NOTIFY_SOCKET"] = address
        try:
            p = subprocess.run([python, "-m", "movitd.notify"], env=env, capture_output=True, text=True,
                               timeout=timeout_s)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise InstallError(f"could not run {python} -m movitd.notify to check systemd notify: {e}") from None
        listener.setblocking(False)
        try:
            got = listener.recv(4096).decode(errors="replace")
        except BlockingIOError:
            got = ""
    if "READY=1" not in got:
        said = (p.stderr or p.stdout).strip().splitlines()
        raise InstallError(
            "this movitd cannot tell systemd it is ready, so the Type=notify unit would be killed after "
            f"TimeoutStartSec and restarted forever ({python} -m movitd.notify exit {p.returncode}"
            f"{': ' + said[-1] if said else ''}); fix: reinstall movitd into this venv "
            "(pip install --force-reinstall movitd, or with systemd-python: apt-get install libsystemd-dev pkg-config "
            "gcc python3-dev, then pip install systemd-python); nothing was installed")
    return got


def install(root: Path = Path("/"), command: str | None = None, enable: bool = True,
            python: str = sys.executable) -> Report:
    report = Report()
    command = command or movitd_command()
    check_notify(python)
    report.did(f"checked: {python} gets READY=1 to a NOTIFY_SOCKET (systemd notify works)")
    live = root.resolve() == Path("/")
    _create_user(root, live, report)
    unit_path = root / UNIT_DIR / UNIT
    state = _write(unit_path, render_unit(command), mode=0o644)
    report.did(f"{state} {unit_path} (ExecStart={command} run --config /{CONFIG})")
    if any(Path(command.split()[0]).is_relative_to(p) for p in HIDDEN_BY_PROTECT_HOME):
        report.warn(f"{command.split()[0]} lies under a home directory, which ProtectHome=yes hides from the "
                    "service: install movitd into /opt/movitd/venv (hw/README.md) and run install-service from there")
    _install_config(root, report)
    if enable:
        already = (root / WANTS).is_symlink()
        if live:
            _systemctl(["daemon-reload"], root, report, optional=True)
        _systemctl(["enable", UNIT], root, report)
        report.did(f"{UNIT} {'was already' if already else 'is now'} enabled (starts at boot)")
    calibration = _calibration_named(root / CONFIG)
    if calibration is not None and not (root / calibration.relative_to("/")).exists():
        report.warn(f"{calibration} is missing and the config names it: calibrate first "
                    f"(movitd calibrate-camera IMAGES... --board ... --output {calibration})")
    report.did("start it with: systemctl start movitd; watch it with: systemctl status movitd, journalctl -u movitd -f")
    return report


def uninstall(root: Path = Path("/")) -> Report:
    report = Report()
    live = root.resolve() == Path("/")
    unit_path = root / UNIT_DIR / UNIT
    if unit_path.exists() or (root / WANTS).is_symlink():
        _systemctl(["disable", "--now", UNIT] if live else ["disable", UNIT], root, report)
        report.did(f"disabled {UNIT}" + (" and stopped it" if live else ""))
    if unit_path.exists():
        unit_path.unlink()
        report.did(f"removed {unit_path}")
        if live:
            _systemctl(["daemon-reload"], root, report, optional=True)
    else:
        report.did(f"{unit_path} was not installed")
    config = root / CONFIG
    if config.exists() and config.read_text(encoding="utf-8") == shipped("movitd.yaml"):
        config.unlink()
        report.did(f"removed {config} (as shipped)")
    elif config.exists():
        report.did(f"kept {config}: it was edited")
    dist = config.with_name(config.name + ".dist")
    if dist.exists():
        dist.unlink()
        report.did(f"removed {dist}")
    sysusers = root / SYSUSERS
    if sysusers.exists():
        sysusers.unlink()
        report.did(f"removed {sysusers}")
    report.did(f"kept the user {USER} (userdel {USER} removes it) and the session files in /var/lib/movitd")
    return report


def _write(path: Path, text: str, mode: int) -> str:
    """Write `text` unless it is there already; returns what happened."""
    if path.exists() and path.read_text(encoding="utf-8") == text:
        return "unchanged:"
    state = "updated" if path.exists() else "installed"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.chmod(mode)
    os.replace(tmp, path)
    return state


def _install_config(root: Path, report: Report) -> None:
    config = root / CONFIG
    text = shipped("movitd.yaml")
    if not config.exists():
        _write(config, text, mode=0o644)
        report.did(f"installed {config}")
    elif config.read_text(encoding="utf-8") == text:
        report.did(f"unchanged: {config}")
    else:
        dist = config.with_name(config.name + ".dist")
        state = _write(dist, text, mode=0o644)
        report.did(f"kept {config}: it was edited (never overwritten); the shipped one is {dist} ({state.rstrip(':')})")


def _calibration_named(config: Path) -> Path | None:
    """camera.calibration of the installed config, if it names an absolute file."""
    try:
        value = (yaml.safe_load(config.read_text(encoding="utf-8")) or {}).get("camera", {}).get("calibration")
    except (OSError, yaml.YAMLError, AttributeError):
        return None
    return Path(value) if isinstance(value, str) and value.startswith("/") else None


def _user_exists(root: Path, live: bool) -> bool:
    if live:
        try:
            pwd.getpwnam(USER)
            return True
        except KeyError:
            return False
    passwd = root / "etc/passwd"
    return passwd.exists() and any(line.split(":", 1)[0] == USER for line in passwd.read_text().splitlines())


def _create_user(root: Path, live: bool, report: Report) -> None:
    state = _write(root / SYSUSERS, SYSUSERS_TEXT, mode=0o644)
    if state != "unchanged:":
        report.did(f"{state} {root / SYSUSERS}")
    if _user_exists(root, live):
        report.did(f"user {USER} exists")
        return
    root_args = [] if live else [f"--root={root}"]
    if shutil.which("systemd-sysusers"):
        cmd = ["systemd-sysusers", *root_args, str(root / SYSUSERS)]
    elif shutil.which("useradd"):
        cmd = ["useradd", *(["--root", str(root)] if not live else []), "--system", "--user-group",
               "--home-dir", "/var/lib/movitd", "--no-create-home", "--shell", "/usr/sbin/nologin", USER]
    else:
        raise InstallError("neither systemd-sysusers nor useradd is installed: cannot create the movitd user")
    _run(cmd)
    if not _user_exists(root, live):
        raise InstallError(f"{' '.join(cmd)} ran but there is no user {USER}")
    report.did(f"created the system user {USER} ({cmd[0]})")


def _systemctl(args: list[str], root: Path, report: Report, optional: bool = False) -> None:
    if shutil.which("systemctl") is None:
        raise InstallError("systemctl is not installed: is this a systemd system?")
    live = root.resolve() == Path("/")
    try:
        _run(["systemctl", *([] if live else [f"--root={root}"]), *args])
    except InstallError as e:
        if not optional:
            raise
        report.warn(str(e))


def _run(cmd: list[str]) -> None:
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        detail = (p.stderr or p.stdout).strip().splitlines()
        raise InstallError(f"{' '.join(cmd)} failed (exit {p.returncode}){': ' + detail[-1] if detail else ''}")
