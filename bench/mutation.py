"""Mutation testing of the modules the robot depends on: do the tests catch small, realistic bugs?

Two sets of mutants, each run against the test files relevant to its module (TESTS below: a
per-module selection keeps a run short), in a copy of the working tree so that the tree itself is
never touched:

- the tool's: mutmut's mutation operators (mutmut 2.5.1, `pip install mutmut==2.5.1` into the
  venv; not a CI dependency, this is too slow for CI). Its own list of mutants per module is
  generated with mutmut's library (`mutmut.list_mutations`) and each is applied with
  `mutmut.mutate_file`; this script runs the tests per mutant, so that it can sample (`--sample N`
  per module: the first N of a seeded shuffle of its mutants, so a larger N holds a smaller one) and
  give each module its own tests. Without `--sample` every mutant runs.
- `--hand`: the patch files in bench/mutants/ (one hand-made bug each), applied with `patch -p1`; a
  patch the code has moved away from is said and left out (port it).

A mutant is killed when its tests fail (and the test that failed fails again alone: a kill it does
not repeat is "flaky", a timing test on a loaded machine), survives when they pass, and times out
when they run over 3x the unmutated run plus 15 s; only kills count in the score (killed / run).

    nice -n 19 .venv/bin/python bench/mutation.py --modules protocol,client --sample 20
    nice -n 19 .venv/bin/python bench/mutation.py --hand
    nice -n 19 .venv/bin/python bench/mutation.py --rerun run1.json   # the survivors again, after new tests
    nice -n 19 .venv/bin/python bench/mutation.py --sample 60 --resume run1.json --out run2.json  # run1 stopped

prints a table: module, mutants (generated), run, killed, survived, flaky, timeout, score; with `--out`,
every mutant's result as JSON (the survivors' changed lines too, to kill or explain).
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# module (movitd/<name>.py) -> the test files that speak for it; tests/test_boundaries_<stem>*.py join
# each automatically (the stem: the module's file name, e.g. "udp" for sinks/udp)
TESTS = {
    "protocol": ["test_protocol.py", "test_client.py"],
    "client": ["test_client.py", "test_udp.py"],
    "config": ["test_config.py", "test_configedit.py"],
    "notify": ["test_notify.py"],
    "sinks/base": ["test_serial.py", "test_udp.py", "test_file_sink.py"],
    "sinks/file": ["test_file_sink.py"],
    "sinks/serial": ["test_serial.py"],
    "sinks/udp": ["test_udp.py"],
    "status": ["test_health.py"],
    "health/server": ["test_health.py"],
    "vision/reference": ["test_reference.py"],
    "vision/pose": ["test_pose_tracked.py", "test_reference.py", "test_uncertainty.py"],
    "vision/detect": ["test_corner_checks.py", "test_edges.py"],  # (test_search.py too would cost 30-90 s a survivor)
    "vision/search": ["test_search.py"],
    "vision/behind": ["test_behind.py"],
}
EXTRA = {"sinks/base": ["base", "serial", "udp", "file"], "status": ["status", "health"],
         "health/server": ["health"], "protocol": ["protocol", "client"], "vision/pose": ["pose", "reference"]}
# soak-like tests (seconds each, behaviour pinned by faster tests too): left out of mutant runs, so
# a mutant only they would kill counts as a survivor
DESELECT = [
    "tests/test_health.py::test_fifty_concurrent_clients_and_pests_leave_the_tracking_rate_within_five_percent",
    "tests/test_health.py::test_a_flood_of_requests_gets_no_more_than_the_servers_cpu_share",
    "tests/test_notify.py::test_a_camera_out_for_3_s_is_reported_reopened_and_tracking_resumes_without_a_second_ready",
]
ORDER = list(TESTS)


def test_files(module: str, tree: Path) -> list[str]:
    stems = EXTRA.get(module, [module.rsplit("/", 1)[-1]])
    new = sorted({p for s in stems for p in glob.glob(str(tree / "tests" / f"test_boundaries_{s}*.py"))})
    # the targeted boundary tests first: with -x a killed mutant usually stops within a second
    return [os.path.relpath(p, tree) for p in new] + [f"tests/{t}" for t in TESTS[module]]


def copy_tree(dest: Path) -> None:
    """The tracked and untracked (not ignored) files, and the built kernel, precompiled."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.split()
    files += [os.path.relpath(p, ROOT) for p in glob.glob(str(ROOT / "movitd" / "**" / "*.so"), recursive=True)]
    for f in files:
        src = ROOT / f
        if src.is_file():
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / f)
    subprocess.run([sys.executable, "-m", "compileall", "-q", "movitd", "tests"], cwd=dest, check=True)


def drop_pyc(tree: Path, source: str) -> None:
    """A mutant keeps the file's size and often its mtime second: never let a stale .pyc stand in for it."""
    src = tree / source
    for p in (src.parent / "__pycache__").glob(src.stem + ".*.pyc"):
        p.unlink()


def run_tests(tree: Path, tests: list[str], timeout_s: float | None) -> tuple[str, float, str | None]:
    """(status, seconds, the first failed test). A kill is checked: the failed test alone runs again on
    the same mutant, and a kill it does not repeat is "flaky" (a timing test on a loaded machine), not
    counted as killed."""
    env = {**os.environ, "PYTHONPATH": str(tree), "MOVITD_REQUIRE_KERNEL": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-rf",
           *(a for d in DESELECT for a in ("--deselect", d))]
    t0 = time.monotonic()
    with tempfile.TemporaryFile("w+") as out:
        try:
            # its own session: a timed-out run's children (daemons, socat) go with it
            p = subprocess.Popen(cmd + tests, cwd=tree, env=env, stdout=out, stderr=subprocess.DEVNULL,
                                 start_new_session=True)
            rc = p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, 9)
            p.wait()
            return "timeout", time.monotonic() - t0, None
        if rc == 0:
            return "survived", time.monotonic() - t0, None
        out.seek(0)
        failed = next((line.split()[1] for line in out if line.startswith(("FAILED ", "ERROR "))), None)
    if failed is not None and "::" in failed:
        again = subprocess.run(cmd + [failed], cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True, timeout=timeout_s)
        if again.returncode == 0:
            return "flaky", time.monotonic() - t0, failed
    return "killed", time.monotonic() - t0, failed


def baseline(tree: Path, tests: list[str], label: str) -> float:
    status, seconds, _ = run_tests(tree, tests, None)
    if status != "survived":
        raise SystemExit(f"{label}: the unmutated tests fail ({' '.join(tests)}); fix them first")
    return 3.0 * seconds + 15.0


def tool_mutants(tree: Path, module: str, sample: int | None, seed: int, log, only: set | None = None,
                 skip: int = 0, progress=None, done: list | None = None) -> dict:
    """`only`: (line, mutated line) pairs to run (the survivors of an earlier run), instead of a sample.

    The sample is the first `sample` of a seeded shuffle of every mutant, so a larger sample holds a
    smaller one and `skip` draws only what a run of `skip` did not (to extend a run without redoing it).
    `done`: this module's results from a run that stopped (--resume): kept, and not run again."""
    import mutmut

    source = f"movitd/{module}.py"
    path = tree / source
    with contextlib.chdir(tree):
        ids = mutmut.list_mutations(mutmut.Context(filename=source))
    if only is not None:
        text = path.read_text()
        lines = {line for line, _ in only}  # (mutating the whole file per candidate costs ~0.1 s: those lines only)
        chosen = [k for k, mid in enumerate(ids) if mid.line_number + 1 in lines
                  and (mid.line_number + 1, mutmut.mutate(mutmut.Context(source=text, filename=source, mutation_id=mid))[0]
                       .split("\n")[mid.line_number].strip()) in only]
    else:
        order = list(range(len(ids)))
        random.Random(f"{seed}:{module}").shuffle(order)
        chosen = sorted(order[skip:sample])
    original = path.read_text()
    results = list(done or [])
    if done:
        seen = {(x["line"], x["after"]) for x in done}
        chosen = [k for k in chosen if (ids[k].line_number + 1, mutmut.mutate(mutmut.Context(
            source=original, filename=source, mutation_id=ids[k]))[0].split("\n")[ids[k].line_number].strip()) not in seen]
        log(f"{module}: {len(done)} kept from the stopped run, {len(chosen)} to run")
    tests = test_files(module, tree)
    timeout_s = baseline(tree, tests, module)
    row = {"module": module, "mutants": len(ids), "run": len(chosen) + len(done or []), "tests": tests,
           "results": results}
    try:
        for k in chosen:
            mid = ids[k]
            with contextlib.chdir(tree):
                _, mutated = mutmut.mutate_file(False, mutmut.Context(filename=source, mutation_id=mid))
            drop_pyc(tree, source)
            status, seconds, failed = run_tests(tree, tests, timeout_s)
            path.write_text(original)
            drop_pyc(tree, source)
            line = mid.line_number
            results.append({"line": line + 1, "before": original.split("\n")[line].strip(),
                            "after": mutated.split("\n")[line].strip(), "status": status, "s": round(seconds, 1),
                            "failed": failed})
            log(f"{module}:{line + 1} {status} ({seconds:.1f} s): {results[-1]['after']}")
            if progress:
                progress(row)
    finally:
        path.write_text(original)
        drop_pyc(tree, source)
    return row


def hand_mutants(tree: Path, log) -> list[dict]:
    rows: dict[str, dict] = {}
    budgets: dict[str, float] = {}
    for patch in sorted((ROOT / "bench" / "mutants").glob("*.patch")):
        text = patch.read_text()
        source = next(line[6:] for line in text.splitlines() if line.startswith("+++ b/"))
        module = source[len("movitd/"):-len(".py")]
        tests = test_files(module, tree)
        if subprocess.run(["patch", "-s", "-p1", "--dry-run", "-i", str(patch)], cwd=tree,
                          capture_output=True).returncode:
            # the code it was made for has changed: said, not counted (port it to the new code)
            log(f"{patch.name}: does not apply to this tree; left out")
            continue
        if module not in budgets:
            budgets[module] = baseline(tree, tests, module)
        subprocess.run(["patch", "-s", "-p1", "-i", str(patch)], cwd=tree, check=True)
        drop_pyc(tree, source)
        try:
            status, seconds, failed = run_tests(tree, tests, budgets[module])
        finally:
            subprocess.run(["patch", "-s", "-R", "-p1", "-i", str(patch)], cwd=tree, check=True)
            drop_pyc(tree, source)
        row = rows.setdefault(module, {"module": module, "mutants": 0, "run": 0, "tests": tests, "results": []})
        row["mutants"] += 1
        row["run"] += 1
        row["results"].append({"patch": patch.name, "why": text.splitlines()[0], "status": status,
                               "s": round(seconds, 1), "failed": failed})
        log(f"{patch.name}: {status} ({seconds:.1f} s)")
    return list(rows.values())


def table(rows: list[dict]) -> str:
    kinds = ("killed", "survived", "flaky", "timeout")
    lines = [f"{'module':18} {'mutants':>7} {'run':>5} " + " ".join(f"{k:>8}" for k in kinds) + f" {'score':>6}"]
    tot = dict.fromkeys(("mutants", "run", *kinds), 0)
    for r in rows:
        c = {k: sum(1 for x in r["results"] if x["status"] == k) for k in kinds}
        tot["mutants"] += r["mutants"]
        for k, v in c.items():
            tot[k] += v
        n = len(r["results"])
        tot["run"] += n
        lines.append(f"{r['module']:18} {r['mutants']:7} {n:5} " + " ".join(f"{c[k]:8}" for k in kinds)
                     + f" {100.0 * c['killed'] / n if n else 0:5.1f}%")
    n = tot["run"]
    lines.append(f"{'all':18} {tot['mutants']:7} {n:5} " + " ".join(f"{tot[k]:8}" for k in kinds)
                 + f" {100.0 * tot['killed'] / n if n else 0:5.1f}%")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--modules", default=",".join(ORDER), help="comma-separated, of: " + ", ".join(ORDER))
    ap.add_argument("--sample", type=int, default=None, help="mutants per module, drawn at random (seeded)")
    ap.add_argument("--seed", type=int, default=29)
    ap.add_argument("--skip", type=int, default=0, help="leave out the first SKIP of the sample (a run of --sample SKIP did them)")
    ap.add_argument("--hand", action="store_true", help="the patches of bench/mutants/ instead of mutmut's")
    ap.add_argument("--out", type=Path, help="every mutant's result as JSON")
    ap.add_argument("--rerun", type=Path, help="an earlier run's --out: run its survivors (and timeouts) again")
    ap.add_argument("--resume", type=Path, help="the --out of a run that stopped: keep its results, run the rest")
    args = ap.parse_args()
    modules = [m.strip() for m in args.modules.split(",") if m.strip()]
    unknown = [m for m in modules if m not in TESTS]
    if unknown:
        ap.error(f"unknown module(s) {unknown}; one of {ORDER}")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix="movitd-mutation-") as tmp:
        tree = Path(tmp)
        copy_tree(tree)
        rows = []
        current: list[dict] = []  # the module under way (its results so far)
        try:
            if args.hand:
                rows = hand_mutants(tree, log)
            else:
                again = None
                if args.rerun:
                    again = {r["module"]: {(x["line"], x["after"]) for x in r["results"] if x["status"] != "killed"}
                             for r in json.loads(args.rerun.read_text())}
                    modules = [m for m in modules if again.get(m)]
                def progress(row: dict) -> None:  # as it goes: a long run stopped early keeps what it measured
                    current[:] = [row]
                    if args.out:
                        args.out.write_text(json.dumps(rows + [row], indent=1))

                stopped = {r["module"]: r["results"] for r in json.loads(args.resume.read_text())} if args.resume else {}
                for m in modules:
                    rows.append(tool_mutants(tree, m, args.sample, args.seed, log, None if again is None else again[m],
                                             args.skip, progress, stopped.get(m)))
        finally:
            if args.out:  # with the module under way when it stopped (--resume takes it up)
                args.out.write_text(json.dumps(rows + [r for r in current if r not in rows], indent=1))
    kind = "hand-made mutants (bench/mutants/)" if args.hand else f"the survivors of {args.rerun}, again" if args.rerun \
        else f"mutmut 2.5.1 mutants{'' if args.sample is None else f', a seeded sample of {args.sample} per module (seed {args.seed})'}"
    print(f"{kind}; score = killed / run\n{table(rows)}")


if __name__ == "__main__":
    main()
