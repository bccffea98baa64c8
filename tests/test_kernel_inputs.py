"""What the compiled kernel does with input its arithmetic cannot take: each of issue 27's
reproducers, run in a subprocess of its own so that a crash fails its test (a segfault is an exit
status, not a dead test run), must raise a clean ValueError naming the argument, or give the right
answer. Before the argument specs (movitd/vision/kernels/args.c) these crashed, read outside the
frame, or answered garbage."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from movitd.vision import edges

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(edges.compiled is None, reason="the compiled kernel is not built here")

PRELUDE = """\
import math, sys
import kernel_build  # the sanitizer build, when MOVITD_KERNEL_DIR names one
import numpy as np
from movitd.calibration import nominal_ov5647
from movitd.vision import edges, shutter
from movitd.vision.detect import MarkerDetector
from movitd.vision.edges import EdgeProfiles, LensMap
K = edges.compiled
CAL = nominal_ov5647((1296, 972))
LENS = LensMap(CAL.camera_matrix, CAL.dist_coeffs, CAL.size)
NO_LENS = LensMap(CAL.camera_matrix, np.zeros(5), CAL.size)
GRAY = np.full((120, 160), 200, np.uint8)
GRAY[40:80, 50:110] = 30
QUADS = np.array([[[50.0, 40.0], [110.0, 40.0], [110.0, 80.0], [50.0, 80.0]]])
ALONG = np.linspace(0.15, 0.85, 6)
ACROSS = np.linspace(-1.0, 1.0, 12)

def refused(call, *names):
    try:
        call()
    except ValueError as e:
        msg = str(e)
        assert all(n in msg for n in names), msg
        print("REFUSED", msg)
        return
    raise AssertionError("accepted")
"""


def run(body: str, timeout: float = 60.0) -> str:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]))
    try:
        p = subprocess.run([sys.executable, "-c", PRELUDE + textwrap.dedent(body)], capture_output=True, text=True,
                           env=env, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        pytest.fail(f"no answer within {timeout} s")
    assert p.returncode == 0, f"exit status {p.returncode} (a negative one is a signal: -11 a segfault)\n{p.stderr[-3000:]}"
    return p.stdout


def test_nan_in_a_code_quads_later_corners_reads_as_no_match():
    # quad_box skipped NaN in corners 1-3, the quad passed as inside the frame and NaN was cast to an index
    out = run("""
        det = MarkerDetector("DICT_4X4_50", {3}, CAL)
        for k in (1, 2, 3):
            q = QUADS.copy()
            q[0, k, 0] = math.nan
            assert det.code_matches(GRAY, q, [3]).tolist() == [False]
            q[0, k] = (1e300, -1e300)
            assert det.code_matches(GRAY, q, [3]).tolist() == [False]
        print("OK")
    """)
    assert "OK" in out


@pytest.mark.parametrize("weights", ["non-convex", "huge", "nan"])
def test_code_refuses_cell_weights_that_leave_the_quad(weights):
    out = run(f"""
        w = np.full((144, 4), 0.25)
        w[7] = {{"non-convex": (50.0, -49.0, 0.0, 0.0), "huge": (1e300, 0.0, 0.0, 0.0), "nan": (math.nan, 1, 0, 0)}}["{weights}"]
        refused(lambda: K.code(GRAY, QUADS, w, np.ones((1, 36), np.uint8), 20.0, 3, np.zeros(1, np.bool_)),
                "code", "weights")
    """)
    assert "REFUSED" in out


@pytest.mark.parametrize("case", ["nan", "int64", "zeros with max_half -1e308", "not evenly spaced"])
def test_measure_refuses_profiles_across_it_cannot_step(case):
    # a NaN in `across` slipped past the smin/smax loop into the fixed-point sampling's cast
    out = run(f"""
        case = "{case}"
        across = ACROSS.copy()
        max_half = 12.0
        if case == "nan":
            across[5] = math.nan
        elif case == "zeros with max_half -1e308":
            across[:] = 0.0
            max_half = -1e308
        elif case == "not evenly spaced":
            across[3] += 0.01
        prof = EdgeProfiles(ALONG, across, 6)
        if case == "int64":
            bad = np.round(ACROSS).astype(np.int64)  # -1 read as a float64 is a NaN
            prof.across, prof.pattern = bad, (prof.along, bad, 6)
        name = "across"
        refused(lambda: prof.measure(GRAY, QUADS, 0.35, max_half, LENS), "measure", name)
        refused(lambda: prof.corners_pass(GRAY, QUADS, QUADS, 0.35, max_half, LENS), "refine_pass", name)
        good = EdgeProfiles(ALONG, ACROSS, 6)
        refused(lambda: edges.track_passes(GRAY, QUADS, prof, 0.35, max_half, good, 0.35, 12.0, 2, LENS, 1.5),
                "track_passes", name)
    """)
    assert out.count("REFUSED") == 3


def test_measure_refuses_a_nan_half_width():
    out = run("""
        prof = EdgeProfiles(ALONG, ACROSS, 6)
        refused(lambda: prof.measure(GRAY, QUADS, 0.35, math.nan, LENS), "measure", "max_half")
        refused(lambda: prof.measure(GRAY, QUADS, math.nan, 12.0, LENS), "measure", "halfwidth_q")
        refused(lambda: prof.measure(GRAY, QUADS, 0.35, -1e308, LENS), "measure", "max_half")
    """)
    assert out.count("REFUSED") == 3


@pytest.mark.parametrize("shape", [(0, 160), (120, 0)])
def test_an_empty_frame_is_refused(shape):
    # sample() clamped to -1 in a frame with no rows or columns: a heap-buffer-overflow under ASan
    out = run(f"""
        prof = EdgeProfiles(ALONG, ACROSS, 6)
        empty = np.zeros({shape}, np.uint8)
        refused(lambda: prof.measure(empty, QUADS, 0.35, 12.0, LENS), "measure", "gray", "empty")
        det = MarkerDetector("DICT_4X4_50", {{3}}, CAL)
        refused(lambda: det.code_matches(empty, QUADS, [3]), "code", "gray")
    """)
    assert out.count("REFUSED") == 2


def test_a_profile_ending_a_hair_inside_the_frame_reads_no_column_past_it():
    # the fixed-point steps' rounding could carry a profile's last sample past the double test's
    # end: column w of a view into a wider buffer (which the frame does not own) must never be read
    out = run("""
        prof = EdgeProfiles(ALONG, ACROSS, 6)
        rng = np.random.default_rng(5)
        wide = np.full((120, 200), 255, np.uint8)
        wide[:, :160] = GRAY
        view = wide[:, :160]
        for trial in range(3000):
            x = 159.0 - 12.0 * rng.uniform(0.99, 1.01) - rng.uniform(0, 1e-6)
            q = np.array([[[x - 60, 40.0], [x, 40.0 + rng.uniform(-1, 1)], [x, 80.0], [x - 60, 80.0]]])
            a = prof.measure(view, q, 0.35, 12.0, NO_LENS)[0]
            b = prof.measure(np.ascontiguousarray(view), q, 0.35, 12.0, NO_LENS)[0]
            assert np.array_equal(a, b, equal_nan=True), trial
        print("OK")
    """)
    assert "OK" in out


@pytest.mark.parametrize("case", ["int64 quads", "float32 for float64", "unaligned", "out aliasing quads",
                                  "non-contiguous", "read-only out", "a list"])
def test_sides_refuses_what_is_not_n_by_4_by_2_float64(case):
    # byte counts alone let an int64 quad give [0, 0, 0, 0] and a float32 (2, 4, 2) pass for a float64 (1, 4, 2)
    out = run(f"""
        case = "{case}"
        q = QUADS.copy()
        out = np.empty((1, 4))
        if case == "int64 quads":
            q = q.astype(np.int64)
        elif case == "float32 for float64":
            q = np.concatenate([QUADS, QUADS]).astype(np.float32)
        elif case == "unaligned":
            raw = np.zeros(8 * 8 + 1, np.uint8)
            q = np.frombuffer(raw.data, np.float64, 8, offset=1).reshape(1, 4, 2)
        elif case == "out aliasing quads":
            q = np.concatenate([QUADS, QUADS])
            out = q.reshape(-1)[:8].reshape(2, 4)
        elif case == "non-contiguous":
            q = np.concatenate([QUADS, QUADS], axis=1)[:, ::2]
        elif case == "read-only out":
            out.flags.writeable = False
        elif case == "a list":
            q = QUADS.tolist()
        name = "out" if case in ("out aliasing quads", "read-only out") else "quads"
        refused(lambda: K.sides(q, out), "sides", name)
    """)
    assert "REFUSED" in out


def test_a_lens_table_must_be_float32():
    out = run("""
        table = np.zeros((10, 10, 2), np.int32)
        refused(lambda: K.lookup(table, 16.0, 2.0, np.zeros((3, 2))), "lookup", "table", "float32")
        refused(lambda: K.lookup(LENS.to_ideal, 16.0, 0.0, np.zeros((3, 2))), "lookup", "step")
    """)
    assert out.count("REFUSED") == 2


def test_passes_and_iterations_are_bounded():
    # 2**31 - 1 passes held the tracking thread for hours with the GIL released
    out = run("""
        prof = EdgeProfiles(ALONG, ACROSS, 6)
        refused(lambda: edges.track_passes(GRAY, QUADS, prof, 0.35, 12.0, prof, 0.35, 12.0, 2**31 - 1, LENS, 1.5),
                "track_passes", "passes")
        R, t = np.eye(3), np.array([0.0, 0.0, 300.0])
        obj = np.array([[-10.0, 10, 0], [10, 10, 0], [10, -10, 0], [-10, -10, 0]])
        refused(lambda: K.refine(obj, np.zeros((4, 2)), LENS.kc, R, t, 2**31 - 1, np.empty(4), np.empty((6, 6))),
                "refine", "iterations")
    """, timeout=30)
    assert out.count("REFUSED") == 2


def test_the_pose_kernels_refuse_intrinsics_that_are_not_finite():
    out = run("""
        k = LENS.kc.copy()
        k[2] = math.nan
        refused(lambda: K.ippe_square(QUADS, k, 1.0, np.empty((1, 2, 3, 3)), np.empty((1, 2, 3)), np.empty((1, 2))),
                "ippe_square", "k")
        refused(lambda: K.ippe_square(QUADS, LENS.kc, math.inf, np.empty((1, 2, 3, 3)), np.empty((1, 2, 3)),
                                      np.empty((1, 2))), "ippe_square", "size")
    """)
    assert out.count("REFUSED") == 2


def test_the_numpy_deskew_copies_faces_when_the_frame_before_had_none():
    # it indexed the earlier frame's (empty) corners with -1's replacement 0: IndexError
    out = run("""
        now, rows = QUADS.copy(), QUADS[..., 1].copy()
        none, none_rows = np.empty((0, 4, 2)), np.empty((0, 4))
        k = np.full(1, -1, np.int64)
        out, vel, gain = np.empty((1, 4, 2)), np.empty((1, 2)), np.empty(1)
        shutter._deskew(now, rows, none, none_rows, k, 0.025, none, none_rows, k, 0.05, 485.5, 2.3e-5, out, vel, gain)
        assert np.array_equal(out, now) and vel.tolist() == [[0.0, 0.0]] and gain.tolist() == [1.0]
        # seen the frame before, not the one before that (which had no faces): the line, as the kernel's
        then = now + 1.0
        k1 = np.zeros(1, np.int64)
        args = (now, rows, then, rows, k1, 0.025, none, none_rows, k, 0.05, 485.5, 2.3e-5)
        shutter._deskew(*args, out, vel, gain)
        out2, vel2, gain2 = np.empty((1, 4, 2)), np.empty((1, 2)), np.empty(1)
        K.deskew(*args, out2, vel2, gain2)
        assert np.allclose(out, out2, rtol=0, atol=1e-9) and np.allclose(vel, vel2) and np.allclose(gain, gain2)
        print("OK")
    """)
    assert "OK" in out


def test_a_frame_the_kernel_refuses_is_dropped_counted_and_tracking_goes_on(monkeypatch):
    # the safety net behind the checks: whatever input of a frame the kernel refuses, the loop
    # does not die; the frame's record sees nothing, says `rejected`, and /status counts it
    from movitd import config
    from movitd.camera.base import Frame
    from movitd.calibration import nominal_ov5647
    from movitd.pipeline import Tracker
    from movitd.sim.render import Renderer
    from movitd.status import StatusBoard
    from movitd.vision import detect
    from movitd.vision.geometry import marker_set

    cfg = config.parse("camera: {backend: synthetic, mode: [640, 480], synthetic: {seed: 1, background: clean}}\n"
                       "markers: {dictionary: DICT_4X4_50, reference: {id: 0, size_mm: 60}}\n")
    cal = nominal_ov5647(cfg.camera.mode)
    renderer, tracker = Renderer(cfg, cal), Tracker(marker_set(cfg.markers), "DICT_4X4_50", cal)
    board = StatusBoard(cfg, cal)
    frames = [Frame(*renderer.render(i / 40, 4000, 2.0, t_ns=i * 25_000_000)[:1], i, i * 25_000_000, 4000, 2.0)
              for i in range(8)]
    real = detect.MarkerDetector.code_matches

    def poisoned(self, gray, quads, marker_ids):  # a prediction gone NaN, past the kernel's per-face handling
        return real(self, gray[:0], quads, marker_ids)

    records = []
    for i, frame in enumerate(frames):
        with monkeypatch.context() as m:
            if i == 3:
                m.setattr(detect.MarkerDetector, "code_matches", poisoned)
            records.append(tracker.process(frame))
        board.on_frame(frame, records[-1], 1.0)
    assert records[3].rejected and not records[3].reference.valid
    assert not any(o.valid for o in records[3].limbs.values())
    assert tracker.rejected_frames == 1 and board.summary()["camera"]["rejected_frames"] == 1
    assert records[2].reference.valid and records[-1].reference.valid  # tracking went on
