"""Streaming cost and latency: what a frame costs the tracking loop per sink, and capture->receive time.

1. Per-frame cost on the calling (tracking) thread, µs (median and p99), against a baseline measured in the same
   run: a bare `socket.send` of a fixed 102-byte bytes object (a four-limb binary FRAME's size) on a connected loopback UDP socket.
   Rows: encoding only (binary, JSON; each also with the protocol 1.1 fields unknown, the 1.0
   content, to show what sigma/speed/too_fast/held cost), then `Streamer.frame()` with one sink each (UDP binary,
   UDP JSON, serial over a socat pty pair, file) and with all of them at once.
2. End to end over loopback UDP with the simulated camera: `movitd.service.Service` (synthetic
   camera at its real frame rate -> Tracker -> Streamer -> UDP binary) and a `movitd.client`
   Receiver in this process. Sender and receiver share CLOCK_MONOTONIC, so capture->receive is
   measured directly.

    python bench/bench_streaming.py [--frames 3000] [--e2e-frames 600]

Every row runs twice: back to back (hot caches; the serial/file writer threads then compete for
the GIL and a flooded serial queue drops) and paced at one call per millisecond (the sleep is
not timed; caches cool between calls as they do between camera frames).
"""

from __future__ import annotations

import argparse
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd import config  # noqa: E402
from movitd.client import Receiver, udp_messages  # noqa: E402
from movitd.protocol import Encoder, Frame  # noqa: E402
from movitd.records import FrameRecord, ObjectState, ReferenceState  # noqa: E402
from movitd.stream import Streamer  # noqa: E402

PACE_S = 0.001  # Streamer rows: 1000 frames/s, 25x a 40 fps camera, leaving the writer threads time to write
LIMBS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")
MARKERS = "markers: {reference: {id: 0, size_mm: 60}}\n"


def records(n: int, v1_1: bool = True) -> list[FrameRecord]:
    """Distinct records with all four limbs tracked from two faces (the common case); with `v1_1`
    every protocol 1.1 field is known (sigma, speed, too_fast, reference age), as the tracker fills them."""
    t0 = time.monotonic_ns()
    extra = lambda i, k: dict(sigma_mm=1.5 + k + i % 5 * 0.1, speed_mm_s=120.0 + 40 * k + i % 9,  # noqa: E731
                              too_fast=k == 3) if v1_1 else {}
    return [FrameRecord(seq=i, t_capture_ns=t0 + i * 25_000_000, exposure_us=4000, gain=4.0,
                        reference=ReferenceState(True, 0.31, held=v1_1 and i % 10 == 0, age_ms=25.0 * (i % 10 == 0)),
                        limbs={name: ObjectState(True, (-120.5 + k * 80 + i % 7, 45.25 - k, 12.0 + i % 3),
                                                 (1 + 5 * k, 2 + 5 * k), 0.42, **extra(i, k))
                               for k, name in enumerate(LIMBS)},
                        t_processed_ns=t0 + i * 25_000_000 + 15_000_000) for i in range(n)]


def time_calls(fn, items, pace_s: float = 0.0) -> tuple[float, float]:
    """Median and 99th percentile µs of fn(item); with `pace_s`, one call per pace_s like a camera would.

    The median, not the mean: on a shared 2-core machine a single preemption adds milliseconds."""
    samples = []
    clock = time.perf_counter_ns
    for item in items:
        t0 = clock()
        fn(item)
        samples.append(clock() - t0)
        if pace_s:
            time.sleep(pace_s)
    samples.sort()
    return samples[len(samples) // 2] / 1000, samples[int(len(samples) * 0.99)] / 1000


class PtyPair:
    def __init__(self, folder: str):
        self.a, self.b = f"{folder}/daemon-side", f"{folder}/robot-side"
        self.proc = subprocess.Popen(["socat", f"pty,raw,echo=0,link={self.a}", f"pty,raw,echo=0,link={self.b}"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 5
        while not (Path(self.a).exists() and Path(self.b).exists()):
            if time.monotonic() > deadline:
                raise RuntimeError("socat did not create the pty pair")
            time.sleep(0.01)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(5)


def drain_forever(path: str, stop: threading.Event) -> None:
    import serial
    with serial.Serial(path, 115200, timeout=0.05) as port:
        while not stop.is_set():
            try:
                port.read(65536)
            except serial.SerialException:  # socat stopped at the end of the run
                return


def both(fn, recs) -> tuple[float, float, float, float]:
    """(mean, p99) back to back, then (mean, p99) paced at one call per PACE_S."""
    return (*time_calls(fn, recs), *time_calls(fn, recs, pace_s=PACE_S))


def cost_table(n: int) -> list[tuple]:
    recs = records(n)
    rows = []
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.bind(("127.0.0.1", 0))
    port = rx.getsockname()[1]

    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(("127.0.0.1", port))
    payload = bytes(102)
    rows.append(("baseline: socket.send(102 bytes), loopback", *both(lambda _: tx.send(payload), recs), ""))
    tx.close()

    enc = Encoder(LIMBS)
    bare = records(n, v1_1=False)  # the 1.0 content: what the 1.1 fields cost shows against it
    for label, rs in (("encode binary, 1.1 fields unknown", bare), ("encode binary", recs)):
        rows.append((label, *both(lambda r: enc.frame_binary(r, 1, r.t_capture_ns), rs),
                     f"{len(enc.frame_binary(rs[0], 0, 0))} B"))
    for label, rs in (("encode json, 1.1 fields unknown", bare), ("encode json", recs)):
        rows.append((label, *both(lambda r: enc.frame_json(r, 1, r.t_capture_ns), rs),
                     f"{len(enc.frame_json(rs[0], 0, rs[0].t_capture_ns))} B"))
    enck = Encoder(LIMBS, key=b"k" * 32)
    rows.append(("encode binary + HMAC", *both(lambda r: enck.frame_binary(r, 1, r.t_capture_ns), recs),
                 f"{len(enck.frame_binary(recs[0], 0, 0))} B"))

    tmp = tempfile.mkdtemp(prefix="movitd-bench-")
    pty = PtyPair(tmp) if shutil.which("socat") else None
    stop = threading.Event()
    if pty:
        threading.Thread(target=drain_forever, args=(pty.b, stop), daemon=True).start()
    outputs = {
        "udp binary": f"{{type: udp, host: 127.0.0.1, port: {port}, format: binary}}",
        "udp json": f"{{type: udp, host: 127.0.0.1, port: {port}, format: json}}",
        "file (json)": f"{{type: file, path: {tmp}/sessions, rotate_mb: 64}}",
    }
    if pty:
        outputs["serial pty (binary, COBS)"] = f"{{type: serial, port: {pty.a}, baud: 115200, queue: 64}}"
    outputs["all of the above"] = ", ".join(outputs.values())
    for name, out in outputs.items():
        cfg = config.parse(MARKERS + f"outputs: [{out}]\n")
        streamer = Streamer(cfg)
        for s in streamer.sinks:
            if hasattr(s, "wait_open"):
                s.wait_open(3)
        streamer.start()
        hot = time_calls(streamer.frame, recs)
        time.sleep(0.3)
        hot_stats = streamer.stats()["sinks"]
        paced = time_calls(streamer.frame, recs, pace_s=PACE_S)
        time.sleep(0.3)
        paced_stats = streamer.stats()["sinks"]
        streamer.close()
        notes = []
        for desc in hot_stats:
            dropped = [st.get("dropped_queue", 0) + st.get("would_block", 0) + st.get("lost", 0)
                       for st in (hot_stats[desc], paced_stats[desc])]
            if any(dropped):
                notes.append(f"{desc.split()[0]} dropped {dropped[0]} back to back, {dropped[1] - dropped[0]} paced")
        rows.append((f"Streamer.frame -> {name}", *hot, *paced, "; ".join(notes)))
    stop.set()
    if pty:
        pty.close()
    shutil.rmtree(tmp, ignore_errors=True)
    rx.close()
    return rows


def end_to_end(n: int) -> dict:
    from movitd.service import Service

    rx_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx_sock.bind(("127.0.0.1", 0))
    rx_sock.settimeout(3.0)
    port = rx_sock.getsockname()[1]
    cfg = config.parse(
        "camera: {backend: synthetic, mode: [1296, 972], fps: 40, synthetic: {seed: 1, realtime: true}}\n"
        "markers:\n  reference: {id: 0, size_mm: 60}\n"
        f"outputs: [{{type: udp, host: 127.0.0.1, port: {port}, format: binary}}]\n")
    service = Service(cfg)
    thread = threading.Thread(target=service.run, kwargs={"max_frames": n}, daemon=True)
    rx = Receiver(same_clock=True)
    send_to_recv = []
    thread.start()
    for got in udp_messages(receiver=rx, sock=rx_sock, timeout_s=3.0):
        if isinstance(got.message, Frame):
            send_to_recv.append((got.t_recv_ns - got.message.t_sent_ns) / 1000)
        if rx.frames >= n:
            break
    thread.join(10)
    rx_sock.close()
    return {"frames": rx.frames, "lost": rx.seq.lost, "camera": service.camera.description,
            "capture->send": list(rx.send_latency_us.recent), "send->receive": send_to_recv,
            "capture->receive": list(rx.recv_latency_us.recent)}


def percentiles(values: list[float]) -> str:
    v = sorted(values)
    if not v:
        return "no data"
    pick = lambda q: v[min(len(v) - 1, int(q * len(v)))]  # noqa: E731
    return (f"mean {statistics.fmean(v) / 1000:7.2f}  p50 {pick(0.5) / 1000:7.2f}  p95 {pick(0.95) / 1000:7.2f}  "
            f"max {v[-1] / 1000:7.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames per cost row")
    # the figures are of the last 256 frames (the receiver's window): of 150, they were the service's first
    # seconds, its first whole-frame search and the simulated camera filling its frame cache (p95 72 ms, against
    # 8 ms after)
    ap.add_argument("--e2e-frames", type=int, default=600, help="frames for the end-to-end latency (at 40 fps)")
    args = ap.parse_args()

    rows = cost_table(args.frames)
    base, base_paced = rows[0][1], rows[0][3]
    print(f"\nPer-frame cost on the calling (tracking) thread, µs; {args.frames} frames, 4 limbs tracked, "
          f"python {sys.version.split()[0]}")
    print(f"{'':44s} {'back to back':>20s}   {f'paced {1 / PACE_S:.0f}/s':>20s}")
    print(f"{'':44s} {'p50':>6s} {'p99':>6s} {'x base':>6s}   {'p50':>6s} {'p99':>6s} {'x base':>6s}  notes")
    for name, mean, p99, pmean, pp99, note in rows:
        print(f"{name:44s} {mean:6.1f} {p99:6.1f} {mean / base:6.1f}   {pmean:6.1f} {pp99:6.1f} "
              f"{pmean / base_paced:6.1f}  {note}")

    e2e = end_to_end(args.e2e_frames)
    print(f"\nEnd to end over loopback UDP, binary: {e2e['camera']}, {e2e['frames']} frames received, "
          f"{e2e['lost']} lost (last {min(256, e2e['frames'])} frames)")
    print("  all values in ms; the sender and the receiver share CLOCK_MONOTONIC (same machine)")
    for key in ("capture->send", "send->receive", "capture->receive"):
        values = e2e[key][-256:]
        print(f"  {key:17s} {percentiles(values)}")


if __name__ == "__main__":
    main()
