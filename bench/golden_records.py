"""Every record the tracker makes on bench/bench_speed.py's frames, written out exactly, or compared.

A refactor of the compiled kernel (vision/_kernels.c and what it was split into) must change no
record. This renders bench_speed's scenes (both sizes, its seeds and distances, the OV5647's
rolling shutter) once into a frame cache, runs the movitd tracker over them and writes each
record's fields (their repr: full float precision; `t_processed_ns` left out) one a line:

    python3 bench/golden_records.py --out before.txt [--frames-cache /tmp/frames.npz]
    python3 bench/golden_records.py --out after.txt --frames-cache /tmp/frames.npz
    python3 bench/golden_records.py --compare before.txt after.txt

Run the first line on the tree before the change and the second on the tree after it (the same
cache, so both see the same pixels); `--compare` prints how many records differ and the first few.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this tree's movitd, not an installed one
sys.path.insert(0, str(Path(__file__).resolve().parent))

SIZES = ((1296, 972), (640, 480))


def render(seeds: int, n: int, gain: float, exposure_us: int, distances: list[float]) -> dict[str, np.ndarray]:
    from bench_speed import frames, scene
    out = {}
    for size in SIZES:
        for seed in range(seeds):
            _, _, renderer, _, _ = scene(seed, size, gain, exposure_us, distances[seed % len(distances)])
            out[f"{size[0]}x{size[1]}_{seed}"] = np.stack([f.image for f, _ in frames(renderer, n, exposure_us, gain)])
    return out


def records(cache: dict[str, np.ndarray], gain: float, exposure_us: int, distances: list[float]) -> list[str]:
    from bench_speed import FPS, scene
    from movitd.camera.base import Frame
    lines = []
    for key, images in cache.items():
        w, h = (int(v) for v in key.split("_")[0].split("x"))
        seed = int(key.split("_")[1])
        _, _, _, _, trackers = scene(seed, (w, h), gain, exposure_us, distances[seed % len(distances)])
        tracker = trackers["movitd"]
        for i, image in enumerate(images):
            t_ns = int(i / FPS * 1e9)
            r = tracker.process(Frame(image, i, t_ns, exposure_us, gain))
            fields = dataclasses.asdict(r)
            del fields["t_processed_ns"]
            if not fields.get("rejected", True):
                del fields["rejected"]  # (a field the records before it did not have, False on all of them)
            lines.append(f"{key} {i} {fields!r}")
    return lines


def compare(a: Path, b: Path) -> int:
    la, lb = a.read_text().splitlines(), b.read_text().splitlines()
    differ = [i for i, (x, y) in enumerate(zip(la, lb)) if x != y]
    print(f"{len(la)} against {len(lb)} records; {len(differ)} differ")
    for i in differ[:5]:
        print("-", la[i][:400])
        print("+", lb[i][:400])
    return 0 if not differ and len(la) == len(lb) else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path)
    ap.add_argument("--frames-cache", type=Path, default=Path("/tmp/golden_frames.npz"))
    ap.add_argument("--compare", nargs=2, type=Path)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--gain", type=float, default=6.0)
    ap.add_argument("--exposure-us", type=int, default=2500)
    ap.add_argument("--distances", default="375,450")
    a = ap.parse_args()
    if a.compare:
        return compare(*a.compare)
    distances = [float(d) for d in a.distances.split(",")]
    if a.frames_cache.exists():
        cache = dict(np.load(a.frames_cache))
    else:
        cache = render(a.seeds, a.frames, a.gain, a.exposure_us, distances)
        np.savez(a.frames_cache, **cache)
    from movitd.vision import edges
    print(f"kernel: {'built' if edges.compiled is not None else 'NOT BUILT'} ({edges.__file__})", file=sys.stderr)
    a.out.write_text("\n".join(records(cache, a.gain, a.exposure_us, distances)) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
