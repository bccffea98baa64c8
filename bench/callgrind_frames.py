"""Instructions per frame of the tracker, for valgrind's callgrind: the same frames, before and after a change.

Runs the movitd tracker over the first `--frames` frames of one scene of bench/golden_records.py's
frame cache (made by it first). Startup (imports, the tracker, loading the frames) costs the same
with 0 frames, so per frame is (Ir(N) - Ir(0)) / N:

    valgrind --tool=callgrind --callgrind-out-file=/tmp/cg.N python3 bench/callgrind_frames.py --frames 30
    valgrind --tool=callgrind --callgrind-out-file=/tmp/cg.0 python3 bench/callgrind_frames.py --frames 0
    callgrind_annotate /tmp/cg.N | head   # "PROGRAM TOTALS"
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this tree's movitd
sys.path.insert(0, str(Path(__file__).resolve().parent))

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--scene", default="1296x972_0", help="a key of the frame cache: WxH_SEED")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/golden_frames.npz"))
    a = ap.parse_args()
    cv2.setNumThreads(1)
    from bench_speed import FPS, scene
    from movitd.camera.base import Frame
    images = np.load(a.cache) if a.cache.suffix == ".npy" else np.load(a.cache)[a.scene]
    w, h = (int(v) for v in a.scene.split("_")[0].split("x"))
    seed = int(a.scene.split("_")[1])
    _, _, _, _, trackers = scene(seed, (w, h), 6.0, 2500, (375.0, 450.0)[seed % 2])
    tracker = trackers["movitd"]
    for i in range(a.frames):
        tracker.process(Frame(np.ascontiguousarray(images[i]), i, int(i / FPS * 1e9), 2500, 6.0))


if __name__ == "__main__":
    main()
