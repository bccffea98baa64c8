"""systemd's notify protocol (sd_notify): READY, STATUS, WATCHDOG, RELOADING, STOPPING.

Through systemd-python (`systemd.daemon.notify`), the library systemd itself ships. Outside
systemd (no NOTIFY_SOCKET) or without systemd-python every call is a no-op, said once in the
log, so `movitd run` behaves the same on a laptop and on the robot.

The watchdog is fed from the tracking loop, once per processed frame and rate-limited to half of
WATCHDOG_USEC: a loop that hangs, or a camera that never delivers again, stops the pings and
systemd restarts the service.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Callable, Mapping

log = logging.getLogger(__name__)


def _systemd_notify() -> Callable[[str], bool] | None:
    try:
        from systemd import daemon
    except ImportError:
        return None
    return daemon.notify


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

    @classmethod
    def from_environment(cls, env: Mapping[str, str] = os.environ) -> "Notifier":
        if not env.get("NOTIFY_SOCKET"):
            log.info("systemd notify off: not started by systemd (no NOTIFY_SOCKET)")
            return cls(None, None)
        send = _systemd_notify()
        if send is None:
            log.warning("systemd notify off: systemd-python is not installed (pip install systemd-python); "
                        "a Type=notify unit will time out waiting for READY=1")
            return cls(None, None)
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
            log.debug("sd_notify failed: %s", e)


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
