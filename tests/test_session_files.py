"""Session files as a researcher finds them after a crash: every line parses but a cut-short last one.

The reader (movitd.client.session_messages) skips a last line without its newline and says so;
`kill -9` at random moments, 20 times, leaves files that parse up to the last second before it.
"""

import logging
from pathlib import Path

from movitd.client import Receiver, session_messages
from streaming_helpers import DatagramListener, udp_on_loopback

GOLDEN = Path(__file__).parent / "golden" / "json.ndjson"


def golden_lines():
    return [line + b"\n" for line in GOLDEN.read_bytes().splitlines() if line.strip()]


def test_a_cut_short_last_line_is_skipped_and_said(tmp_path, caplog):
    lines = golden_lines()
    path = tmp_path / "s.ndjson"
    path.write_bytes(b"".join(lines[:3]) + lines[3][:40])
    rx = Receiver()
    caplog.set_level(logging.WARNING, logger="movitd")
    got = list(session_messages(path, rx))
    assert [g.message.msg_seq for g in got] == [7, 0]  # line 2 is line 1 tagged: a duplicate
    assert rx.rejected == {"cut-short": 1}
    assert any("last line (4, 40 bytes) was cut short" in r.getMessage() for r in caplog.records)


def test_a_bad_line_inside_a_file_is_counted_as_corruption_with_its_line_number(tmp_path, caplog):
    lines = golden_lines()
    path = tmp_path / "s.ndjson"
    path.write_bytes(lines[2] + b'{"class":"FRAME","v":1,"seq":\n' + lines[3])
    rx = Receiver()
    caplog.set_level(logging.WARNING, logger="movitd")
    got = list(session_messages([path], rx))
    assert [type(g.message).__name__ for g in got] == ["Hello", "Frame"]
    assert sum(rx.rejected.values()) == 1 and "cut-short" not in rx.rejected
    assert any(f"{path}:2: bad line skipped" in r.getMessage() for r in caplog.records)


def test_a_whole_file_reads_without_a_warning(tmp_path, caplog):
    path = tmp_path / "s.ndjson"
    path.write_bytes(b"".join(golden_lines()))
    caplog.set_level(logging.WARNING, logger="movitd")
    rx = Receiver()
    assert len(list(session_messages(path, rx))) == 4 and not rx.rejected
    assert not caplog.records


SIM = ("camera: {backend: synthetic, mode: [320, 240], fps: 40, synthetic: {seed: 1, background: clean, cache_mb: 0}}\n"
       "markers:\n  reference: {id: 0, size_mm: 60}\n"
       "health: {enabled: false}\n"
       "outputs:\n  - {type: file, path: SESSIONS}\n  - {type: udp, host: 127.0.0.1, port: PORT, format: json}\n")


class Heard(DatagramListener):
    """What the daemon sent, as a UDP receiver heard it: msg_seq -> when (CLOCK_MONOTONIC)."""

    def __init__(self):
        self.rx = Receiver()
        self.heard: dict[int, float] = {}
        super().__init__(udp_on_loopback())
        self.port = self.sock.getsockname()[1]

    def receive(self):
        import time
        got = self.rx.feed(self.sock.recv(65535))
        if got is not None:
            self.heard[got.message.msg_seq] = time.monotonic()

    def restart(self):
        self.rx, self.heard = Receiver(), {}


def test_kill_9_at_20_random_moments_leaves_files_that_hold_every_message_up_to_the_last_second(tmp_path):
    import os
    import random
    import signal
    import subprocess
    import sys
    import time

    sessions = tmp_path / "sessions"
    udp = Heard()
    config = tmp_path / "movitd.yaml"
    config.write_text(SIM.replace("SESSIONS", str(sessions)).replace("PORT", str(udp.port)))
    rng = random.Random(25)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                         *filter(None, [os.environ.get("PYTHONPATH")])])}
    results = []
    try:
        for kill in range(20):
            before = set(sessions.glob("*.ndjson")) if sessions.exists() else set()
            udp.restart()
            daemon = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", str(config)], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                end = time.monotonic() + 60
                while time.monotonic() < end and len(udp.heard) < 40:  # frames flow
                    time.sleep(0.02)
                time.sleep(rng.uniform(0.0, 1.5))  # a random moment while frames are written
                t_kill = time.monotonic()
                daemon.send_signal(signal.SIGKILL)
            finally:
                daemon.kill()
                daemon.wait(10)
            files = sorted(set(sessions.glob("*.ndjson")) - before)
            assert files, f"kill {kill}: no session file"
            rx = Receiver()
            in_file = [g.message.msg_seq for g in session_messages(files, rx)]
            sent_before = {seq for seq, t in udp.heard.items() if t <= t_kill - 1.0}
            lag = t_kill - max(t for seq, t in udp.heard.items() if seq in set(in_file))
            results.append((kill, f"newest line heard {lag:.3f} s before the kill", dict(rx.rejected)))
            print(f"kill {kill}: {len(in_file)} messages in the file, the newest heard {lag:.3f} s before the kill, "
                  f"rejected {dict(rx.rejected)}")
            assert in_file == list(range(len(in_file))), f"kill {kill}: every message before the last, in order"
            assert sent_before <= set(in_file), (kill, sorted(sent_before - set(in_file))[:10], results)
            assert set(rx.rejected) <= {"cut-short"} and rx.rejected["cut-short"] <= 1, results
    finally:
        udp.close()
