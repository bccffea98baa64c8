"""sd_notify's edges: WATCHDOG_USEC of 0, 1 and nonsense, WATCHDOG_PID absent or another's, a ping
exactly at half the period, READY once per start or reload, a STATUS line that did not change."""

from __future__ import annotations

import logging
import os

import pytest

from movitd.notify import Notifier

pytest.importorskip("systemd.daemon", reason="systemd-python is not installed (.ci/run builds it)")


def env(**kw) -> dict[str, str]:
    return {"NOTIFY_SOCKET": "/nonexistent/notify", **kw}


@pytest.mark.parametrize("usec, seconds", [("0", None), ("-1", None), ("", None), ("1", 1e-6),
                                           ("2000000", 2.0), ("999999", 0.999999)])
def test_watchdog_usec_0_or_less_turns_the_watchdog_off_and_1_is_a_microsecond(usec, seconds):
    n = Notifier.from_environment(env(WATCHDOG_USEC=usec))
    assert n.enabled
    assert n.watchdog_s == (pytest.approx(seconds) if seconds is not None else None)


def test_a_watchdog_usec_that_is_no_number_is_said_and_turns_pings_off(caplog):
    with caplog.at_level(logging.WARNING, logger="movitd.notify"):
        n = Notifier.from_environment(env(WATCHDOG_USEC="2s"))
    assert n.watchdog_s is None
    assert [r.getMessage() for r in caplog.records] == ["WATCHDOG_USEC='2s' is not a number: watchdog pings off"]


def test_the_watchdog_is_ours_without_watchdog_pid_or_with_our_pid_only():
    assert Notifier.from_environment(env(WATCHDOG_USEC="1000000")).watchdog_s == 1.0
    assert Notifier.from_environment(env(WATCHDOG_USEC="1000000", WATCHDOG_PID=str(os.getpid()))).watchdog_s == 1.0
    assert Notifier.from_environment(env(WATCHDOG_USEC="1000000", WATCHDOG_PID="1")).watchdog_s is None


def test_without_notify_socket_everything_is_a_no_op():
    n = Notifier.from_environment({"WATCHDOG_USEC": "1000000"})
    assert not n.enabled and n.watchdog_s is None
    n.ready("x")
    n.watchdog()
    n.status("y")
    n.stopping()


def recorder(watchdog_s: float | None, now: list[float]):
    sent: list[str] = []
    return Notifier(sent.append, watchdog_s, clock=lambda: now[0]), sent


def test_a_ping_goes_exactly_at_half_the_period_not_a_moment_before():
    now = [100.0]
    n, sent = recorder(1.0, now)
    n.watchdog()
    assert sent == ["WATCHDOG=1"]  # the first frame pings at once
    now[0] = 100.499
    n.watchdog()
    assert sent == ["WATCHDOG=1"]
    now[0] = 100.5
    n.watchdog()
    assert sent == ["WATCHDOG=1"] * 2
    now[0] = 100.999
    n.watchdog()
    assert len(sent) == 2
    now[0] = 101.0
    n.watchdog()
    assert len(sent) == 3


def test_no_watchdog_no_pings():
    now = [0.0]
    n, sent = recorder(None, now)
    for now[0] in (0.0, 10.0, 100.0):
        n.watchdog()
    assert sent == []


def test_ready_goes_once_until_a_reload_and_its_status_is_not_repeated():
    now = [0.0]
    n, sent = recorder(None, now)
    assert not n.is_ready
    n.ready("tracking")
    n.ready("tracking again")
    assert sent == ["READY=1\nSTATUS=tracking"] and n.is_ready
    n.status("tracking")
    assert len(sent) == 1  # the status READY carried: not resent
    n.status("no reference")
    n.status("no reference")
    assert sent[1:] == ["STATUS=no reference"]
    n.reloading()
    assert not n.is_ready and sent[2].startswith("RELOADING=1\nMONOTONIC_USEC=")
    n.ready("reloaded")
    assert sent[3] == "READY=1\nSTATUS=reloaded" and n.is_ready
    n.stopping()
    assert sent[4] == "STOPPING=1\nSTATUS=stopping"


def test_a_notify_socket_gone_away_is_not_an_error_and_is_said_at_debug_level(caplog):
    def gone(message: str) -> bool:
        raise ConnectionRefusedError(111, "Connection refused")

    n = Notifier(gone, 1.0)
    with caplog.at_level(logging.DEBUG, logger="movitd.notify"):
        n.ready("x")
        n.watchdog()
        n.stopping()
    assert n.is_ready
    assert [r.getMessage() for r in caplog.records] == ["sd_notify failed: [Errno 111] Connection refused"] * 3
