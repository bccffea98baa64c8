#!/usr/bin/env python3
"""The daemon's memory across good SIGHUPs and camera reopens, on the soak's config: does it grow?

    python3 bench/reload_memory.py [--reloads 12] [--reopens 6] [--order reloads-first|reopens-first]

`movitd run` on the simulated camera with bench/soak.py's config (every output on, the health
endpoint, a 640x480 cluttered scene, its frame cache), then N good reloads (the gain 5, 6, 7 in
turn, as the soak's sighup-good) and M camera reopens (the camera gone for 3 s). After each, once the
camera has streamed for 5 s and the cache filler is done, one row: VmRSS, RssAnon, the simulator's
frame cache (bench/soak.py's frame_cache_mb: the Rss of its named mapping) and the daemon's own
(RSS less the cache). Growth that goes on with every step is a leak; one that stops is the heap.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH))
import soak  # noqa: E402  (bench/soak.py: its config, its memory figures)


def status(port: int) -> dict | None:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=3) as r:
            return json.loads(r.read())
    except (OSError, ValueError):
        return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reloads", type=int, default=12)
    ap.add_argument("--reopens", type=int, default=6)
    ap.add_argument("--order", choices=("reloads-first", "reopens-first"), default="reloads-first")
    ap.add_argument("--workdir", default=None)
    args = ap.parse_args()
    w = Path(args.workdir or tempfile.mkdtemp(prefix="movitd-reload-memory-"))
    (w / "sessions").mkdir(parents=True, exist_ok=True)

    def free_port(kind: int) -> int:
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]
    ports = {"udp-json": free_port(socket.SOCK_DGRAM), "udp-binary": free_port(socket.SOCK_DGRAM)}
    receivers = []
    for port in ports.values():  # bound, never read: the sends succeed, the kernel drops what overflows
        r = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        r.bind(("127.0.0.1", port))
        receivers.append(r)
    where = SimpleNamespace(faults_file=w / "camera-faults", ports=ports, pty_daemon=w / "ttyDaemon",
                            sessions=w / "sessions", health_port=free_port(socket.SOCK_STREAM))
    socat = subprocess.Popen(["socat", f"pty,raw,echo=0,link={w / 'ttyDaemon'}", f"pty,raw,echo=0,link={w / 'ttyRx'}"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not (w / "ttyRx").exists():
        time.sleep(0.01)
    rx = os.open(w / "ttyRx", os.O_RDONLY | os.O_NOCTTY)

    def drain() -> None:  # the serial sink's far end, read and dropped until socat goes (EIO)
        try:
            while os.read(rx, 65536):
                pass
        except OSError:
            pass
    threading.Thread(target=drain, daemon=True).start()
    config = w / "movitd.yaml"
    config.write_text(soak.Soak.config_text(where, 6.0))
    with open(w / "daemon.log", "w") as out:
        daemon = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", str(config),
                                   "--lock-dir", str(w / "locks")], stdout=out, stderr=subprocess.STDOUT,
                                  cwd=BENCH.parent, env={**os.environ, "PYTHONPATH": str(BENCH.parent)})

    def settled(previous_session=None) -> None:
        """Streaming for 5 s, no cache filler, and (after a reload) the next session's."""
        since, end = None, time.monotonic() + 120
        while time.monotonic() < end:
            if daemon.poll() is not None:
                raise SystemExit(f"the daemon exited ({daemon.returncode}): see {w / 'daemon.log'}")
            s = status(where.health_port)
            ok = (s is not None and s["camera"]["state"] == "streaming" and not s["threads"].get("synthetic-cache")
                  and (previous_session is None or (s.get("streamer") or {}).get("session") != previous_session))
            since = (since or time.monotonic()) if ok else None
            if since is not None and time.monotonic() - since >= 5:
                return
            time.sleep(0.5)
        raise SystemExit("the camera never settled")

    rows = []

    def row(what: str) -> None:
        fields = dict(line.split(":", 1) for line in Path(f"/proc/{daemon.pid}/status").read_text().splitlines())
        s = soak.proc_sample(daemon.pid)
        rows.append((what, s["rss_mb"], int(fields["RssAnon"].split()[0]) / 1024, s["cache_mb"], s["daemon_mb"]))
        print(f"| {what} | {rows[-1][1]:.1f} | {rows[-1][2]:.1f} | {rows[-1][3]:.1f} | {rows[-1][4]:.1f} |", flush=True)

    def reloads() -> None:
        for i in range(args.reloads):
            session = ((status(where.health_port) or {}).get("streamer") or {}).get("session")
            config.write_text(soak.Soak.config_text(where, (5.0, 6.0, 7.0)[i % 3]))
            daemon.send_signal(signal.SIGHUP)
            settled(session)
            row(f"reload {i + 1}")

    def reopens() -> None:
        for i in range(args.reopens):
            tmp = where.faults_file.with_suffix(".tmp")
            tmp.write_text(f"gone_until {time.monotonic() + 3:.3f}\n")
            os.replace(tmp, where.faults_file)
            time.sleep(3.5)
            settled()
            row(f"reopen {i + 1}")
    try:
        print("| after | VmRSS MB | RssAnon MB | simulator's frame cache MB | daemon MB (RSS less the cache) |")
        print("|---|---|---|---|---|")
        settled()
        row("start")
        for step in ((reloads, reopens) if args.order == "reloads-first" else (reopens, reloads)):
            step()
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(30)
        socat.terminate()
    first = rows[0][4]
    print(f"daemon's own memory: {first:.1f} MB at the start, {min(r[4] for r in rows):.1f}..{max(r[4] for r in rows):.1f} MB "
          f"over the run, {100 * (rows[-1][4] / first - 1):+.1f} % at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
