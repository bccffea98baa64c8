#!/usr/bin/env python3
"""What the session files cost an SD card: bytes the file sink writes, and what reaches the device.

    python3 bench/file_wear.py [--seconds 60] [--fps 40]     (as root: it mounts a loop device)

First the daemon itself (`python -m movitd run`, simulated camera, four limbs, a file output)
records a few seconds of real session lines. Then those lines are written again by the file sink
(movitd/sinks/file.py) at --fps in real time onto an ext4 file system on a loop device (the Pi's
SD card is ext4), twice in one run: with the sink's policy (fdatasync at most once per SYNC_S)
and, as the baseline, with no fdatasync at all (the kernel's writeback and ext4's 5 s commit).
The device's own count of sectors written (/sys/block/loopN/stat), read after an unmount, is
what the card would have taken. Prints a table: bytes per frame, bytes per hour at --fps for the
sink and for the device, and the policy's cost against the baseline.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from movitd.config import FileOutput  # noqa: E402
from movitd.sinks.file import SYNC_S, FileSink  # noqa: E402

SIM = """camera: {{backend: synthetic, mode: [640, 480], fps: 40, gain: 6.0,
          synthetic: {{seed: 1, illumination: 0.35, background: cluttered, cache_mb: 48}}}}
markers:
  reference: {{id: 0, size_mm: 60}}
health: {{enabled: false}}
outputs:
  - {{type: file, path: {path}}}
"""


def record_lines(work: Path, seconds: float) -> list[bytes]:
    """Real session lines, written by the daemon itself."""
    folder = work / "recorded"
    (work / "sim.yaml").write_text(SIM.format(path=folder))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", str(work / "sim.yaml")], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(seconds)
    p.terminate()
    p.wait(30)
    lines = [line for f in sorted(folder.glob("*.ndjson")) for line in f.read_bytes().splitlines(keepends=True)]
    return [line for line in lines if b'"class":"FRAME"' in line] or lines


def sectors_written(dev: str) -> int:
    return int(Path(f"/sys/block/{Path(dev).name}/stat").read_text().split()[6])


def one_pass(image: Path, lines: list[bytes], seconds: float, fps: float, sync_s: float) -> dict:
    dev = subprocess.run(["losetup", "--find", "--show", str(image)], capture_output=True, text=True,
                         check=True).stdout.strip()
    mnt = Path(tempfile.mkdtemp(prefix="movitd-wear-"))
    try:
        # no lazy init: ext4lazyinit would write inode tables in the background during the pass
        subprocess.run(["mkfs.ext4", "-q", "-F", "-E", "lazy_itable_init=0,lazy_journal_init=0", dev], check=True)
        subprocess.run(["mount", dev, str(mnt)], check=True)
        subprocess.run(["sync"], check=True)
        before = sectors_written(dev)
        sink = FileSink(FileOutput(type="file", path=mnt / "sessions", rotate_mb=64), session=1, sync_s=sync_s)
        n = int(seconds * fps) if lines else 0
        t0 = time.monotonic()
        for i in range(n):
            delay = t0 + i / fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sink.send(lines[i % len(lines)])
        time.sleep(max(0.0, t0 + seconds - time.monotonic()))
        sink.close()
        stats = sink.stats()
        subprocess.run(["umount", str(mnt)], check=True)  # everything still dirty goes to the device now
        after = sectors_written(dev)
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
        subprocess.run(["losetup", "-d", dev], capture_output=True)
        mnt.rmdir()
    return {"frames": n, "sink_bytes": stats["bytes"], "syncs": stats["syncs"], "device_bytes": (after - before) * 512}


def record_enough(work: Path, want: int, limit_s: float) -> list[bytes]:
    t0 = time.monotonic()
    seconds = 10.0
    while True:
        lines = record_lines(work, seconds)
        if len(lines) >= want or time.monotonic() - t0 > limit_s:
            return lines
        seconds *= 2


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="each pass, in real time")
    ap.add_argument("--fps", type=float, default=40.0)
    args = ap.parse_args()
    if os.geteuid() != 0:
        print("needs root (losetup, mkfs.ext4, mount)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="movitd-wear-") as tmp:
        work = Path(tmp)
        lines = record_enough(work, 200, 180)
        image = work / "card.img"
        image.write_bytes(b"")
        os.truncate(image, 256 << 20)
        idle = one_pass(image, [], args.seconds, args.fps, SYNC_S)  # mount and unmount alone: the floor
        rows = [(f"fdatasync every {SYNC_S:g} s (the sink's policy)", one_pass(image, lines, args.seconds, args.fps,
                                                                           SYNC_S)),
                ("no fdatasync (baseline: kernel writeback)", one_pass(image, lines, args.seconds, args.fps, 1e9))]
        for _, r in rows:
            r["device_bytes"] -= idle["device_bytes"]
    per_hour = 3600 * args.fps
    print(f"{len(lines)} recorded FRAME lines, {sum(map(len, lines)) / len(lines):.0f} bytes each on average; "
          f"{args.seconds:g} s per pass at {args.fps:g} fps on ext4 on a loop device; device bytes less the "
          f"{idle['device_bytes'] / 1024:.0f} KiB that mounting and unmounting alone wrote\n")
    print("| policy | frames | syncs | sink bytes/frame | sink MB/hour | device bytes/frame | device MB/hour |")
    print("|---|---|---|---|---|---|---|")
    for name, r in rows:
        print(f"| {name} | {r['frames']} | {r['syncs']} | {r['sink_bytes'] / r['frames']:.0f} | "
              f"{r['sink_bytes'] / r['frames'] * per_hour / 1e6:.1f} | {r['device_bytes'] / r['frames']:.0f} | "
              f"{r['device_bytes'] / r['frames'] * per_hour / 1e6:.1f} |")
    policy, base = rows[0][1], rows[1][1]
    print(f"\nthe policy writes {policy['device_bytes'] / max(base['device_bytes'], 1):.2f}x the device bytes "
          f"of the baseline")
    return 0


if __name__ == "__main__":
    sys.exit(main())
