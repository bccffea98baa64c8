"""READY, STATUS and WATCHDOG reach a real NOTIFY_SOCKET from a movitd whose venv lacks systemd-python.

'Absent' is made real in a subprocess: a sitecustomize on its path makes `import systemd` fail the
way it does in a venv that never built it. `install-service` checks the same way and refuses a
movitd whose notify cannot get through (here: AF_UNIX sockets denied, as a seccomp filter would).
"""

import os
import shutil
import subprocess
import sys
import textwrap
import time

import pytest

from notify_helpers import NotifySocket
from service_helpers import wait_for

NO_SYSTEMD_PYTHON = """
import importlib.abc, sys
class _Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "systemd" or name.startswith("systemd."):
            raise ImportError(f"No module named {name!r} (made absent by the test)")
sys.meta_path.insert(0, _Absent())
"""

NO_AF_UNIX = """
import os, socket
_real = socket.socket
class _Denied(_real):
    def __init__(self, family=-1, *a, **k):
        if family == socket.AF_UNIX:
            raise OSError(97, "Address family not supported by protocol (denied by the test)")
        super().__init__(family, *a, **k)
if os.environ.get("NOTIFY_SOCKET"):  # the probe the installer runs, not the installer itself
    socket.socket = _Denied
"""

SIM = ("camera: {backend: synthetic, mode: [640, 480], fps: 30, timeout_s: 1.0, "
       "synthetic: {seed: 1, background: clean, cache_mb: 0}}\n"
       "markers:\n  reference: {id: 0, size_mm: 60}\n"
       "health: {enabled: false}\n"
       "status: {interval_s: 0.5}\n")


def env_with(tmp_path, *shims, **extra):
    """The environment of a python whose sitecustomize runs `shims` first."""
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text("\n".join(textwrap.dedent(s) for s in shims))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NOTIFY_SOCKET", "WATCHDOG_"))}
    env["PYTHONPATH"] = os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])])
    env.update(extra)
    return env


def test_the_shim_really_makes_systemd_python_absent(tmp_path):
    p = subprocess.run([sys.executable, "-c", "import systemd.daemon"], env=env_with(tmp_path, NO_SYSTEMD_PYTHON),
                       capture_output=True, text=True)
    assert p.returncode == 1 and "made absent by the test" in p.stderr


@pytest.mark.parametrize("abstract", [False, True], ids=["path", "abstract"])
def test_the_daemon_without_systemd_python_sends_ready_status_watchdog_and_stopping(tmp_path, abstract):
    name = f"movitd-test-{os.getpid()}-{time.monotonic_ns()}"
    listener = NotifySocket("\0" + name if abstract else tmp_path / "notify")
    address = "@" + name if abstract else str(tmp_path / "notify")
    (tmp_path / "sim.yaml").write_text(SIM)
    env = env_with(tmp_path, NO_SYSTEMD_PYTHON, NOTIFY_SOCKET=address, WATCHDOG_USEC="1000000")
    daemon = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", str(tmp_path / "sim.yaml")],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: len(listener.times("WATCHDOG")) >= 3 or daemon.poll() is not None), \
            listener.messages
        daemon.terminate()
        _, err = daemon.communicate(timeout=30)
    finally:
        if daemon.poll() is None:
            daemon.kill()
        listener.close()
    assert daemon.returncode == 0, err
    assert f"systemd-python is not installed; writing to {address} directly" in err
    assert listener.values("READY") == ["1"]
    assert any(" fps, " in v for v in listener.values("STATUS")), listener.values("STATUS")
    assert len(listener.times("WATCHDOG")) >= 3
    assert listener.values("STOPPING") == ["1"]


needs_systemd_tools = pytest.mark.skipif(
    not (shutil.which("systemctl") and shutil.which("systemd-sysusers")),
    reason="systemctl / systemd-sysusers absent (apt-get install systemd; .ci/run does)")


def install_service(root, env):
    return subprocess.run([sys.executable, "-m", "movitd", "install-service", "--root", str(root), "--no-enable"],
                          env=env, capture_output=True, text=True, timeout=120)


@needs_systemd_tools
def test_install_service_without_systemd_python_checks_notify_and_installs(tmp_path):
    p = install_service(tmp_path / "root", env_with(tmp_path, NO_SYSTEMD_PYTHON))
    assert p.returncode == 0, p.stderr
    assert "gets READY=1 to a NOTIFY_SOCKET" in p.stdout
    assert (tmp_path / "root/etc/systemd/system/movitd.service").is_file()


@needs_systemd_tools
def test_install_service_refuses_a_movitd_that_cannot_notify_saying_how_to_fix_it(tmp_path):
    p = install_service(tmp_path / "root", env_with(tmp_path, NO_SYSTEMD_PYTHON, NO_AF_UNIX))
    assert p.returncode == 1
    assert "cannot tell systemd it is ready" in p.stderr and "fix:" in p.stderr and "nothing was installed" in p.stderr
    assert "Address family not supported" in p.stderr, p.stderr
    assert not (tmp_path / "root/etc").exists(), "nothing installed"
