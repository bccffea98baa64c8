"""One daemon per robot: `movitd run` holds an flock for its config and for each link it feeds.

Two daemons on one config (or on two configs aimed at the same receiver) would interleave their
frames on the robot's link, each numbered as its own. The second one must not start: it finds
the lock taken, reads the holder's pid from the file and exits 2 (a set-up mistake, which
systemd does not restart). flock is released by the kernel when the holder exits, however it
exits, so a crashed daemon leaves nothing to clean up.

The locks live in the runtime directory: systemd's RuntimeDirectory (/run/movitd under the
shipped unit), /run/movitd for root by hand (the same place), else $XDG_RUNTIME_DIR/movitd or
/tmp/movitd-UID; `movitd run --lock-dir` overrides it. A holder's lock file is world-readable,
and flock works on a read-only descriptor, so a daemon of another user sees it too.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import os
import re
import socket
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

if TYPE_CHECKING:  # the config module pulls in OpenCV: the config lock is taken before that import
    from .config import Config

SYSTEM_DIR = Path("/run/movitd")


class InstanceLocked(ValueError):
    """Another process holds one of this daemon's locks (a ValueError: like a config mistake, a set-up
    that cannot run, so a SIGHUP bringing it is refused like one)."""


def runtime_dir(env: Mapping[str, str] = os.environ) -> Path:
    """Where the locks go when `--lock-dir` is not given."""
    if env.get("RUNTIME_DIRECTORY"):  # systemd: RuntimeDirectory=movitd (several are ':'-separated)
        return Path(env["RUNTIME_DIRECTORY"].split(":")[0])
    if SYSTEM_DIR.is_dir() and os.access(SYSTEM_DIR, os.W_OK | os.X_OK) or os.access(SYSTEM_DIR.parent, os.W_OK):
        return SYSTEM_DIR
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "movitd"
    return Path(tempfile.gettempdir()) / f"movitd-{os.getuid()}"


@dataclass(frozen=True)
class LockKey:
    """One thing only one daemon may own: `name` is the lock file's, `what` says it to a person."""

    name: str
    what: str


def config_key(path: str | os.PathLike) -> LockKey:
    """The lock of one config file (any path that leads to it)."""
    real = os.path.realpath(path)
    return LockKey(f"config-{_short_hash(real)}.lock", f"config {real}")


def output_keys(cfg: "Config") -> list[LockKey]:
    """Every UDP target and serial line a config sends to."""
    from .config import SerialOutput, UdpOutput
    keys = []
    for out in cfg.outputs:
        if isinstance(out, UdpOutput):
            host = _numeric_host(out.host)
            keys.append(LockKey(f"udp-{_safe(host)}-{out.port}.lock", f"udp {host}:{out.port}"))
        elif isinstance(out, SerialOutput):
            path = os.path.realpath(out.port)
            keys.append(LockKey(f"serial-{_safe(path)}.lock", f"serial {path}"))
    return keys


class InstanceLock:
    """The held locks; `release` (or the process's end) lets another daemon have them."""

    def __init__(self, directory: Path, keys: list[LockKey], probe: tuple[Path, ...] = ()):
        """`probe`: other runtime directories whose holders count too (a user without write access to
        /run/movitd still finds the service's locks there)."""
        self.directory = Path(directory)
        self.keys = keys
        self.probe = tuple(Path(p) for p in probe if Path(p) != Path(directory))
        self._fds: dict[str, int] = {}  # lock file name -> its descriptor, while held

    def acquire(self) -> "InstanceLock":
        """Take every lock or none; raises InstanceLocked naming the holder, OSError for an unusable dir."""
        try:
            self.directory.mkdir(parents=True, exist_ok=True, mode=0o755)
        except OSError as e:
            raise OSError(e.errno, f"lock directory {self.directory}: {e.strerror} "
                                   f"(give a writable one with --lock-dir)") from None
        self.hold(self.keys)
        return self

    def hold(self, keys: list[LockKey]) -> None:
        """Take those of `keys` not held yet (a reload's new outputs): all of them, or none of the new ones."""
        taken = []
        try:
            for key in keys:
                if key.name in self._fds:
                    continue
                for other in self.probe:
                    _check_free(other / key.name, key)
                self._fds[key.name] = self._take(key)
                taken.append(key.name)
        except BaseException:
            for name in taken:
                os.close(self._fds.pop(name))
            raise
        self.keys = list({k.name: k for k in [*self.keys, *keys]}.values())

    def keep_only(self, keys: list[LockKey]) -> None:
        """Let go of the locks not in `keys` (outputs a reload removed), for another daemon to have."""
        wanted = {k.name for k in keys}
        for name in [n for n in self._fds if n not in wanted]:
            os.close(self._fds.pop(name))
        self.keys = [k for k in self.keys if k.name in wanted]

    def _take(self, key: LockKey) -> int:
        path = self.directory / key.name
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except PermissionError:  # another user's lock file: a read-only descriptor can still be flocked
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        _flock_or_raise(fd, path, key)
        try:  # ours: say who holds it
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass  # a read-only descriptor: the lock holds all the same
        return fd

    def release(self) -> None:
        for fd in self._fds.values():
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds.clear()


def _check_free(path: Path, key: LockKey) -> None:
    """Raise InstanceLocked if another process holds `path` (taken and let go at once if not)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return  # no such lock there: nobody holds it
    _flock_or_raise(fd, path, key)
    os.close(fd)  # closing lets go of the probe's lock


def _flock_or_raise(fd: int, path: Path, key: LockKey) -> None:
    """flock `fd` exclusively, or close it and raise InstanceLocked naming the holder's pid."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        holder = _read_pid(fd)
        os.close(fd)
        if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise
        who = f"pid {holder}" if holder else "another process"
        raise InstanceLocked(
            f"another movitd ({who}) already runs {key.what} (lock {path}); two daemons would "
            f"interleave their frames on the robot's link. Stop it first (systemctl stop movitd, "
            f"or kill {holder or 'it'}), or give this one its own config and outputs") from None


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _numeric_host(host: str) -> str:
    """`localhost` and `127.0.0.1` are one receiver; a name that does not resolve stays a name."""
    try:
        return socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (OSError, UnicodeError):
        return host


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", text).strip("_")[:80] + "-" + _short_hash(text)[:6]


def _short_hash(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()[:16]
