"""The compiled kernel fuzzed at length, for the notes: tests/kernel_fuzz.py's cases, 20,000 per entry
point by default, plus as many pipeline-shaped ones (right types and shapes, special values inside)
for the edge kernels; best run on the AddressSanitizer + UBSan build, where any report aborts the run:

    MOVITD_SANITIZE=1 python3 setup.py build_ext -b build/asan -t build/asan-tmp
    ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1 \\
      MOVITD_KERNEL_DIR=build/asan LD_PRELOAD=$(gcc -print-file-name=libasan.so) python3 bench/fuzz_kernel.py

It prints, per entry point, the cases run and how they ended (returned, or which exception the
argument checks raised) and the time; reaching the end of the table under the sanitizers means 0 reports.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import kernel_build  # noqa: E402  (the sanitizer build, when MOVITD_KERNEL_DIR names one)
import kernel_fuzz  # noqa: E402
import numpy as np  # noqa: E402

PIPELINE_SHAPED = ("measure", "refine_pass", "track_passes", "code")


def fuzz(kernel, entry: str, cases: int, bad: float, rng_seed: int) -> tuple[Counter, float]:
    """`cases` calls of one entry point. The cases are tests/kernel_fuzz.py's, each drawn from a seed of
    its own: the same generator the hypothesis test drives, without hypothesis's per-case cost (here
    nothing is shrunk: a crash under the sanitizers is reported with its stack by the sanitizer)."""
    outcomes: Counter = Counter()
    seeds = np.random.default_rng([rng_seed, sorted(kernel_fuzz.ENTRIES).index(entry), int(bad * 100)])
    make = kernel_fuzz.ENTRIES[entry]
    t0 = time.perf_counter()
    for _ in range(cases):
        s = int(seeds.integers(0, 2 ** 32 - 1))
        outcomes[kernel_fuzz.call(kernel, make(kernel_fuzz.Gen(lambda _strategy: s, bad)))] += 1
    return outcomes, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=20_000, help="per entry point")
    ap.add_argument("--seed", type=int, default=27)
    ap.add_argument("--entries", default=",".join(sorted(kernel_fuzz.ENTRIES)))
    a = ap.parse_args()
    from movitd.vision import edges
    kernel = edges.compiled
    print(f"kernel: {kernel.__file__} ({'the sanitizer build' if kernel_build.LOADED else 'the package build'})")
    print("| entry point | cases | wrong arguments | returned | ValueError | TypeError | OverflowError | s |")
    print("|-------------|------:|-----------------|---------:|-----------:|----------:|--------------:|--:|")
    total = 0
    runs = [(e, 0.08) for e in a.entries.split(",")] + [(e, 0.0) for e in a.entries.split(",") if e in PIPELINE_SHAPED]
    for entry, bad in runs:
        outcomes, seconds = fuzz(kernel, entry, a.cases, bad, a.seed)
        n = sum(outcomes.values())
        total += n
        value = outcomes["ValueError"] + outcomes["InputError"]
        print(f"| {entry} | {n} | {'8 % of them' if bad else 'none (pipeline-shaped)'} | {outcomes['ok']} | {value} | "
              f"{outcomes['TypeError']} | {outcomes['OverflowError']} | {seconds:.0f} |", flush=True)
    print(f"{total} cases, no crash{' and no sanitizer report' if kernel_build.LOADED else ''}")


if __name__ == "__main__":
    main()
