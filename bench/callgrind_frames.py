"""Instructions per frame of the tracker, for valgrind's callgrind: the same frames, before and after a change.

Runs the movitd tracker over the first `--frames` frames of one scene of bench/golden_records.py's
frame cache (made by it first). The frames run inside one call of libc's qsort (a ctypes callback:
it sorts two numbers), so callgrind can count them alone, without the start-up's 8 G instructions
(toggled on qsort_r, which glibc's qsort jumps to: on qsort itself callgrind sees it left at once):

    PYTHONHASHSEED=0 valgrind --tool=callgrind --collect-atstart=no --toggle-collect=qsort_r \
        --callgrind-out-file=/tmp/cg.out python3 bench/callgrind_frames.py --frames 30
    grep ^summary /tmp/cg.out   # instructions over the frames; / 30 a frame
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this tree's movitd
sys.path.insert(0, str(Path(__file__).resolve().parent))

import ctypes  # noqa: E402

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
    frames = [Frame(np.ascontiguousarray(images[i]), i, int(i / FPS * 1e9), 2500, 6.0) for i in range(a.frames)]

    def run(_a, _b) -> int:
        for frame in frames:
            tracker.process(frame)
        return 0

    libc = ctypes.CDLL(None)
    compare = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p)(run)
    two = (ctypes.c_int * 2)(2, 1)
    libc.qsort(two, 2, ctypes.sizeof(ctypes.c_int), compare)  # one comparison: the frames


if __name__ == "__main__":
    main()
