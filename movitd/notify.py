"""systemd's notify protocol (sd_notify): READY, STATUS, WATCHDOG, RELOADING, STOPPING.

Through systemd-python (`systemd.daemon.notify`), the library systemd itself ships; without it
(a venv that missed libsystemd-dev when it was built) through the protocol's own datagram to
NOTIFY_SOCKET, as sd_notify(3) documents it, so a Type=notify unit never waits for a READY that
cannot come. Outside systemd (no NOTIFY_SOCKET) every call is a no-op, said once in the log, so
`movitd run` behaves the same on a laptop and on the robot. `python -m movitd.notify` sends one
READY=1 the way the daemon would: `install-service` checks with it that the unit can start.

The watchdog is fed from the tracking loop, once per processed frame and rate-limited to half of
WATCHDOG_USEC: a loop that hangs, or a camera that never delivers again, stops the pings and
systemd restarts the service.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import time
from typing import Callable, Mapping

log = logging.getLogger(__name__)


def _systemd_notify() -> Callable[[str], bool] | None:
    try:
        from systemd import daemon
    except ImportError:
        return None
    return daemon.notify


def socket_notify(address: str) -> Callable[[str], bool] | None:
    """sd_notify without libsystemd: one AF_UNIX datagram per message to NOTIFY_SOCKET.

    A path, or '@name' for an abstract socket (the leading '@' stands for a NUL byte). Other forms
    (vsock:, newer systemd in VMs) are not for a Pi: None, and the caller says so."""
    if address.startswith("@"):
        target = "\0" + address[1:]
    elif address.startswith("/"):
        target = address
    else:
        return None

    def send(message: str) -> bool:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.sendto(message.encode(), target)
        return True

    return send


class Notifier:
    """One per process. `send` is None when notify is off; every method is then a no-op."""

    def __init__(self, send: Callable[[str], bool] | None, watchdog_s: float | None,
                 clock: Callable[[], float] = time.monotonic):
        self._send = send
        self.watchdog_s = watchdog_s  # WATCHDOG_USEC in seconds; pings go at half of it
        self._clock = clock
        self._last_ping = float("-inf")
        self._ready = False
        self._status = ""
        self._failed = False

    @classmethod
    def from_environment(cls, env: Mapping[str, str] = os.environ) -> "Notifier":
        if not env.get("NOTIFY_SOCKET"):
            log.info("systemd notify off: not started by systemd (no NOTIFY_SOCKET)")
            return cls(None, None)
        address = env["NOTIFY_SOCKET"]
        send = _systemd_notify()
        if send is None:
            send = socket_notify(address)
            if send is None:
                log.error("systemd notify off: NOTIFY_SOCKET=%r is not a path or an @abstract socket and "
                          "systemd-python is not installed (pip install systemd-python): "
                          "a Type=notify unit will time out waiting for READY=1", address)
                return cls(None, None)
            log.info("systemd notify: systemd-python is not installed; writing to %s directly", address)
        return cls(send, _watchdog_seconds(env))

    @property
    def enabled(self) -> bool:
        return self._send is not None

    @property
    def is_ready(self) -> bool:
        """READY=1 went out (and no reload has begun since)."""
        return self._ready

    def ready(self, status: str) -> None:
        """READY=1 once per start or reload: the camera delivers and the sinks are open."""
        if self._ready:
            return
        self._ready = True
        self._notify(f"READY=1\nSTATUS={status}")
        self._status = status

    def status(self, text: str) -> None:
        """The line `systemctl status movitd` shows; repeats are not resent."""
        if text != self._status:
            self._status = text
            self._notify(f"STATUS={text}")

    def watchdog(self) -> None:
        """Call from the tracking loop per processed frame; pings at half of WATCHDOG_USEC."""
        if self.watchdog_s is None:
            return
        now = self._clock()
        if now - self._last_ping >= self.watchdog_s / 2:
            self._last_ping = now
            self._notify("WATCHDOG=1")

    def reloading(self) -> None:
        """A SIGHUP's new config is being applied: systemd waits for READY=1 again."""
        self._ready = False
        self._notify(f"RELOADING=1\nMONOTONIC_USEC={time.monotonic_ns() // 1000}")

    def stopping(self) -> None:
        self._notify("STOPPING=1\nSTATUS=stopping")

    def _notify(self, message: str) -> None:
        if self._send is None:
            return
        try:
            self._send(message)
        except OSError as e:  # systemd went away (shutdown): nothing to tell any more
            # the first failure said once: a READY that never arrives must not go unnoticed
            (log.debug if self._failed else log.warning)("sd_notify failed: %s", e)
            self._failed = True


def _watchdog_seconds(env: Mapping[str, str]) -> float | None:
    """WATCHDOG_USEC as seconds, if it is meant for this process (WATCHDOG_PID, when set, is us)."""
    usec = env.get("WATCHDOG_USEC")
    pid = env.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not a number: watchdog pings off", usec)
        return None
    return value / 1e6 if value > 0 else None


def main() -> int:
    """The install-time probe: READY=1 through the path the daemon would take; exit 1 if notify is off."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    notifier = Notifier.from_environment()
    if not notifier.enabled:
        return 1
    notifier.ready("install-service probe")
    return 0


if __name__ == "__main__":
    sys.exit(main())
