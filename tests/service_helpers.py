"""What the service tests share: a sink that keeps what it is sent, and waiting without fixed sleeps."""

import importlib.util
import json
import sys
import time
from pathlib import Path

from streaming_helpers import DatagramListener, udp_on_loopback


class Recording:
    """A sink (movitd/sinks/base.py) that keeps what it is sent, decoded."""

    description, format = "recording", "json"

    def __init__(self):
        self.messages = []

    def send(self, message):
        self.messages.append(json.loads(message))

    def stats(self):
        return {"sent": len(self.messages)}

    def close(self):
        pass


def wait_for(condition, seconds=60.0):
    """Poll `condition` until true or `seconds` pass (a hang guard, not a timing assumption)."""
    end = time.monotonic() + seconds
    while not condition() and time.monotonic() < end:
        time.sleep(0.02)
    return condition()


class DaemonProcess:
    """`python -m movitd ARGS...` in a subprocess, its stderr collected line by line."""

    def __init__(self, *args, env=None, stdout=None):
        import os
        import subprocess
        import sys
        import threading
        self.started = time.monotonic()
        self.p = subprocess.Popen([sys.executable, "-m", "movitd", *map(str, args)],
                                  stdout=stdout if stdout is not None else subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})})
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.p.stderr:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text, seconds=60.0, after=0):
        """True once a stderr line (from line `after` on) contains `text`; False if it exits first or times out."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and self.p.poll() is None:
            if any(text in line for line in self.lines[after:]):
                return True
            time.sleep(0.02)
        return any(text in line for line in self.lines[after:])

    def stderr(self):
        self._reader.join(5) if self.p.poll() is not None else None
        return "\n".join(self.lines)

    def stop(self, sig=None):
        import signal
        if self.p.poll() is None:
            self.p.send_signal(sig or signal.SIGKILL)
        self.p.wait(20)
        self._reader.join(5)
        return self.p.returncode


class UdpCollector(DatagramListener):
    """A real UDP receiver on loopback that keeps every JSON message it is sent, in arrival order."""

    skipped = (OSError,)

    def __init__(self):
        self.messages: list[dict] = []
        super().__init__(udp_on_loopback())
        self.port = self.sock.getsockname()[1]

    def receive(self):
        self.messages.append(json.loads(self.sock.recv(65536)))

    def frames(self):
        return [m for m in self.messages if m["class"] == "FRAME"]


def soak_module():
    """bench/soak.py as a module (it is a script, not a package's)."""
    spec = importlib.util.spec_from_file_location("soak", Path(__file__).resolve().parents[1] / "bench" / "soak.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("soak", module)  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module
