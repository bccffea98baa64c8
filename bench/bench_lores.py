"""Cheap pixels on the Pi path: what the zero-copy Y view and a "lores" ISP stream would save.

On the Pi, picamera2 can deliver a second, ISP-scaled YUV420 stream ("lores", at most the main
stream's size) from the same exposure at no CPU cost. movitd's acquisition (vision/search.py)
decimates the frame by 2 with cv2.resize(INTER_AREA) and runs ArUco on one tile of it per frame;
a 648x486 lores stream would hand it that decimated frame ready-made. This bench measures, on the
synthetic camera's realistic frames (cluttered background, noise at gain 2) at 1296x972 laid out
as the ISP does (rows padded to a 1344-byte stride), in one run and one core:

- the Y view movitd hands the detector vs. a copy of it (what the view saves per frame);
- ArUco on the padded view vs. on a contiguous copy (the view costs the detector nothing);
- full-frame ArUco vs. the half-size frame (what decimated acquisition buys: H1 already does it);
- the cv2.resize that lores would replace: whole frame and one acquisition tile (what lores saves);
- an acquisition tile decimated by 2, 3 and 4 (one resize, and by 4 also in two halvings as
  search.decimated does it): the resize, ArUco on it with the decimated tiles' threshold setting,
  and the configured ids found.

    taskset -c 0 python3 bench/bench_lores.py [--frames 12]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from movitd import config  # noqa: E402
from movitd.calibration import nominal_ov5647  # noqa: E402
from movitd.camera import make_camera  # noqa: E402
from movitd.vision.detect import MarkerDetector  # noqa: E402
from movitd.vision.geometry import marker_set  # noqa: E402
from movitd.vision.search import ACQUIRE_MAX_FACE_PX, ACQUIRE_MIN_FACE_PX, Search, decimated  # noqa: E402

SCENE = """\
camera: {{backend: synthetic, mode: [1296, 972], fps: 40, exposure_us: 4000, gain: 2.0,
          synthetic: {{seed: {seed}, realtime: false}}}}
markers:
  dictionary: DICT_4X4_50
  reference: {{id: 0, size_mm: 60}}
"""
STRIDE = 1344  # bcm2835 ISP: 1296-wide Y rows padded to 64 bytes


def timed(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best * 1e3, out


def isp_layout(image: np.ndarray) -> np.ndarray:
    """The frame as a view into a YUV420 buffer with padded rows, as PiCamera hands it over."""
    h, w = image.shape
    buf = np.full((h * 3 // 2, STRIDE), 128, np.uint8)
    buf[:h, :w] = image
    return buf[:h, :w]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=12)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cfg = config.parse(SCENE.format(seed=1))
    cal = nominal_ov5647(cfg.camera.mode)
    ids = set(marker_set(cfg.markers).owner()) | set(range(1, 21))
    detector = MarkerDetector(cfg.markers.dictionary, ids, cal)
    search = Search(detector, cal.size)
    rows: dict[str, list[float]] = {k: [] for k in (
        "copy", "quads_view", "quads_copy", "quads_half", "resize_frame", "resize_band", "resize_band_even",
        "quads_band_half", "tile_by2", "tile_by3", "tile_by4", "tile_by4_halvings", "quads_by2", "quads_by3", "quads_by4")}
    tile_ids = {2: 0, 3: 0, 4: 0}
    found_full = found_half = 0
    frames = 0
    for seed in range(1, 1 + max(1, args.frames // 4)):
        cam = make_camera(config.parse(SCENE.format(seed=seed)), cal, 4000)
        cam.open()
        try:
            for _ in range(4):
                frame = cam.read()
                view = isp_layout(frame.image)
                frame.release()
                frames += 1
                ms, copy = timed(lambda: np.ascontiguousarray(view))
                rows["copy"].append(ms)
                perim_full = (4 * ACQUIRE_MIN_FACE_PX, 4 * ACQUIRE_MAX_FACE_PX)
                perim_half = (perim_full[0] / 2, perim_full[1] / 2)
                ms, (q, i) = timed(lambda: detector.quads(view, perim_full))
                rows["quads_view"].append(ms)
                found_full += len(i)
                rows["quads_copy"].append(timed(lambda: detector.quads(copy, perim_full))[0])
                ms, half = timed(lambda: cv2.resize(view, (648, 486), interpolation=cv2.INTER_AREA))
                rows["resize_frame"].append(ms)
                ms, (q, i) = timed(lambda: detector.quads(half, perim_half))
                rows["quads_half"].append(ms)
                found_half += len(i)
                for x0, y0, x1, y1 in search.tiles:
                    band = view[y0:y1, x0:x1]
                    ms, small = timed(lambda: cv2.resize(band, (band.shape[1] // 2, band.shape[0] // 2),
                                                         interpolation=cv2.INTER_AREA))
                    rows["resize_band"].append(ms)
                    even = band[: band.shape[0] // 2 * 2, : band.shape[1] // 2 * 2]  # INTER_AREA's fast path: whole 2x2 cells
                    rows["resize_band_even"].append(timed(lambda: cv2.resize(
                        even, (even.shape[1] // 2, even.shape[0] // 2), interpolation=cv2.INTER_AREA))[0])
                    rows["quads_band_half"].append(timed(lambda: detector.quads(small, perim_half))[0])
                    for d in (2, 3, 4):  # as the acquisition runs a decimated tile: its threshold setting
                        cut = band[: band.shape[0] // d * d, : band.shape[1] // d * d]
                        ms, small = timed(lambda: cv2.resize(cut, (cut.shape[1] // d, cut.shape[0] // d),
                                                             interpolation=cv2.INTER_AREA))
                        rows[f"tile_by{d}"].append(ms)
                        ms, (q, i) = timed(lambda: detector.quads(small, (perim_full[0] / d, perim_full[1] / d),
                                                                  "decimated"))
                        rows[f"quads_by{d}"].append(ms)
                        tile_ids[d] += len(i)
                    rows["tile_by4_halvings"].append(timed(lambda: decimated(band, 4))[0])
        finally:
            cam.close()

    heights = "/".join(f"{x1 - x0}x{y1 - y0}" for x0, y0, x1, y1 in search.tiles)

    def p50(k: str) -> float:
        return float(np.median(rows[k]))

    print(f"{frames} synthetic frames 1296x972 (cluttered background), Y stride {STRIDE}, one core, "
          f"best of 3 per call, median over frames")
    print("| what | ms p50 | calls/frame |")
    print("|---|---|---|")
    print(f"| copy of the Y view (what the zero-copy view saves) | {p50('copy'):.3f} | 1 |")
    print(f"| ArUco, full frame, on the padded view | {p50('quads_view'):.2f} | 1 |")
    print(f"| ArUco, full frame, on a contiguous copy | {p50('quads_copy'):.2f} | 1 |")
    print(f"| ArUco, half-size frame (648x486) | {p50('quads_half'):.2f} | 1 |")
    print(f"| cv2.resize INTER_AREA, whole frame to 648x486 (lores would save) | {p50('resize_frame'):.3f} | 1 |")
    print(f"| acquisition tile (1 of {len(search.tiles)}), resize as search.py does it ({heights}) | "
          f"{p50('resize_band'):.3f} | 1 |")
    print(f"| acquisition tile, resize of its even rows and columns (lores would save) | {p50('resize_band_even'):.3f} | 1 |")
    print(f"| acquisition tile: ArUco at half size | {p50('quads_band_half'):.2f} | 1 |")
    for d, resize, quads in ((2, "tile_by2", "quads_by2"), (3, "tile_by3", "quads_by3"), (4, "tile_by4", "quads_by4")):
        print(f"| acquisition tile decimated by {d} (its threshold setting): resize {p50(resize):.3f} + ArUco {p50(quads):.3f} ms, "
              f"{tile_ids[d]} ids found over the tiles | {p50(resize) + p50(quads):.3f} | 1 |")
    print(f"| acquisition tile by 4 in two halvings (search.decimated) | {p50('tile_by4_halvings'):.3f} | 1 |")
    band = p50("resize_band_even") + p50("quads_band_half")
    print(f"\nview vs padded-copy detector ratio {p50('quads_copy') / p50('quads_view'):.2f} "
          f"(1.0: the detector takes the strided view as it is)")
    print(f"half-size vs full-frame ArUco: {p50('quads_view') / p50('quads_half'):.1f}x cheaper; markers found "
          f"{found_half} vs {found_full} over {frames} frames")
    print(f"an odd-height band takes INTER_AREA's generic path: {p50('resize_band') / p50('resize_band_even'):.0f}x "
          f"the resize of its even rows")
    print(f"lores would cut an acquiring frame's band from {band:.2f} ms to {p50('quads_band_half'):.2f} ms "
          f"({100 * p50('resize_band_even') / band:.1f} %), and nothing on a frame where every object is tracked")
    return 0


if __name__ == "__main__":
    sys.exit(main())
