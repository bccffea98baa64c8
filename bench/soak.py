#!/usr/bin/env python3
"""Soak and chaos: `movitd run` on the simulated camera for a set time while faults come at random.

    python3 bench/soak.py [--minutes 60] [--short] [--seed N] [--workdir DIR] [--log FILE]

Every output is on: UDP JSON and UDP binary to two receivers on loopback, serial over a socat pty
pair, session files on a small tmpfs of their own (as root; else a plain folder and no disk-full
fault). Each receiver decodes with `movitd.client.Receiver`, the session files are read with
`movitd.client.session_messages`. The daemon runs under a NOTIFY_SOCKET this script listens on,
with WATCHDOG_USEC set. Faults, at random times, overlapping, each in a thread of its own:

    camera-stall 0.5-5 s, camera-gone 10-30 s   (camera.synthetic.faults_file)
    pty-gone     the socat pair killed, made again 2-15 s later
    udp-gone     one UDP receiver's socket closed for 2-15 s
    disk-full    the session tmpfs filled for 5-20 s, then freed
    sighup-good / sighup-bad   a changed config / one with a mistake, then SIGHUP
    http-hold    70 connections that ask for the live view and never read, 10-30 s
    http-flood   8 clients asking /status back to back, 5-15 s
    http-bad     a burst of malformed requests
                 (the HTTP clients run in a process of their own at nice 19: a laptop's browser
                 on the robot's network, whose CPU is not the daemon's)
    cpu-starve   two busy processes competing for the 2 cores, 10-30 s
    sigstop      SIGSTOP for 1.2-2x the watchdog interval, then SIGCONT
    kill9        kill -9, then a restart (only in the first 40 % of the run, so the resource
                 figures of the second half come from one process); its session files are
                 checked: every message the UDP receivers heard up to 1 s before the kill is in
                 them, and they parse (at most a cut-short last line)

Then it counts, per output, messages sent (the highest msg_seq any output saw, per process)
against received, each gap explained by an injected fault of that output, by the daemon's own
counters in /status, or unexplained; frames the daemon skipped (FRAME seq gaps), inside or
outside faults; RSS, fds and threads once a minute, with the simulated camera's frame cache
measured apart (the Rss of its named mapping in smaps: the simulator's memory, not the daemon's;
the flatness bar judges RSS less the cache); watchdog pings missed outside injected stalls; the
tracking loop's longest stall outside camera faults, and whether a probe process (5 ms sleeps) woke
late at the same moment, which makes it the machine's load. The loop-stall bar leaves out the
intervals the host's steal explains, by a strict rule (steal_explains: the steal measured on the
loop's CPU over the interval covers all of its excess over one period), and says in one line the
raw longest, the steal in it and the verdict on both. The daemon keeps its locks in WORKDIR/locks;
one that exits before READY=1 ends the run at once, its last log lines shown. It prints a table
(markdown, also WORKDIR/soak-report.md and .json) and keeps its log (--log, default
WORKDIR/soak.log; the daemon's own log, the probe's, the loop thread's run-queue samples
(runqueue.log) and soak-data.json beside it: `--analyse
--workdir DIR` reports a finished run again from them).

--short: a CI-sized run (default 1 minute, every kind of fault once, shorter faults, a 2 s
watchdog). Only loopback traffic. Exit 0 when every bar is met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from movitd.client import Receiver, session_messages  # noqa: E402
from movitd.protocol import Deframer, Frame, Hello, ProtocolError, Status, cobs_decode  # noqa: E402

OUTPUTS = ("udp-json", "udp-binary", "serial", "file")
# a process of its own that sleeps 5 ms at a time and writes down every wake-up more than 20 ms late:
# a loop stall at the same moment is the machine's (other processes had the cores), not the daemon's
PROBE = """import sys, time
out = open(sys.argv[1], "a", buffering=1)
while True:
    t = time.monotonic()
    time.sleep(0.005)
    late = time.monotonic() - t - 0.005
    if late > 0.020:
        out.write(f"{time.monotonic():.3f} {late * 1e3:.1f}\\n")
"""
# which injected fault can explain a lost message on which output
EXPLAINS = {"udp-json": {"udp-gone:udp-json"}, "udp-binary": {"udp-gone:udp-binary"},
            "serial": {"pty-gone"}, "file": {"disk-full"}}
CAMERA_FAULTS = {"camera-stall", "camera-gone"}
STALLS = CAMERA_FAULTS | {"sigstop", "kill9"}  # the loop is meant to stop during these
TRANSIENT_THREADS = ("movitd-acquire", "synthetic-cache")  # Soak.transient_threads


def now() -> float:
    return time.monotonic()


class Log:
    """The soak's log: every event with its monotonic time and the wall clock."""

    def __init__(self, path: Path):
        self.path = path
        self._f = open(path, "a", buffering=1)
        self._lock = threading.Lock()

    def __call__(self, text: str) -> None:
        line = f"{time.strftime('%H:%M:%S')} {now():.3f} {text}"
        with self._lock:
            self._f.write(line + "\n")
        print(line, flush=True)


@dataclass
class Fault:
    kind: str
    start: float
    end: float | None = None
    detail: str = ""

    def overlaps(self, a: float, b: float, margin: float = 0.0) -> bool:
        end = self.end if self.end is not None else now()
        return self.start - margin <= b and a <= end + margin


@dataclass
class Got:
    """One accepted message on one output."""

    t: float
    msg_seq: int
    cls: str
    seq: int | None = None
    t_ns: int | None = None  # t_capture_ns of a FRAME, t_sent_ns of the others
    state: str | None = None
    latency_us: int | None = None


@dataclass
class Sched:
    """One daemon process's samples from runqueue.log: its main thread's (the loop's) CPU and run-queue ns,
    the CPU it was on, each CPU's steal ticks, and every other thread's (times, CPU, run-queue)."""

    ts: list[float] = field(default_factory=list)
    run: list[int] = field(default_factory=list)
    wait: list[int] = field(default_factory=list)
    cpu: list[int] = field(default_factory=list)
    steal: list[list[int]] = field(default_factory=list)
    majflt: list[list[int]] = field(default_factory=list)  # the loop thread's and the process's, so far
    threads: dict[str, tuple[list[float], list[int], list[int]]] = field(default_factory=dict)

    @staticmethod
    def between(ts: list[float], wait: list[int], run: list[int], a: float, b: float) -> tuple[float, float] | None:
        """(run-queue wait, CPU) in seconds over [a, b], from the samples just outside it."""
        i = bisect.bisect_right(ts, a) - 1
        j = bisect.bisect_left(ts, b)
        if i < 0 or j >= len(ts):
            return None
        return (wait[j] - wait[i]) / 1e9, (run[j] - run[i]) / 1e9


# --- the outputs' far ends ------------------------------------------------------------------------

class UdpReceiver:
    def __init__(self, name: str, port: int, log: Log):
        self.name, self.port, self.log = name, port, log
        self.rx = Receiver()
        self.got: list[Got] = []
        self.sock: socket.socket | None = None
        self._gone = threading.Event()
        self._stop = threading.Event()
        self._open()
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def _open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)  # a starved reader must not overflow
        s.bind(("127.0.0.1", self.port))
        s.settimeout(0.1)
        self.sock = s

    def gone(self, seconds: float) -> None:
        self._gone.set()
        time.sleep(seconds)
        self._gone.clear()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._gone.is_set():
                if self.sock is not None:
                    self.sock.close()
                    self.sock = None
                time.sleep(0.02)
                continue
            if self.sock is None:
                self._open()
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            except OSError:
                continue
            record(self, data)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2)


class SerialReceiver:
    """The receiving end of the socat pair; reopens it when the pair is made again."""

    def __init__(self, path: Path, log: Log):
        self.name, self.path, self.log = "serial", path, log
        self.rx = Receiver()
        self.got: list[Got] = []
        self.cobs_errors = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="serial-rx", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        import termios
        import tty
        while not self._stop.is_set():
            try:
                fd = os.open(self.path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError:
                time.sleep(0.05)
                continue
            try:
                tty.setraw(fd)
            except termios.error:
                pass
            deframer = Deframer()
            try:
                while not self._stop.is_set():
                    import select
                    r, _, _ = select.select([fd], [], [], 0.1)
                    if not r:
                        continue
                    data = os.read(fd, 65536)
                    if not data:
                        break  # the other side closed: socat went away
                    for frame in deframer.feed(data):
                        try:
                            message = cobs_decode(frame)
                        except ProtocolError:
                            self.cobs_errors += 1
                            continue
                        record(self, message)
            except OSError:
                pass  # EIO: the pty pair is gone
            finally:
                os.close(fd)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2)


def record(receiver, data: bytes) -> None:
    got = receiver.rx.feed(data)
    if got is None:
        return
    m = got.message
    if isinstance(m, Frame):
        receiver.got.append(Got(now(), m.msg_seq, "FRAME", m.seq, m.t_capture_ns, latency_us=m.send_latency_us))
    else:
        receiver.got.append(Got(now(), m.msg_seq, type(m).__name__.upper(), t_ns=getattr(m, "t_sent_ns", None),
                                state=getattr(m, "state", None)))


class NotifyListener:
    """The NOTIFY_SOCKET systemd would listen on."""

    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="notify", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            fields = dict(line.split("=", 1) for line in data.decode(errors="replace").splitlines() if "=" in line)
            self.messages.append((now(), fields))

    def times(self, key: str) -> list[float]:
        return [t for t, m in self.messages if key in m]

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(2)


# --- the daemon ----------------------------------------------------------------------------------

class Daemon:
    """`python -m movitd run` as systemd would run it (NOTIFY_SOCKET, WATCHDOG_USEC)."""

    def __init__(self, config: Path, notify: Path, watchdog_s: float, log_path: Path, log: Log, sessions: Path):
        self.config, self.notify, self.watchdog_s, self.log_path, self.log = config, notify, watchdog_s, log_path, log
        self.sessions = sessions
        self.proc: subprocess.Popen | None = None
        self.processes: list[dict] = []  # pid, start, end, how it ended

    def start(self) -> None:
        env = {**os.environ, "NOTIFY_SOCKET": str(self.notify), "WATCHDOG_USEC": str(int(self.watchdog_s * 1e6)),
               "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])}
        out = open(self.log_path, "a")
        out.write(f"=== soak: starting the daemon at monotonic {now():.3f} ===\n")
        out.flush()
        self.log_offset = self.log_path.stat().st_size  # where this start's lines begin
        # its locks in the soak's own folder: a soak beside another (or beside the test suite) must not
        # meet their locks on a reused pty number or port
        self.proc = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", str(self.config),
                                      "--lock-dir", str(self.config.parent / "locks")],
                                     env=env, stdout=out, stderr=subprocess.STDOUT, cwd=REPO)
        out.close()
        self.processes.append({"pid": self.proc.pid, "start": now(), "end": None, "ended": None,
                               "files_before": {p.name for p in self.sessions.glob("*.ndjson")}})
        self.log(f"daemon started: pid {self.proc.pid}")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def kill9(self) -> float:
        t = now()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self.processes[-1].update(end=t, ended="kill -9")
        return t

    def stop(self) -> int | None:
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else None
        self.proc.send_signal(signal.SIGCONT)
        self.proc.terminate()
        try:
            code = self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(10)
        self.processes[-1].update(end=now(), ended=f"SIGTERM, exit {code}")
        return code

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log_tail(self, lines: int = 15) -> str:
        """The last lines this start of the daemon wrote (its stderr and stdout)."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(self.log_offset)
                text = f.read().decode(errors="replace")
        except (OSError, AttributeError):
            return "(no log)"
        return "\n".join(text.splitlines()[-lines:]) or "(nothing)"

    def process_at(self, t: float) -> int | None:
        for i, p in enumerate(self.processes):
            if p["start"] <= t and (p["end"] is None or t <= p["end"] + 0.5):
                return i
        return None


# the simulated camera's frame cache, by the name its memfd mapping carries in smaps (camera/synthetic.py's
# CACHE_NAME): the simulator's memory, which a Pi camera does not take, measured and reported apart
FRAME_CACHE_MAPPING = "/memfd:movitd-synthetic-frame-cache"


def frame_cache_mb(smaps: str) -> float:
    """The resident size of the simulator's frame-cache mappings in a /proc/PID/smaps text, MB."""
    kb, in_cache = 0, False
    for line in smaps.splitlines():
        head = line.split(maxsplit=5)
        if len(head) >= 5 and "-" in head[0] and not head[0].endswith(":"):  # a mapping's first line
            in_cache = len(head) == 6 and head[5].startswith(FRAME_CACHE_MAPPING)
        elif in_cache and line.startswith("Rss:"):
            kb += int(line.split()[1])
    return kb / 1024


def proc_sample(pid: int) -> dict:
    """RSS (all of it), the simulator's frame cache in it, the daemon's own (RSS less the cache), fds, threads."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
        rss = int(fields["VmRSS"].split()[0]) / 1024
        cache = frame_cache_mb(Path(f"/proc/{pid}/smaps").read_text())
        return {"rss_mb": rss, "cache_mb": cache, "daemon_mb": rss - cache,
                "rss_anon_mb": int(fields["RssAnon"].split()[0]) / 1024, "threads": int(fields["Threads"]),
                "fds": len(os.listdir(f"/proc/{pid}/fd"))}
    except (OSError, KeyError, ValueError):
        return {}


# --- the HTTP faults' clients -----------------------------------------------------------------------
# On the robot these are a laptop's browser on the network: their CPU is not the Pi's. Here they share
# the daemon's two cores, so they run in a process of their own at nice 19, and what the daemon's loop
# loses to a flood is the server's doing, not the clients'. (In this process, at the daemon's priority,
# 8 clients asking back to back took the core from the loop: 30 frames skipped in 15 s with the daemon
# and the clients on one CPU, 1 with the clients at nice 19, the server answering as many requests.)
HTTP_NICE = 19
BAD_REQUESTS = [b"\x00\xff\xfe garbage\r\n\r\n", b"GET / HTTP/9.9\r\n\r\n", b"POST /status HTTP/1.1\r\n\r\n",
                b"GET /" + b"a" * 100_000 + b" HTTP/1.1\r\n\r\n", b"GET /status HTTP/1.1\r\n" + b"X: y\r\n" * 5000,
                b"GET /status HTTP/1.1\r\nHost", b"\r\n\r\n", b"GET /../../etc/passwd HTTP/1.0\r\n\r\n",
                b"GET /status?token=%ff%00 HTTP/1.1\r\n\r\n", b"HEAD /view.jpg HTTP/1.1\r\n\r\n"]


def http_fault(kind: str, port: int, seconds: float, seed: int = 0, clients: int = 8, nice: int = HTTP_NICE) -> dict:
    """One HTTP fault (flood, hold, bad) from a child process at `nice`; what its clients got."""
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--http-client", kind, "--port", str(port),
                        "--seconds", str(seconds), "--seed", str(seed), "--clients", str(clients), "--nice", str(nice)],
                       capture_output=True, text=True, timeout=seconds + 120)
    try:
        return json.loads(p.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"client_failed": p.returncode, "stderr": p.stderr[-500:]}


def http_client_main(kind: str, port: int, seconds: float, seed: int, clients: int, nice: int) -> dict:
    """The child's side of http_fault."""
    os.nice(nice)
    counts: collections.Counter = collections.Counter()
    if kind == "flood":  # clients asking /status back to back
        end = now() + seconds

        def client():
            while now() < end:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=5) as r:
                        r.read()
                        counts[r.status] += 1
                except urllib.error.HTTPError as e:
                    counts[e.code] += 1
                except OSError as e:
                    counts[type(e).__name__] += 1

        threads = [threading.Thread(target=client, daemon=True) for _ in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(seconds + 15)
    elif kind == "hold":  # connections that ask for the live view and never read
        socks = []
        for _ in range(70):
            try:
                c = socket.create_connection(("127.0.0.1", port), timeout=2)
                c.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                c.sendall(b"GET /view.jpg HTTP/1.1\r\nHost: soak\r\n\r\n")
                socks.append(c)
            except OSError:
                break
        time.sleep(seconds)
        for c in socks:
            c.close()
        counts["connected"] = len(socks)
    elif kind == "bad":  # malformed requests, half of them half-closed
        rng = random.Random(seed)
        for _ in range(5):
            for req in BAD_REQUESTS:
                try:
                    with socket.create_connection(("127.0.0.1", port), timeout=3) as c:
                        try:
                            c.sendall(req)
                        except OSError:
                            pass
                        c.shutdown(socket.SHUT_WR) if rng.random() < 0.5 else None
                        head = c.recv(64)
                        counts[head.split(b"\r\n")[0].decode(errors="replace")[:40] or "closed"] += 1
                except OSError as e:
                    counts[type(e).__name__] += 1
    return {str(k): v for k, v in counts.items()}


# --- the soak ------------------------------------------------------------------------------------

class Soak:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.rng = random.Random(args.seed)
        self.short = args.short
        self.seconds = args.minutes * 60
        self.work = Path(args.workdir or tempfile.mkdtemp(prefix="movitd-soak-"))
        self.work.mkdir(parents=True, exist_ok=True)
        self.log = Log(Path(args.log) if args.log else self.work / "soak.log")
        self.watchdog_s = 3.0 if self.short else 5.0
        self.faults: list[Fault] = []
        self.faults_lock = threading.Lock()
        self.busy: set[str] = set()
        self.kills: list[dict] = []
        self.polls: list[tuple[float, dict | None]] = []
        self.thread_ids: dict[str, str] = {}  # the daemon's kernel thread ids -> Python thread names (/status)
        self.poll_failures: list[tuple[float, str]] = []
        self.samples: list[dict] = []
        self.poll_lock = threading.Lock()  # the sampler counts fds with no poll of ours connected
        self.notes: list[str] = []
        self.mounted = False
        self.socat: subprocess.Popen | None = None
        self.t0 = self.t_end = now()
        self.healthy_at_end = "not reached"
        self.settled_rule = not getattr(args, "as_sampled", False)
        self.exit_code: int | None = None

    # set-up

    def free_port(self, kind: int) -> int:
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    def setup(self) -> None:
        w = self.work
        self.sessions = w / "sessions"
        self.sessions.mkdir(exist_ok=True)
        if os.geteuid() == 0:
            size = "32m" if self.short else "512m"
            p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(self.sessions)],
                               capture_output=True, text=True)
            self.mounted = p.returncode == 0
            if not self.mounted:
                self.notes.append(f"no tmpfs for the session files ({p.stderr.strip()}): disk-full not injected")
        else:
            self.notes.append("not root: no tmpfs for the session files, disk-full not injected")
        self.faults_file = w / "camera-faults"
        self.pty_daemon, self.pty_rx = w / "ttyDaemon", w / "ttyReceiver"
        self.ports = {"udp-json": self.free_port(socket.SOCK_DGRAM), "udp-binary": self.free_port(socket.SOCK_DGRAM)}
        self.health_port = self.free_port(socket.SOCK_STREAM)
        self.config = w / "movitd.yaml"
        self.good_config = self.config_text(gain=6.0)
        self.config.write_text(self.good_config)
        self.start_socat()
        self.probe = subprocess.Popen([sys.executable, "-c", PROBE, str(w / "probe.log")])
        self.receivers = {name: UdpReceiver(name, port, self.log) for name, port in self.ports.items()}
        self.receivers["serial"] = SerialReceiver(self.pty_rx, self.log)
        self.notify = NotifyListener(w / "notify")
        self.daemon = Daemon(self.config, w / "notify", self.watchdog_s, w / "daemon.log", self.log, self.sessions)
        self.commit = git_commit()  # at the start: the tree may be committed to while the run goes on
        self.log(f"soak: {self.args.minutes:g} min, seed {self.args.seed}, work {w}, watchdog {self.watchdog_s:g} s, "
                 f"health :{self.health_port}, udp {self.ports}, commit {self.commit}")

    def config_text(self, gain: float) -> str:
        return f"""# bench/soak.py
camera:
  backend: synthetic
  mode: [640, 480]
  fps: 40
  gain: {gain}
  timeout_s: 2.0
  synthetic: {{seed: 1, illumination: 0.35, background: cluttered, cache_mb: 48, faults_file: {self.faults_file}}}
markers:
  reference: {{id: 0, size_mm: 60}}
outputs:
  - {{type: udp, host: 127.0.0.1, port: {self.ports['udp-json']}, format: json}}
  - {{type: udp, host: 127.0.0.1, port: {self.ports['udp-binary']}, format: binary}}
  - {{type: serial, port: {self.pty_daemon}, baud: 115200}}
  - {{type: file, path: {self.sessions}, rotate_mb: 16}}
status: {{interval_s: 5}}
health: {{enabled: true, bind: 127.0.0.1, port: {self.health_port}}}
"""

    def start_socat(self) -> None:
        self.socat = subprocess.Popen(["socat", f"pty,raw,echo=0,link={self.pty_daemon}",
                                       f"pty,raw,echo=0,link={self.pty_rx}"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        end = now() + 5
        while not (self.pty_daemon.exists() and self.pty_rx.exists()) and now() < end:
            time.sleep(0.01)

    # faults

    def fault(self, kind: str, detail: str = "") -> Fault:
        f = Fault(kind, now(), detail=detail)
        with self.faults_lock:
            self.faults.append(f)
        self.log(f"fault {kind} begins {detail}")
        return f

    def done(self, f: Fault, detail: str = "") -> None:
        f.end = now()
        if detail:
            f.detail = f"{f.detail} {detail}".strip()
        self.log(f"fault {f.kind} ends after {f.end - f.start:.1f} s {detail}")

    def camera_deadline(self, kind: str, until: float) -> None:
        with self.faults_lock:
            text = self.faults_file.read_text() if self.faults_file.exists() else ""
            lines = {k: v for k, v in (line.split() for line in text.splitlines() if line.strip())}
            lines[kind] = f"{until:.3f}"
            tmp = self.faults_file.with_suffix(".tmp")
            tmp.write_text("".join(f"{k} {v}\n" for k, v in lines.items()))
            os.replace(tmp, self.faults_file)

    def d(self, lo: float, hi: float, short: tuple[float, float]) -> float:
        a, b = short if self.short else (lo, hi)
        return self.rng.uniform(a, b)

    def camera_fault(self, kind: str, deadline: str, seconds: float) -> None:
        f = self.fault(kind, f"{seconds:.1f} s")
        self.camera_deadline(deadline, now() + seconds)
        time.sleep(seconds)
        self.done(f)

    def f_camera_stall(self):
        self.camera_fault("camera-stall", "stall_until", self.d(0.5, 5, (0.5, 2)))

    def f_camera_gone(self):
        self.camera_fault("camera-gone", "gone_until", self.d(10, 30, (3, 5)))

    def f_pty_gone(self):
        s = self.d(2, 15, (1, 3))
        f = self.fault("pty-gone", f"{s:.1f} s")
        self.socat.terminate()
        self.socat.wait(5)
        time.sleep(s)
        self.start_socat()
        self.done(f)

    def f_udp_gone(self):
        name = self.rng.choice(["udp-json", "udp-binary"])
        s = self.d(2, 15, (1, 3))
        f = self.fault(f"udp-gone:{name}", f"{s:.1f} s")
        self.receivers[name].gone(s)
        self.done(f)

    def f_disk_full(self):
        if not self.mounted:
            return
        s = self.d(5, 20, (1, 3))
        f = self.fault("disk-full", f"{s:.1f} s")
        filler = self.sessions / "filler"
        try:
            with open(filler, "wb") as out:
                block = b"\0" * (1 << 20)
                while True:
                    try:
                        out.write(block)
                        out.flush()
                    except OSError:
                        break
                for size in (65536, 4096, 512, 64, 1):  # every last byte: a line must not fit
                    try:
                        while True:
                            out.write(b"\0" * size)
                            out.flush()
                    except OSError:
                        continue
        except OSError:
            pass
        time.sleep(s)
        filler.unlink()
        self.done(f)

    def f_sighup_good(self):
        gain = self.rng.choice([5.0, 6.0, 7.0])
        f = self.fault("sighup-good", f"gain {gain}")
        self.config.write_text(self.config_text(gain))
        self.daemon.signal(signal.SIGHUP)
        time.sleep(3)
        self.done(f)

    def f_sighup_bad(self):
        f = self.fault("sighup-bad", "camera.fsp: a typo")
        good = self.config.read_text()
        self.config.write_text(good.replace("  fps: 40", "  fsp: 40"))
        self.daemon.signal(signal.SIGHUP)
        time.sleep(2)  # the loop reads it at its next turn
        self.config.write_text(good)
        self.done(f)

    def f_http_hold(self):
        s = self.d(10, 30, (2, 4))
        f = self.fault("http-hold", f"70 connections for {s:.1f} s")
        result = http_fault("hold", self.health_port, s)
        self.done(f, f"({result.get('connected', 0)} connected)")

    def f_http_flood(self):
        s = self.d(5, 15, (1, 3))
        f = self.fault("http-flood", f"8 clients for {s:.1f} s")
        self.done(f, json.dumps(http_fault("flood", self.health_port, s)))

    def f_http_bad(self):
        f = self.fault("http-bad")
        self.done(f, json.dumps(http_fault("bad", self.health_port, 0.0, seed=self.rng.randrange(1 << 30))))

    def f_cpu_starve(self):
        s = self.d(10, 30, (2, 4))
        f = self.fault("cpu-starve", f"2 busy processes for {s:.1f} s")
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
        time.sleep(s)
        for h in hogs:
            h.kill()
            h.wait()
        self.done(f)

    def f_sigstop(self):
        s = self.watchdog_s * self.rng.uniform(1.2, 2.0)
        f = self.fault("sigstop", f"{s:.1f} s (watchdog {self.watchdog_s:g} s)")
        self.daemon.signal(signal.SIGSTOP)
        time.sleep(s)
        self.daemon.signal(signal.SIGCONT)
        self.done(f)

    def f_kill9(self):
        f = self.fault("kill9")
        process = len(self.daemon.processes) - 1
        t_kill = self.daemon.kill9()
        time.sleep(1.0)  # what was in flight is read before the next process speaks
        self.kills.append({"t": t_kill, "process": process})
        self.daemon.start()
        if not self.wait_ready(len(self.notify.times("READY")) + 1, 60):
            self.log(self.not_ready(60))
        self.done(f, f"pid now {self.daemon.pid}")

    KINDS = {"camera-stall": (f_camera_stall, {"camera"}), "camera-gone": (f_camera_gone, {"camera"}),
             "pty-gone": (f_pty_gone, {"pty"}), "udp-gone": (f_udp_gone, {"udp"}),
             "disk-full": (f_disk_full, {"disk"}), "sighup-good": (f_sighup_good, {"process"}),
             "sighup-bad": (f_sighup_bad, {"process"}), "http-hold": (f_http_hold, {"http-hold"}),
             "http-flood": (f_http_flood, {"http-flood"}), "http-bad": (f_http_bad, {"http-bad"}),
             "cpu-starve": (f_cpu_starve, {"cpu"}), "sigstop": (f_sigstop, {"process"}),
             "kill9": (f_kill9, {"process", "disk"})}

    def launch(self, kind: str) -> bool:
        fn, needs = self.KINDS[kind]
        with self.faults_lock:
            if needs & self.busy:
                return False
            self.busy |= needs

        def run():
            try:
                fn(self)
            except Exception as e:  # a broken injector is the soak's bug: said, and the run goes on
                self.log(f"injector {kind} failed: {e!r}")
            finally:
                with self.faults_lock:
                    self.busy -= needs

        threading.Thread(target=run, name=kind, daemon=True).start()
        return True

    def schedule(self, t0: float) -> None:
        """Faults until the last stretch of the run, which stays quiet for the end-of-run check."""
        quiet = 15 if self.short else 120
        stop_at = t0 + self.seconds - quiet
        kill_until = t0 + 0.4 * self.seconds
        kinds = list(self.KINDS)
        first_round = kinds[:]
        self.rng.shuffle(first_round)  # every kind at least once
        gap = (self.seconds - quiet - 10) / len(kinds) if self.short else None
        while now() < stop_at:
            wait = gap if self.short else self.rng.uniform(5, 45)
            time.sleep(min(wait, max(0.0, stop_at - now())))
            if now() >= stop_at:
                break
            pool = first_round if first_round else kinds
            choices = [k for k in pool if k != "kill9" or now() < kill_until]
            if not choices:
                first_round.clear()
                continue
            kind = choices[0] if first_round else self.rng.choice(choices)
            if self.launch(kind) and first_round and kind in first_round:
                first_round.remove(kind)
            elif first_round and kind in first_round:  # busy: it goes to the back of the round
                first_round.remove(kind)
                first_round.append(kind)

    # watching

    def wait_ready(self, n: int, timeout: float) -> bool:
        """READY=1 number n within timeout; False at once when the daemon exits first (say why: not_ready())."""
        end = now() + timeout
        while len(self.notify.times("READY")) < n and now() < end:
            if not self.daemon.alive():
                return len(self.notify.times("READY")) >= n
            time.sleep(0.05)
        return len(self.notify.times("READY")) >= n

    def not_ready(self, timeout: float) -> str:
        """Why a start never said READY=1, with the daemon's own last lines."""
        code = self.daemon.proc.poll() if self.daemon.proc is not None else None
        why = (f"the daemon exited with code {code} before READY=1" if code is not None
               else f"the daemon never said READY=1 in {timeout:g} s")
        return f"{why}; its last lines ({self.daemon.log_path}):\n{self.daemon.log_tail()}"

    def poll(self, stop: threading.Event) -> None:
        while not stop.wait(1.0):
            t = now()
            try:
                with self.poll_lock, urllib.request.urlopen(f"http://127.0.0.1:{self.health_port}/status",
                                                            timeout=3) as r:
                    doc = json.loads(r.read())
            except (OSError, ValueError) as e:
                self.poll_failures.append((t, type(e).__name__))
                continue
            self.thread_ids.update(doc.get("thread_ids") or {})  # which kernel thread is which, for runqueue.log
            self.polls.append((t, {"state": doc.get("state"), "camera": doc.get("camera", {}).get("state"),
                                   "skipped": doc.get("camera", {}).get("skipped_frames"),
                                   "sinks": {k: (v["sent"], v["failed"], v["dropped"])
                                             for k, v in (doc.get("sinks") or {}).items()}}))

    NOISY = ("http", "pty-gone", "cpu-starve", "sighup", "kill9", "camera-gone", "sigstop", "disk-full")

    def sample(self, stop: threading.Event, t0: float) -> None:
        """Once a minute, at a moment no fault that opens or closes fds or threads is under way (<= 40 s later)."""
        interval = 15.0 if self.short else 60.0
        due = now()
        while True:
            while now() < due + 40 and (any(f.kind.startswith(self.NOISY) and f.overlaps(now() - 5, now())
                                            for f in self.faults) or not self.camera_settled(now())):
                if stop.wait(1.0):
                    return
            active = sorted({f.kind for f in self.faults if f.overlaps(now() - 5, now())})
            with self.poll_lock:
                time.sleep(0.2)  # the daemon closes its side of our last poll
                s = {"t": now(), "minute": round((now() - t0) / 60), "pid": self.daemon.pid,
                     "load": os.getloadavg()[0], **proc_sample(self.daemon.pid), "during": active,
                     **self.transient_threads()}
            self.samples.append(s)
            self.log(f"sample {json.dumps(s)}")
            due = max(due + interval, now() + interval / 2)
            if stop.wait(max(0.0, due - now())):
                return

    def camera_settled(self, t: float) -> bool:
        """The camera streamed for the last 5 s by /status (polled every second). A camera back from a fault
        reopens after the daemon's back-off, not when the fault ends, and the simulated one then renders its
        frame cache: memory a Pi camera never takes, not a leak."""
        recent = [(tp, p) for tp, p in self.polls if t - 6.0 <= tp <= t and p is not None]
        return bool(recent) and all(p.get("camera") == "streaming" for _, p in recent)

    def runqueue(self, stop: threading.Event) -> None:
        """Every 20 ms, from /proc: each of the daemon's threads' CPU time and time spent runnable but waiting
        for a CPU (schedstat), the CPU its main thread (the tracking loop) is on, and each CPU's steal time (the
        hypervisor running something else on this VM's virtual CPU). A stall the loop spent on the run queue is
        the machine's load, one its CPU spent stolen is the host's; one it spent off both (the GIL, a lock, I/O,
        a frame not delivered) or running is the daemon's own. Line: `t pid run wait cpu=C steal=S0,S1 tid:run:wait
        ...` (ns; steal in /proc/stat's 10 ms ticks), with `mf=LOOP,PROCESS` the major page faults so far
        (a page read back from disk: code or a file evicted while unused, waited for with the GIL held)."""
        fds: dict[int, int] = {}  # tid -> its schedstat, kept open and read again from offset 0 (cheap)
        seen_pid, scanned, stat_fd = None, 0.0, os.open("/proc/stat", os.O_RDONLY)
        loop_stat: int | None = None
        proc_stat: int | None = None

        def close_all() -> None:
            for fd in [*fds.values(), *(x for x in (loop_stat, proc_stat) if x is not None)]:
                os.close(fd)
            fds.clear()
        try:
            with open(self.work / "runqueue.log", "a", buffering=1 << 16) as out:
                while not stop.wait(0.02):
                    pid = self.daemon.pid
                    try:
                        if pid != seen_pid or loop_stat is None:
                            close_all()
                            loop_stat, proc_stat, seen_pid = None, None, pid
                            proc_stat = os.open(f"/proc/{pid}/stat", os.O_RDONLY)
                            loop_stat = os.open(f"/proc/{pid}/task/{pid}/stat", os.O_RDONLY)
                        if now() - scanned > 0.5:  # threads come and go (the cache filler, the sweep)
                            scanned = now()
                            tids = {int(t) for t in os.listdir(f"/proc/{pid}/task")}
                            for tid in set(fds) - tids:
                                os.close(fds.pop(tid))
                            for tid in tids - set(fds):
                                fds[tid] = os.open(f"/proc/{pid}/task/{tid}/schedstat", os.O_RDONLY)
                        t = now()
                        steal = [line.split()[8] for line in os.pread(stat_fd, 1 << 14, 0).decode().splitlines()
                                 if line.startswith("cpu") and line[3:4].isdigit()]
                        loop = os.pread(loop_stat, 4096, 0).decode().rsplit(")", 1)[1].split()
                        cpu, loop_majflt = loop[36], loop[9]  # fields 39 and 12 of stat(5)
                        majflt = os.pread(proc_stat, 4096, 0).decode().rsplit(")", 1)[1].split()[9]
                        threads = {tid: os.pread(fd, 256, 0).split()[:2] for tid, fd in fds.items()}
                    except (OSError, ValueError, IndexError):
                        seen_pid = None if not Path(f"/proc/{pid}").exists() else seen_pid
                        scanned = 0.0
                        continue
                    if pid not in threads:
                        continue
                    run, wait = (int(x) for x in threads[pid])
                    out.write(f"{t:.4f} {pid} {run} {wait} cpu={cpu} steal={','.join(steal)} mf={loop_majflt},{majflt} "
                              + " ".join(f"{tid}:{int(r)}:{int(w)}" for tid, (r, w) in threads.items() if tid != pid)
                              + "\n")
        finally:
            close_all()
            os.close(stat_fd)

    def transient_threads(self) -> dict:
        """Threads that come and go by design, by name from /status, with /proc's count at the same moment.

        The acquisition's sweep (movitd-acquire) runs while a limb is lost and ends after 1 s idle; the
        simulator's cache filler (synthetic-cache) runs after each camera open until the cache is full.
        `threads_steady` is /proc's count without them: the flatness bar's figure (a leak of any other
        thread, or of these, shows in it or in their own count)."""
        for _ in range(3):
            before = proc_sample(self.daemon.pid).get("threads")
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.health_port}/status", timeout=3) as r:
                    names = json.loads(r.read()).get("threads") or {}
            except (OSError, ValueError):
                return {}
            after = proc_sample(self.daemon.pid).get("threads")
            if before is not None and before == after:
                transient = {k: names.get(k, 0) for k in TRANSIENT_THREADS}
                return {"threads_transient": transient, "threads_steady": after - sum(transient.values())}
        return {}

    # the run

    def run(self) -> int:
        self.setup()
        stop = threading.Event()
        try:
            self.daemon.start()
            if not self.wait_ready(1, 120):
                self.log(self.not_ready(120))
                self.unmount()
                return 1
            t0 = now()
            self.t0 = t0
            watchers = [threading.Thread(target=self.poll, args=(stop,), daemon=True),
                        threading.Thread(target=self.sample, args=(stop, t0), daemon=True),
                        threading.Thread(target=self.runqueue, args=(stop,), daemon=True)]
            for w in watchers:
                w.start()
            sched = threading.Thread(target=self.schedule, args=(t0,), daemon=True)
            sched.start()
            while now() < t0 + self.seconds:
                time.sleep(0.5)
                if not self.daemon.alive() and not any(f.kind == "kill9" and f.end is None for f in self.faults):
                    self.log(f"the daemon died by itself: exit {self.daemon.proc.returncode}; its last lines:\n"
                             f"{self.daemon.log_tail()}")
                    self.notes.append(f"the daemon died by itself (exit {self.daemon.proc.returncode})")
                    self.daemon.processes[-1].update(end=now(), ended=f"died, exit {self.daemon.proc.returncode}")
                    self.daemon.start()
            sched.join(60)
            self.t_end = now()
            self.healthy_at_end = self.healthz()
            stop.set()
            for w in watchers:
                w.join(5)
            self.exit_code = self.daemon.stop()
            time.sleep(2.0)  # the serial queue and the receivers catch up
        finally:
            stop.set()
            self.daemon.stop()
            for r in getattr(self, "receivers", {}).values():
                r.stop()
            if getattr(self, "notify", None):
                self.notify.stop()
            if self.socat is not None:
                self.socat.terminate()
            if getattr(self, "probe", None) is not None:
                self.probe.kill()
        self.collect()
        if self.mounted:
            self.keep_files()
        self.unmount()
        self.save()
        return self.report()

    def unmount(self) -> None:
        """The session tmpfs goes, however the run ends (a mount left behind outlives the work folder)."""
        if self.mounted and not getattr(self, "unmounted", False):
            subprocess.run(["umount", str(self.sessions)], capture_output=True)
            self.unmounted = True  # `mounted` stays: the report says the run had its tmpfs

    def keep_files(self) -> None:
        """The session files outlive the tmpfs: copied beside the log."""
        dest = self.work / "sessions-kept"
        dest.mkdir(exist_ok=True)
        for p in self.sessions.glob("*.ndjson"):
            shutil.copy2(p, dest / p.name)

    def healthz(self) -> str:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.health_port}/healthz", timeout=5) as r:
                return f"{r.status} {r.read().decode().strip()[:60]}"
        except urllib.error.HTTPError as e:
            return f"{e.code} {e.read().decode().strip()[:80]}"
        except OSError as e:
            return f"no answer ({e})"

    # analysis

    def file_messages(self) -> tuple[list[Got], Receiver]:
        rx = Receiver()
        got: list[Got] = []
        # parts and sessions in the order they were written: by the time of their first message
        by_start = []
        for p in self.session_files():
            first = next(iter(session_messages(p, Receiver())), None)
            by_start.append((message_time(first.message) if first else 0.0, p.name, p))
        for _, _, p in sorted(by_start):
            for g in session_messages(p, rx):
                m = g.message
                t = message_time(m)
                got.append(Got(t, m.msg_seq, type(m).__name__.upper(), m.seq if isinstance(m, Frame) else None,
                               int(t * 1e9), state=getattr(m, "state", None)))
        return got, rx

    def session_files(self) -> list[Path]:
        kept = self.work / "sessions-kept"
        return sorted((kept if kept.exists() else self.sessions).glob("*.ndjson"))

    def counted_by_daemon(self, output: str, a: float, b: float) -> int:
        """failed + dropped of that sink in /status, between the polls around [a, b]."""
        key = {"udp-json": f"udp 127.0.0.1:{self.ports['udp-json']} ",
               "udp-binary": f"udp 127.0.0.1:{self.ports['udp-binary']} ", "serial": "serial", "file": "file"}[output]
        before = after = None
        for t, doc in self.polls:
            for name, (sent, failed, dropped) in doc["sinks"].items():
                if not name.startswith(key):
                    continue
                if t <= a:
                    before = failed + dropped
                elif after is None and t >= b:
                    after = failed + dropped
        if before is None or after is None:
            return -1  # no poll around it (a stopped or restarted daemon)
        return max(after - before, 0) if after >= before else after  # a new session counts from 0

    # what the run saw, kept on disk before any analysis: `--analyse WORKDIR` reports it again

    SAVED = ("t0", "t_end", "healthy_at_end", "exit_code", "ports", "health_port", "watchdog_s", "seconds", "short",
             "polls", "poll_failures", "samples", "notes", "kills", "procs", "got_by_output", "rejects_by_output",
             "notify_times", "mounted", "commit", "thread_ids")

    def collect(self) -> None:
        self.commit = getattr(self, "commit", None) or git_commit()  # the run's, read at its start
        self.procs = [{**p, "files_before": sorted(p["files_before"])} for p in self.daemon.processes]
        self.got_by_output = {n: r.got for n, r in self.receivers.items()}
        self.rejects_by_output = {n: dict(r.rx.rejected) for n, r in self.receivers.items()}
        self.notify_times = {k: self.notify.times(k) for k in ("READY", "WATCHDOG", "STOPPING", "RELOADING")}

    def save(self) -> None:
        data = {k: getattr(self, k) for k in self.SAVED}
        data["got_by_output"] = {n: [list(vars(g).values()) for g in got] for n, got in self.got_by_output.items()}
        data["faults"] = [vars(f) for f in self.faults]
        data["minutes"], data["seed"] = self.args.minutes, self.args.seed
        (self.work / "soak-data.json").write_text(json.dumps(data, default=str))

    @classmethod
    def load(cls, args: argparse.Namespace) -> "Soak":
        self = cls(args)
        data = json.loads((self.work / "soak-data.json").read_text())
        for k in cls.SAVED:
            setattr(self, k, data.get(k, "unknown" if k == "commit" else None))
        self.got_by_output = {n: [Got(*g) for g in got] for n, got in data["got_by_output"].items()}
        self.faults = [Fault(**f) for f in data["faults"]]
        self.args.minutes, self.args.seed = data["minutes"], data["seed"]
        self.sessions = self.work / "sessions"
        return self

    def process_at(self, t: float) -> int | None:
        for i, p in enumerate(self.procs):
            if p["start"] <= t and (p["end"] is None or t <= p["end"] + 0.5):
                return i
        return None

    def report(self) -> int:
        out = []
        procs = self.procs
        per_output: dict[str, list[Got]] = dict(self.got_by_output)
        file_got, file_rx = self.file_messages()
        per_output["file"] = file_got
        rejects = dict(self.rejects_by_output)
        rejects["file"] = dict(file_rx.rejected)

        def proc_of(g: Got, name: str) -> int | None:
            # a receiver's time, or a session file's (the daemon's own clock: the same CLOCK_MONOTONIC)
            return self.process_at(g.t)

        # what each process sent: the highest msg_seq any output saw from it
        sent = collections.defaultdict(int)
        by_proc: dict[str, dict[int, list[Got]]] = {n: collections.defaultdict(list) for n in per_output}
        for name, got in per_output.items():
            for g in got:
                k = proc_of(g, name)
                if k is None:
                    continue
                by_proc[name][k].append(g)
                sent[k] = max(sent[k], g.msg_seq + 1)
        gaps = []
        for name in per_output:
            for k, got in by_proc[name].items():
                seen = sorted({g.msg_seq for g in got})
                t_of = {}
                for g in got:
                    t_of.setdefault(g.msg_seq, g.t)
                missing = sorted(set(range(sent[k])) - set(seen))
                for a, b in runs(missing):
                    prev = [s for s in seen if s < a]
                    nxt = [s for s in seen if s > b]
                    ta = t_of[prev[-1]] if prev else procs[k]["start"]
                    tb = t_of[nxt[0]] if nxt else (procs[k]["end"] or self.t_end)
                    gaps.append(self.explain(name, k, a, b, ta, tb))
        # sensor frames the daemon skipped, from the UDP JSON receiver's FRAMEs (in msg_seq order)
        skipped_in, skipped_out, stall_list, starve_stalls = 0, 0, [], []
        period = 1 / 40
        union = {}  # (process, msg_seq) -> FRAME, from whichever output has it
        for name in per_output:
            for k, got in by_proc[name].items():
                for g in got:
                    if g.cls == "FRAME":
                        union.setdefault((k, g.msg_seq), g)
        frames = [union[key] for key in sorted(union)]
        frame_times = sorted(g.t_ns / 1e9 for g in frames)

        def back(t: float) -> float:
            """The first frame after t (the camera reopened, the session restarted), + 5 s."""
            i = bisect.bisect_right(frame_times, t)
            return (frame_times[i] if i < len(frame_times) else self.t_end) + 5.0

        # the loop is meant to stop in these; the simulated camera, (re)opened, renders its frame cache
        # for its first seconds, which a Pi camera does not
        excused = [(f.start, back(f.end or self.t_end)) for f in self.faults
                   if f.kind in STALLS or f.kind.startswith("sighup")]
        excused += [(p["start"], back(p["start"])) for p in procs]
        last = None
        for g in frames:
            if g.t_ns / 1e9 > self.t_end:  # the daemon is being stopped
                break
            if last is not None and g.seq > last.seq:  # a new session numbers its frames from 0
                a, b = last.t_ns / 1e9, g.t_ns / 1e9
                dt = b - a
                skipped = g.seq - last.seq - 1
                starving = any(f.kind == "cpu-starve" and f.overlaps(a, b) for f in self.faults)
                if any(s <= b and a <= e for s, e in excused):
                    skipped_in += skipped
                else:
                    skipped_out += skipped
                    (starve_stalls if starving else stall_list).append((dt, b, g.seq))
            last = g
        stall_list.sort(reverse=True)
        starve_stalls.sort(reverse=True)
        # watchdog
        pings = sorted(self.notify_times["WATCHDOG"] + self.notify_times["READY"])
        misses, excused, reloads = [], [], []
        longest_reload = 0.0
        for a, b in zip(pings, pings[1:]):
            reloading = any(f.overlaps(a, b) and f.kind == "sighup-good" for f in self.faults)
            why = [f.kind for f in self.faults if f.overlaps(a, b) and f.kind in STALLS]
            if reloading and not why:
                longest_reload = max(longest_reload, b - a)
            if b - a > self.watchdog_s:
                (excused if why else reloads if reloading else misses).append((a, b, why))
        # resources
        out.append(f"# movitd soak: {self.args.minutes:g} min, commit {self.commit}, seed {self.args.seed}"
                   + ("" if self.commit == git_commit() else f" (reported by {git_commit()})"))
        out.append("")
        out.append(f"{len(procs)} daemon process(es): " + "; ".join(
            f"pid {p['pid']} {p['start'] - self.t0:+.0f}..{(p['end'] or self.t_end) - self.t0:+.0f} s ({p['ended']})"
            for p in procs))
        kinds = collections.Counter(f.kind.split(":")[0] for f in self.faults)
        out.append("faults injected: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))
        overlaps = sum(1 for i, f in enumerate(self.faults) for g in self.faults[i + 1:]
                       if g.start < (f.end or self.t_end))
        out.append(f"overlapping fault pairs: {overlaps}")
        out.append("timeline: " + "; ".join(f"{f.start - self.t0:+.0f}..{(f.end or self.t_end) - self.t0:+.0f} {f.kind}"
                                             for f in self.faults))
        out.append("")
        out.append("| output | sent (msg_seq) | received | lost | gaps | explained by a fault | by the daemon only "
                   "| unexplained | rejected |")
        out.append("|---|---|---|---|---|---|---|---|---|")
        total_sent = sum(sent.values())
        unexplained = 0
        for name in OUTPUTS:
            got_n = sum(len({g.msg_seq for g in v}) for v in by_proc[name].values())
            mine = [g for g in gaps if g["output"] == name]
            lost = sum(g["n"] for g in mine)
            by_fault = sum(1 for g in mine if g["why"] == "fault")
            by_daemon = sum(1 for g in mine if g["why"] == "daemon")
            bad = sum(1 for g in mine if g["why"] == "unexplained")
            unexplained += bad
            out.append(f"| {name} | {total_sent} | {got_n} | {lost} | {len(mine)} | {by_fault} | {by_daemon} | {bad} "
                       f"| {rejects.get(name) or 0} |")
        out.append("")
        if gaps:
            out.append("gaps (output, process, msg_seq range, messages, seconds, why):")
            for g in gaps:
                out.append(f"- {g['output']} p{g['process']} {g['a']}..{g['b']} ({g['n']}, {g['tb'] - g['ta']:.1f} s "
                           f"at {g['ta'] - self.t0:+.1f} s): {g['why']} {g['detail']}")
            out.append("")
        n_frames = sum(1 for g in frames if g.cls == "FRAME")
        out.append(f"frames tracked: {n_frames}; sensor frames skipped by the daemon: {skipped_in} during injected "
                   f"stalls and reloads (each counted to 5 s after the first frame after its end) and process starts, "
                   f"{skipped_out} outside them")
        def active(t: float) -> str:
            kinds = sorted({f.kind for f in self.faults if f.overlaps(t - 1, t)})
            return "/".join(kinds) or "no fault"

        top = ", ".join(f"{dt * 1e3:.0f} ms at {t - self.t0:+.0f} s ({active(t)})" for dt, t, _ in stall_list[:8])
        probe = self.probe_lateness()

        def machine(t: float, dt: float) -> bool:
            """The probe woke late too, within the stall (the frame at t came dt after the one before)."""
            i = bisect.bisect_left(probe, t - dt - 0.05)
            return i < len(probe) and probe[i] <= t + 0.05
        out.append(f"longest loop stall outside camera faults, SIGSTOP, kill -9, reloads and CPU starvation: "
                   f"{stall_list[0][0] * 1e3:.0f} ms = {stall_list[0][0] / period:.1f} frame periods" if stall_list else
                   "no stall measured")
        out.append(f"  the longest: {top}")
        rq = self.runqueue_samples()
        own_periods = None  # the longest stall neither the run queue nor steal explains, in frame periods
        if rq:
            def pid_at(t: float) -> int | None:
                k = self.process_at(t)
                return self.procs[k]["pid"] if k is not None else None

            def why(dt: float, t: float) -> str:
                return self.stall_cause(rq, pid_at(t), dt, t, period)
            parts = []
            for dt, t, _ in stall_list[:8]:
                pid = pid_at(t)
                w = self.loop_waits(rq, pid, t - dt, t + 0.02)
                st = self.stolen(rq, pid, t - dt, t + 0.02)
                others = self.threads_in(rq, pid, t - dt, t + 0.02)
                capture = [f"capture {c * 1e3:.0f} ms CPU, {q * 1e3:.0f} ms on the run queue"
                           for name, c, q in others if name == "capture"]
                busiest = [f"busiest other: {name} {c * 1e3:.0f} ms CPU" for name, c, q in others
                           if name != "capture"][:1]
                mf = self.page_faults(rq, pid, t - dt, t + 0.02)
                parts.append(f"{dt * 1e3:.0f} ms: " + ("no samples" if w is None else
                             f"{w[0] * 1e3:.0f} ms on the run queue, {w[1] * 1e3:.0f} ms CPU")
                             + ("" if st is None else f", its CPU stolen by the host {st * 1e3:.0f} ms")
                             + ("" if mf is None else f", major page faults {mf[0]} in the loop, {mf[1]} in the process")
                             + "".join(f", {x}" for x in capture + busiest))
            over2 = [(dt, t) for dt, t, _ in stall_list if dt >= 2 * period - 1e-4]
            causes = collections.Counter(why(dt, t) for dt, t in over2)
            own = [(dt, t) for dt, t, _ in stall_list if why(dt, t) == "own"][:1]
            out.append(f"  the tracking loop's thread in them (schedstat and /proc/stat's steal, sampled every 20 ms, "
                       f"the samples around each): " + "; ".join(parts))
            out.append(f"  intervals of >= 2 periods: {len(over2)}; the loop's CPU stolen by the host (the VM's virtual "
                       f"CPU not running) for all of the time beyond one period: {causes['steal']}; else the loop "
                       f"waiting on the run queue (runnable, no CPU free: the machine's load) for at least half of it: "
                       f"{causes['run queue']}; neither (the daemon's own): {causes['own']}")
            faulted = [(dt, t) for dt, t in over2 if (mf := self.page_faults(rq, pid_at(t), t - dt, t + 0.02))
                       and mf[1] > 0]
            total_mf = sum(sc.majflt[-1][1] - sc.majflt[0][1] for sc in rq.values() if sc.majflt)
            out.append(f"  major page faults (a page read back from disk) in the daemon over the run: {total_mf}; "
                       f"intervals of >= 2 periods with one or more in the process: {len(faulted)} of {len(over2)}")
            own_periods = own[0][0] / period if own else 0.0
            if own:
                dt, t = own[0]
                w = self.loop_waits(rq, pid_at(t), t - dt, t + 0.02)
                out.append(f"  the longest interval neither explains: {dt * 1e3:.0f} ms = "
                           f"{dt / period:.1f} frame periods at {t - self.t0:+.0f} s ({active(t)}; "
                           + ("no samples" if w is None else f"{w[0] * 1e3:.0f} ms on the run queue, "
                              f"{w[1] * 1e3:.0f} ms CPU") + ")")
            else:
                out.append("  the longest interval neither explains: none")
        verdict = self.loop_stall_verdict(stall_list, rq, period)
        out.append(verdict["line"])
        over = [s for s in stall_list if s[0] >= 2 * period - 1e-4]
        by_fault = collections.Counter(active(t) for dt, t, _ in over)
        with_probe = collections.Counter(active(t) for dt, t, _ in over if machine(t, dt))
        out.append(f"  frame intervals of >= 2 periods outside those: {len(over)} of {n_frames}; by what was "
                   f"injected then (of which the probe process, sleeping 5 ms at a time, also woke > 20 ms late: "
                   f"the machine's load): " + ", ".join(f"{k} {n} ({with_probe[k]})" for k, n in by_fault.most_common())
                   + f"; {len(probe)} late wake-ups of the probe in the run")
        if starve_stalls:
            out.append(f"longest loop stall during CPU starvation: {starve_stalls[0][0] * 1e3:.0f} ms")
        out.append(f"watchdog (WATCHDOG_USEC {self.watchdog_s:g} s): {len(pings)} pings, {len(excused)} intervals over "
                   f"it during injected stalls, {len(reloads)} during a reload (the longest interval across a reload with no stall "
                   f"{longest_reload:.1f} s), {len(misses)} outside them" +
                   ("".join(f"\n- missed {a - self.t0:+.1f}..{b - self.t0:+.1f} s ({b - a:.1f} s)" for a, b, _ in misses)))
        starve_lat = [g.latency_us for g in per_output["udp-json"] if g.latency_us is not None and any(
            f.kind == "cpu-starve" and f.overlaps(g.t, g.t) for f in self.faults)]
        ends = [f.end for f in self.faults if f.kind == "cpu-starve" and f.end]
        after = [g.latency_us for g in per_output["udp-json"] if g.latency_us is not None and any(
            e + 0.5 <= g.t <= e + 2.0 for e in ends)]
        quiet = sorted(g.latency_us for g in per_output["udp-json"] if g.latency_us is not None and not any(
            f.overlaps(g.t, g.t, margin=2.0) for f in self.faults))
        if starve_lat:
            out.append(f"send latency (capture -> sent): while the CPU was starved max {max(starve_lat) / 1e3:.1f} ms; "
                       f"0.5-2 s after it ended max {max(after, default=0) / 1e3:.1f} ms; with no fault p50 "
                       f"{quiet[len(quiet) // 2] / 1e3 if quiet else 0:.1f}, p99 "
                       f"{quiet[int(len(quiet) * 0.99)] / 1e3 if quiet else 0:.1f} ms (no backlog: frames dropped, "
                       f"not queued)")
        # kill -9 checks
        if self.kills:
            out.append("")
            out.append("| kill -9 | at | messages heard over UDP up to 1 s before it, missing from its files "
                       "| the newest line in them, heard before the kill | cut-short lines | bad lines |")
            out.append("|---|---|---|---|---|---|")
            for i, k in enumerate(self.kills):
                c = self.kill_check(k)
                out.append(f"| {i + 1} | {k['t'] - self.t0:+.1f} s | {c['missing']} | {c['lag_s']:.3f} s "
                           f"| {c['cut']} | {c['bad']} |")
        # resources
        out.append("")
        out.append("| minute | pid | RSS MB | simulator's frame cache MB | daemon MB (RSS less the cache) | fds "
                   "| threads | of them transient (acquire, cache) | steady | load | faults under way |")
        out.append("|---|---|---|---|---|---|---|---|---|---|---|")

        def mb(x) -> str:
            return "-" if x is None else f"{x:.1f}"
        for s in self.samples:
            tr = s.get("threads_transient")
            out.append(f"| {s['minute']} | {s['pid']} | {s.get('rss_mb', 0):.1f} | {mb(s.get('cache_mb'))} "
                       f"| {mb(s.get('daemon_mb'))} | {s.get('fds', '-')} | "
                       f"{s.get('threads', '-')} | "
                       f"{', '.join(str(tr.get(k, 0)) for k in TRANSIENT_THREADS) if tr else '-'} | "
                       f"{s.get('threads_steady', '-')} | {s['load']:.2f} | {', '.join(s['during']) or '-'} |")
        out.append("(memory: VmRSS, the Rss of the simulated camera's frame-cache mapping (smaps, "
                   f"{FRAME_CACHE_MAPPING}), and the difference, the daemon's own: the flatness bar uses it; threads: "
                   "/proc's count; steady: without the threads that come and go by design, named by /status at the "
                   "same moment: the flatness bar uses it)")
        flat = self.flatness()
        out.append("")
        out.append(f"resources, last half against its first sample (same process): {flat['text']}")
        fails = [f for f in self.poll_failures if not any(
            x.overlaps(f[0] - 3, f[0]) and x.kind in ("sigstop", "kill9") for x in self.faults)]
        out.append(f"/status polls: {len(self.polls)} answered, {len(self.poll_failures)} failed "
                   f"({len(fails)} outside SIGSTOP and kill -9)")
        out.append(f"at the end: /healthz {self.healthy_at_end}; the daemon stopped with exit {self.exit_code}")
        for n in self.notes:
            out.append(f"note: {n}")
        load = [s["load"] for s in self.samples]
        if load:
            out.append(f"machine load (1-min average, 2 cores, shared): min {min(load):.1f}, max {max(load):.1f}")
        summary = {"unexplained_gaps": unexplained, "gaps": len(gaps), "watchdog_misses": len(misses),
                   "watchdog_over_in_reloads": len(reloads), "longest_reload_ping_s": longest_reload,
                   "watchdog_over_in_stalls": len(excused), "pings": len(pings),
                   "loop_stall_periods": stall_list[0][0] / period if stall_list else 0.0,
                   "loop_stall_raw_steal_ms": verdict["raw_steal_ms"],
                   "loop_stall_judged_periods": verdict["judged_periods"], "loop_stall_met": verdict["met"],
                   "loop_stall_own_periods": own_periods,
                   "flat": flat["ok"], "healthy_at_end": self.healthy_at_end, "exit_code": self.exit_code,
                   "kills": [self.kill_check(k) for k in self.kills], "faults": dict(kinds),
                   "processes": len(procs), "frames": n_frames, "died": [n for n in self.notes if "died" in n],
                   "rejected": rejects, "tmpfs": bool(self.mounted), "notes": self.notes}
        (self.work / "soak-report.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
        ok = (unexplained == 0 and not misses and flat["ok"] and self.healthy_at_end.startswith("200")
              and self.exit_code == 0 and all(self.kill_check(k)["ok"] for k in self.kills)
              and verdict["met"])
        out.append(f"bars: {'all met' if ok else 'NOT all met'}")
        text = "\n".join(out)
        self.log("report\n" + text)
        (self.work / "soak-report.md").write_text(text + "\n")
        return 0 if ok else 1

    def runqueue_samples(self) -> dict[int, "Sched"]:
        """runqueue.log by pid (lines of runqueue(); a log of an older soak has only the first four fields)."""
        by: dict[int, Sched] = {}
        try:
            lines = (self.work / "runqueue.log").read_text().splitlines()
        except OSError:
            return by
        for line in lines:
            try:
                t, pid, run, wait, *rest = line.split()
                sc = by.setdefault(int(pid), Sched())
                sc.ts.append(float(t))
                sc.run.append(int(run))
                sc.wait.append(int(wait))
                if rest:
                    sc.cpu.append(int(rest[0].removeprefix("cpu=")))
                    sc.steal.append([int(x) for x in rest[1].removeprefix("steal=").split(",")])
                    if rest[2:3] and rest[2].startswith("mf="):
                        sc.majflt.append([int(x) for x in rest.pop(2).removeprefix("mf=").split(",")])
                    for item in rest[2:]:
                        tid, r, w = item.split(":")
                        th = sc.threads.setdefault(tid, ([], [], []))
                        th[0].append(float(t))
                        th[1].append(int(r))
                        th[2].append(int(w))
            except (ValueError, IndexError):
                continue
        return by

    @staticmethod
    def loop_waits(rq: dict, pid: int | None, a: float, b: float) -> tuple[float, float] | None:
        """The loop thread's (run-queue wait, CPU) in seconds over [a, b], from the samples around it."""
        if pid is None or pid not in rq:
            return None
        sc = rq[pid]
        return Sched.between(sc.ts, sc.wait, sc.run, a, b)

    # the sampler's own period (runqueue()): a window measured from the samples around an interval is at
    # most this much longer at each end; a longer one (the sampler late too) measures steal outside it
    SAMPLE_S = 0.02
    WINDOW_SLACK_S = 3 * SAMPLE_S

    def stolen(self, rq: dict, pid: int | None, a: float, b: float) -> float | None:
        """Seconds the host took the loop thread's CPU over [a, b], from the samples just around it: None when
        there are none, when they lie more than WINDOW_SLACK_S beyond [a, b] (the sampler was held up too: what
        it measured is not this interval's), or when the loop was on more than one CPU (then the least of
        them: the steal of a CPU it was not on cannot have held it up)."""
        sc = rq.get(pid) if pid is not None else None
        if sc is None or not sc.cpu:
            return None
        i = bisect.bisect_right(sc.ts, a) - 1
        j = bisect.bisect_left(sc.ts, b)
        if i < 0 or j >= len(sc.ts) or len(sc.cpu) != len(sc.ts):
            return None
        if (sc.ts[j] - sc.ts[i]) - (b - a) > self.WINDOW_SLACK_S:
            return None
        cpus = set(sc.cpu[i:j + 1])
        return min((sc.steal[j][c] - sc.steal[i][c]) * 0.01 for c in cpus)

    def steal_explains(self, rq: dict, pid: int | None, dt: float, t: float, period: float) -> bool:
        """The strict rule by which an interval of dt before the frame captured at t is the host's, not the
        daemon's: the steal measured on the loop's CPU over it (stolen()) covers all of its excess over one
        frame period. The window ends 20 ms after t: the frame at t is tracked just after it, and a vCPU's
        stolen time is accounted at its first tick after it runs again."""
        excess = dt - period
        if excess < 1e-4:  # one period is no stall: nothing to explain (capture times in float s)
            return False
        st = self.stolen(rq, pid, t - dt, t + self.SAMPLE_S)
        return st is not None and st >= excess - 1e-9

    def page_faults(self, rq: dict, pid: int | None, a: float, b: float) -> tuple[int, int] | None:
        """Major page faults over [a, b]: (the loop thread's, the whole process's)."""
        sc = rq.get(pid) if pid is not None else None
        if sc is None or not sc.majflt or len(sc.majflt) != len(sc.ts):
            return None
        i = bisect.bisect_right(sc.ts, a) - 1
        j = bisect.bisect_left(sc.ts, b)
        if i < 0 or j >= len(sc.ts):
            return None
        return sc.majflt[j][0] - sc.majflt[i][0], sc.majflt[j][1] - sc.majflt[i][1]

    def loop_stall_verdict(self, stalls: list[tuple], rq: dict, period: float) -> dict:
        """The loop-stall bar (< 2 frame periods), judged on the intervals the host's measured steal does not
        explain (steal_explains: the lead's rule for a VM whose host stops a vCPU for 30-40 ms); said in one
        line with the raw longest interval, the steal measured in it, and the verdict on both. `stalls`:
        (dt, t of the frame that ended it, seq), the longest first."""
        def pid_at(t: float) -> int | None:
            k = self.process_at(t)
            return self.procs[k]["pid"] if k is not None else None

        def steal_ms(dt: float, t: float) -> float | None:
            st = self.stolen(rq, pid_at(t), t - dt, t + self.SAMPLE_S)
            return None if st is None else st * 1e3

        limit = 2 * period - 1e-4  # 1e-4: capture times in float s; exactly 2 periods fails
        if not stalls:
            return {"line": "loop-stall bar (< 2 frame periods): no interval measured: NOT met", "met": False,
                    "raw_steal_ms": None, "judged_periods": None}
        raw_dt, raw_t = stalls[0][0], stalls[0][1]
        judged = next(((dt, t) for dt, t, *_ in stalls if not self.steal_explains(rq, pid_at(t), dt, t, period)),
                      None)
        raw_st = steal_ms(raw_dt, raw_t)
        raw_ok, judged_ok = raw_dt < limit, judged is None or judged[0] < limit

        def where(dt: float, t: float) -> str:
            return f"{dt * 1e3:.0f} ms = {dt / period:.1f} periods at {t - self.t0:+.0f} s"
        line = (f"loop-stall bar (< 2 frame periods, judged on intervals not explained by measured host steal, i.e. "
                f"steal on the loop's CPU over the interval >= its excess over one period): raw longest "
                f"{where(raw_dt, raw_t)}, excess {(raw_dt - period) * 1e3:.0f} ms, steal measured "
                + ("none (no samples)" if raw_st is None else f"{raw_st:.0f} ms")
                + f": raw {'met' if raw_ok else 'NOT met'}; longest not explained by steal "
                + ("none" if judged is None else where(*judged))
                + f": {'met' if judged_ok else 'NOT met'} -> bar {'met' if judged_ok else 'NOT met'}")
        return {"line": line, "met": judged_ok, "raw_steal_ms": raw_st,
                "judged_periods": 0.0 if judged is None else judged[0] / period}

    def stall_cause(self, rq: dict, pid: int | None, dt: float, t: float, period: float) -> str:
        """Why the loop tracked no frame for dt before the frame captured at t: "steal" (the host) by
        steal_explains(); else "run queue" (the machine's load) when the loop thread waited for a CPU at least
        half the time beyond one period; else "own" (the daemon's: the GIL, a lock, I/O, a frame not delivered,
        or its own CPU time). Only "steal" is left out of the loop-stall bar."""
        if self.steal_explains(rq, pid, dt, t, period):
            return "steal"
        w = self.loop_waits(rq, pid, t - dt, t + self.SAMPLE_S)  # + 20 ms: the frame at t is tracked just after it
        return "run queue" if w is not None and w[0] >= 0.5 * (dt - period) else "own"

    def threads_in(self, rq: dict, pid: int | None, a: float, b: float) -> list[tuple[str, float, float]]:
        """The daemon's other threads over [a, b]: (name, CPU s, run-queue wait s), the busiest first."""
        sc = rq.get(pid) if pid is not None else None
        out = []
        for tid, (ts, run, wait) in (sc.threads.items() if sc is not None else ()):
            w = Sched.between(ts, wait, run, a, b)
            if w is not None:
                out.append((self.thread_ids.get(tid, f"native-thread-{tid}").split(" ")[0], w[1], w[0]))
        return sorted(out, key=lambda x: -(x[1] + x[2]))

    def probe_lateness(self) -> list[float]:
        try:
            return sorted(float(line.split()[0]) for line in (self.work / "probe.log").read_text().splitlines()
                          if line.strip())
        except (OSError, ValueError, IndexError):
            return []

    def explain(self, output: str, k: int, a: int, b: int, ta: float, tb: float) -> dict:
        n = b - a + 1
        faults = [f for f in self.faults if f.overlaps(ta, tb, margin=1.0) and
                  (f.kind in EXPLAINS[output] or f.kind == "kill9" and f.start >= ta - 1.0)]
        counted = self.counted_by_daemon(output, ta, tb)
        if faults:
            why, detail = "fault", ", ".join(sorted({f.kind for f in faults})) + f"; the daemon counted {counted}"
        elif counted > 0:
            why, detail = "daemon", f"not injected, the daemon's /status counted {counted} failed/dropped"
        else:
            near = sorted({f.kind for f in self.faults if f.overlaps(ta, tb, margin=1.0)})
            why, detail = "unexplained", f"(faults nearby: {', '.join(near) or 'none'}; daemon counted {counted})"
        return {"output": output, "process": k, "a": a, "b": b, "n": n, "ta": ta, "tb": tb, "why": why,
                "detail": detail}

    def kill_check(self, k: dict) -> dict:
        """Every message the UDP receivers heard from the killed process up to 1 s before the kill is in its files."""
        if "result" in k:
            return k["result"]
        proc = self.procs[k["process"]]
        after = set(self.procs[k["process"] + 1]["files_before"]) if k["process"] + 1 < len(self.procs) else None
        files = [p for p in self.session_files() if p.name not in set(proc["files_before"])
                 and (after is None or p.name in after)]
        rx = Receiver()
        in_file = {g.message.msg_seq for p in files for g in session_messages(p, rx)}
        heard = {g.msg_seq: g.t for name in ("udp-json", "udp-binary") for g in self.got_by_output[name]
                 if proc["start"] <= g.t <= k["t"]}
        # a disk-full earlier in the process lost lines of its own (the file's gaps say so): not the kill's
        full = [(f.start, (f.end or self.t_end) + 3.0) for f in self.faults if f.kind == "disk-full"]
        due = {seq for seq, t in heard.items() if t <= k["t"] - 1.0 and not any(a <= t <= b for a, b in full)}
        newest = max((t for seq, t in heard.items() if seq in in_file), default=proc["start"])
        cut = rx.rejected.get("cut-short", 0)
        bad = sum(v for key, v in rx.rejected.items() if key != "cut-short")
        disk = any(f.kind == "disk-full" and f.overlaps(k["t"] - 5, k["t"]) for f in self.faults)
        missing = len(due - in_file)
        k["result"] = {"lag_s": k["t"] - newest, "missing": missing, "cut": cut, "bad": bad,
                       "ok": (missing == 0 or disk) and cut <= 1 and bad == 0}
        return k["result"]

    def flatness(self) -> dict:
        """The last half's samples (same process, no fault under way) against the first of them."""
        quiet = [s for s in self.samples if "rss_mb" in s and not any(k.startswith(self.NOISY) for k in s["during"])
                 and (self.camera_settled(s["t"]) or not self.settled_rule)]
        if self.settled_rule:  # samples the run took while the camera was (re)opening
            left = [s["minute"] for s in self.samples if "rss_mb" in s and not self.camera_settled(s["t"])]
            note = f"; left out, the camera not streaming for the 5 s before them: minutes {left}" if left else ""
        else:
            note = ""
        if not quiet:
            return {"ok": False, "text": "no quiet sample"}
        half = self.t0 + self.seconds / 2
        mid = next((s for s in quiet if s["t"] >= half), quiet[-1])
        tail = [s for s in quiet if s["t"] >= mid["t"] and s["pid"] == mid["pid"]]
        parts, ok = [], True
        memory = "daemon_mb" if "daemon_mb" in mid else "rss_mb"  # a run before the cache was measured apart
        for key in (memory, "fds", "threads_steady" if "threads_steady" in mid else "threads"):
            base = mid[key]
            dev = max(abs(s[key] / base - 1) for s in tail if key in s)
            ok &= dev <= 0.05
            parts.append(f"{key} {base:g} -> max deviation {100 * dev:.1f} %")
        if "threads_steady" in mid:  # what the steady count leaves out, said beside it
            raw = max(abs(s["threads"] / mid["threads"] - 1) for s in tail)
            most = {k: max(s.get("threads_transient", {}).get(k, 0) for s in tail) for k in TRANSIENT_THREADS}
            parts.append(f"(all threads {mid['threads']:g} -> max deviation {100 * raw:.1f} %; at most "
                         + ", ".join(f"{n} {k}" for k, n in most.items()) + " at a sample)")
        if memory == "daemon_mb":  # the whole RSS and the simulator's cache, apart from the bar's figure
            raw = max(abs(s["rss_mb"] / mid["rss_mb"] - 1) for s in tail)
            cache = [s["cache_mb"] for s in tail]
            parts.append(f"(RSS with the simulator's frame cache {mid['rss_mb']:.1f} -> max deviation "
                         f"{100 * raw:.1f} %; the cache {min(cache):.1f}..{max(cache):.1f} MB)")
        return {"ok": ok, "text": f"minute {mid['minute']}: " + ", ".join(parts) + f" over {len(tail)} samples"
                + note}


def message_time(m) -> float:
    """The daemon's CLOCK_MONOTONIC of a message, in seconds: capture of a FRAME, sending of the others."""
    return (m.t_capture_ns if isinstance(m, Frame) else getattr(m, "t_sent_ns", 0)) / 1e9


def runs(numbers: list[int]):
    """Consecutive runs [a, b] of a sorted list."""
    start = prev = None
    for x in numbers:
        if start is None:
            start = prev = x
        elif x == prev + 1:
            prev = x
        else:
            yield start, prev
            start = prev = x
    if start is not None:
        yield start, prev


def git_commit() -> str:
    """The commit this runs (a tree exported with git archive carries it in a COMMIT file)."""
    if (REPO / "COMMIT").exists():
        return (REPO / "COMMIT").read_text().strip()
    try:
        out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True).stdout.strip()
        return out + ("+changes" if dirty else "")
    except OSError:
        return "unknown"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=None, help="how long (default 60, --short 1)")
    ap.add_argument("--short", action="store_true", help="a CI-sized run: every fault once, shorter")
    ap.add_argument("--seed", type=int, default=None, help="the faults' random schedule (default: from the clock)")
    ap.add_argument("--workdir", default=None, help="where the config, ptys, logs and session files go")
    ap.add_argument("--log", default=None, help="the soak's log (default WORKDIR/soak.log)")
    ap.add_argument("--analyse", action="store_true", help="report again from WORKDIR/soak-data.json, run nothing")
    ap.add_argument("--as-sampled", action="store_true",
                    help="with --analyse: judge flatness on every quiet sample, also those taken as the camera reopened")
    ap.add_argument("--http-client", choices=("flood", "hold", "bad"), help=argparse.SUPPRESS)  # http_fault's child
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--clients", type=int, default=8, help=argparse.SUPPRESS)
    ap.add_argument("--nice", type=int, default=HTTP_NICE, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.http_client:
        print(json.dumps(http_client_main(args.http_client, args.port, args.seconds, args.seed or 0, args.clients,
                                          args.nice)))
        return 0
    if args.minutes is None:
        args.minutes = 1.0 if args.short else 60.0
    if args.seed is None:
        args.seed = int(time.time()) % 100000
    if args.analyse:
        return Soak.load(args).report()
    if shutil.which("socat") is None:
        print("socat is not installed (apt-get install socat)", file=sys.stderr)
        return 2
    return Soak(args).run()


if __name__ == "__main__":
    sys.exit(main())
