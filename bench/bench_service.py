"""The daemon as systemd sees it: time from start to READY=1, and memory over a long run.

Runs `movitd run --config CFG` as a subprocess with a NOTIFY_SOCKET (systemd's protocol, through
systemd-python), and samples its RSS. The baseline, in the same run: a process that only builds
and opens the same camera and reads its first frame (with the simulated camera: the renderer and,
once filled, its frame cache). READY minus the baseline's first frame is what the daemon adds to
start-up; RSS minus the baseline's is the daemon's own memory (tracker, streams, endpoint).

    python3 bench/bench_service.py --config config/demo.yaml --seconds 300 --every 30

The robot has no renderer. `--as-robot N` first renders N frames of the config's simulated scene to
PNG files, then runs the daemon on them through the `images` backend in real time and looping
(decoded one by one, like frames arriving from a sensor), so the RSS is the daemon's own as it
runs on the Pi, with no simulator in the process:

    python3 bench/bench_service.py --config config/demo.yaml --as-robot 120 --seconds 300 --every 30
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]

BASELINE = r"""
import json, sys, time
t0 = time.monotonic()
from movitd import config
from movitd.camera import make_camera
from movitd.service import Setup
setup = Setup.load(sys.argv[1])
camera = make_camera(setup.cfg, setup.calibration, setup.exposure.exposure_us)
camera.open()
frame = camera.read()
first = time.monotonic() - t0
cache = getattr(camera, "cache", None)
deadline = time.monotonic() + 600
while cache is not None and getattr(camera, "cache_filled_s", None) is None and time.monotonic() < deadline:
    camera.read()
    time.sleep(0.01)
rss = int(open("/proc/self/status").read().split("VmRSS:")[1].split()[0])
slots = cache.slots if cache is not None else 0
w, h = setup.calibration.size
print(json.dumps({"first_frame_s": first, "rss_kb": rss, "cache_frames": slots, "cache_mb": slots * w * h / 2**20}))
"""


RECORD = r"""
import dataclasses, sys, cv2
from movitd.camera import make_camera
from movitd.service import Setup
setup = Setup.load(sys.argv[1])
cfg = setup.cfg
synthetic = dataclasses.replace(cfg.camera.synthetic, realtime=False, cache_mb=0)
cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, synthetic=synthetic))
camera = make_camera(cfg, setup.calibration, setup.exposure.exposure_us)
camera.set_exposure(setup.exposure.exposure_us, setup.exposure.gain)
camera.open()
for i in range(int(sys.argv[3])):
    assert cv2.imwrite(f"{sys.argv[2]}/{i:05d}.png", camera.read().image)
camera.close()
"""


def as_robot(config: str, frames: int, folder: str, env: dict) -> str:
    """A recording of the config's simulated scene, and a config that replays it like a sensor."""
    subprocess.run([sys.executable, "-c", RECORD, config, folder, str(frames)], env=env, check=True)
    doc = yaml.safe_load(Path(config).read_text())
    cam = doc.setdefault("camera", {})
    if cam.get("calibration"):
        cam["calibration"] = str((Path(config).parent / cam["calibration"]).resolve())
    cam.update(backend="images", path=folder, loop=True, row_time_us=0.0)  # the simulated camera's frames: a global shutter
    cam.pop("synthetic", None)
    out = Path(folder).parent / "robot.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(out)


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return int(f.read().split("VmRSS:")[1].split()[0])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REPO / "config" / "demo.yaml"))
    ap.add_argument("--seconds", type=float, default=300.0)
    ap.add_argument("--every", type=float, default=30.0)
    ap.add_argument("--as-robot", type=int, metavar="N", default=0,
                    help="replay N recorded frames of the scene (images backend) instead of rendering live")
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with tempfile.TemporaryDirectory() as recording:
        if args.as_robot:
            os.mkdir(os.path.join(recording, "frames"))
            args.config = as_robot(args.config, args.as_robot, os.path.join(recording, "frames"), env)
        return measure(args, env)


def measure(args: argparse.Namespace, env: dict) -> int:

    base = json.loads(subprocess.run([sys.executable, "-c", BASELINE, args.config], env=env, check=True,
                                     capture_output=True, text=True).stdout.splitlines()[-1])

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "notify")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        sock.settimeout(0.2)
        t0 = time.monotonic()
        p = subprocess.Popen([sys.executable, "-m", "movitd", "run", "--config", args.config],
                             env={**env, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "20000000", "WATCHDOG_PID": ""},
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        ready_s = None
        samples: list[tuple[float, int]] = []
        statuses: list[str] = []
        next_sample = t0 + args.every
        try:
            while time.monotonic() - t0 < args.seconds + 0.5 and p.poll() is None:
                try:
                    data = sock.recv(4096).decode()
                except socket.timeout:
                    data = ""
                now = time.monotonic()
                if "READY=1" in data.splitlines() and ready_s is None:
                    ready_s = now - t0
                statuses += [line[7:] for line in data.splitlines() if line.startswith("STATUS=")]
                if now >= next_sample:
                    samples.append((now - t0, rss_kb(p.pid)))
                    next_sample += args.every
        finally:
            p.terminate()
            code = p.wait(30)
            sock.close()

    print(f"config {args.config}, {args.seconds:g} s, exit {code}")
    print(f"{'':34}{'seconds':>10}")
    print(f"{'baseline: camera open, 1st frame':34}{base['first_frame_s']:10.2f}")
    print(f"{'movitd run: READY=1':34}{ready_s if ready_s is not None else float('nan'):10.2f}")
    print()
    print(f"{'t (s)':>8}{'RSS (MB)':>10}{'own (MB)':>10}")
    for t, kb in samples:
        print(f"{t:8.0f}{kb / 1024:10.1f}{(kb - base['rss_kb']) / 1024:10.1f}")
    print(f"baseline process (camera alone, cache full): {base['rss_kb'] / 1024:.1f} MB, of it the frame cache "
          f"{base['cache_mb']:.1f} MB ({base['cache_frames']} frames)")
    if len(samples) >= 2:
        half = samples[len(samples) // 2:]
        print(f"growth over the second half: {(half[-1][1] - half[0][1]) / 1024:+.1f} MB")
    print(f"last STATUS: {statuses[-1] if statuses else '-'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
