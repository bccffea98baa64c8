"""sd_notify's own datagram (without systemd-python) to a path and to an @abstract socket, and what the
Notifier says and sends at its edges: its state before anything was sent, the first failure a warning
and the rest quiet, a reload's MONOTONIC_USEC an integer, set-up messages in full; and the install-time
probe (`python -m movitd.notify`), which says why and exits 1 when notify is off, 0 once READY=1 went."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from movitd import notify
from movitd.notify import Notifier, socket_notify

REPO = Path(__file__).resolve().parents[1]


def receiver(address: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(address)
    s.settimeout(5)
    return s


def test_a_message_goes_to_an_abstract_socket_named_after_the_at():
    name = f"movitd-test-{os.getpid()}"
    with receiver("\0" + name) as r:
        assert socket_notify("@" + name)("READY=1\nSTATUS=up") is True
        assert r.recv(4096) == b"READY=1\nSTATUS=up"


def test_a_message_goes_to_a_socket_path(tmp_path):
    path = str(tmp_path / "notify")
    with receiver(path) as r:
        socket_notify(path)("WATCHDOG=1")
        assert r.recv(4096) == b"WATCHDOG=1"


@pytest.mark.parametrize("address", ["vsock:2:1234", "notify", ""])
def test_an_address_neither_a_path_nor_abstract_has_no_sender(address):
    assert socket_notify(address) is None


class Sent:
    def __init__(self, fail: bool = False):
        self.messages, self.fail = [], fail

    def __call__(self, message: str) -> bool:
        if self.fail:
            raise ConnectionRefusedError(111, "Connection refused")
        self.messages.append(message)
        return True


def test_before_anything_is_sent_the_notifier_is_not_ready_and_an_empty_status_is_no_news():
    sent = Sent()
    n = Notifier(sent, None)
    assert n.is_ready is False and n.enabled
    n.status("")
    assert sent.messages == []
    n.ready("tracking")
    n.reloading()
    assert n.is_ready is False
    reload = sent.messages[-1].split("\n")
    assert reload[0] == "RELOADING=1" and reload[1].startswith("MONOTONIC_USEC=") and reload[1][15:].isdigit()


def test_the_first_failure_to_notify_is_a_warning_and_the_rest_are_quiet(caplog):
    n = Notifier(Sent(fail=True), None)
    with caplog.at_level(logging.DEBUG, logger="movitd.notify"):
        n.ready("tracking")
        n.status("tracking, 40 fps")
        n.stopping()
    levels = [(r.levelname, r.getMessage()) for r in caplog.records]
    assert levels == [("WARNING", "sd_notify failed: [Errno 111] Connection refused")] + [
        ("DEBUG", "sd_notify failed: [Errno 111] Connection refused")] * 2


def test_without_systemd_python_an_unusable_address_is_an_error_that_says_what_will_happen(monkeypatch, caplog):
    monkeypatch.setattr(notify, "_systemd_notify", lambda: None)
    with caplog.at_level(logging.INFO, logger="movitd.notify"):
        assert not Notifier.from_environment({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled
    assert [r.getMessage() for r in caplog.records] == [
        "systemd notify off: NOTIFY_SOCKET='vsock:2:1234' is not a path or an @abstract socket and systemd-python "
        "is not installed (pip install systemd-python): a Type=notify unit will time out waiting for READY=1"]


def test_without_systemd_python_a_usable_address_is_written_to_directly_and_said(monkeypatch, caplog):
    monkeypatch.setattr(notify, "_systemd_notify", lambda: None)
    with caplog.at_level(logging.INFO, logger="movitd.notify"):
        assert Notifier.from_environment({"NOTIFY_SOCKET": "@movitd-x"}).enabled
    assert [r.getMessage() for r in caplog.records] == [
        "systemd notify: systemd-python is not installed; writing to @movitd-x directly"]


def test_with_systemd_python_its_own_notify_is_used(caplog):
    pytest.importorskip("systemd.daemon")
    with caplog.at_level(logging.INFO, logger="movitd.notify"):
        assert Notifier.from_environment({"NOTIFY_SOCKET": "@movitd-x"}).enabled
    assert caplog.records == []  # nothing to say: the library systemd ships does it


def probe(env_extra: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")}
    env.update(env_extra, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "movitd.notify"], env=env, capture_output=True, text=True, timeout=60)


def test_the_probe_outside_systemd_says_so_and_exits_1():
    got = probe({})
    assert got.returncode == 1
    assert got.stderr == "systemd notify off: not started by systemd (no NOTIFY_SOCKET)\n"


def test_the_probe_sends_ready_the_way_the_daemon_would_and_exits_0(tmp_path):
    path = str(tmp_path / "notify")
    with receiver(path) as r:
        got = probe({"NOTIFY_SOCKET": path})
        assert got.returncode == 0, got.stderr
        assert r.recv(4096) == b"READY=1\nSTATUS=install-service probe"
