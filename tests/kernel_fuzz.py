"""Property fuzz of every entry point of the compiled kernel: arguments drawn as the pipeline passes
them (right types and shapes, plausible values) with, at random, what it never should: NaN,
infinities, huge and tiny values, empty and huge arrays, wrong dtypes and shapes, misaligned,
strided, read-only or aliased buffers, None, lists, out-of-range counts. The property: the call
returns, or raises ValueError (the kernel's InputError), TypeError or OverflowError (the argument
parser's) -- it never crashes, and under AddressSanitizer and UBSan (setup.py's MOVITD_SANITIZE
build) it trips neither.

Shared by tests/test_kernel_fuzz.py (a few thousand cases per entry point, in CI under both
builds) and bench/fuzz_kernel.py (20,000 and more, for the notes).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

ALLOWED = (ValueError, TypeError, OverflowError)
SPECIALS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e308, 5e-324, 1e-300, 2.0 ** 63, -2.0 ** 63)
COUNTS = (0, -1, 1, 2, 3, 2 ** 31 - 1, -2 ** 31, 100)
W, H = 48, 40  # a plausible frame's size


class Gen:
    """Draws one call's arguments; `bad` is the chance that an argument is made wrong on purpose."""

    def __init__(self, draw, bad: float = 0.08):
        self.draw = draw
        self.rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
        self.bad = bad
        self.inputs: list[np.ndarray] = []

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def size(self, typical: tuple[int, ...] = (0, 1, 1, 2, 3, 5)) -> int:
        return int(self.rng.choice(typical)) if not self.chance(0.02) else int(self.rng.integers(50, 400))

    def values(self, kind: str, shape: tuple[int, ...]) -> np.ndarray:
        r = self.rng
        if kind == "px":
            v = r.uniform(-8, W + 8, shape)
        elif kind == "unit":
            v = r.uniform(-1, 1, shape)
        elif kind == "pos":
            v = r.uniform(0.1, 50, shape)
        elif kind == "rot":
            q, _ = np.linalg.qr(r.normal(size=(3, 3)))
            v = np.broadcast_to(q * np.sign(np.linalg.det(q)), shape).copy() if shape[-2:] == (3, 3) else r.normal(size=shape)
        elif kind == "k":
            v = np.array([500.0, 500.0, W / 2, H / 2])[: int(np.prod(shape))].reshape(shape) if shape == (4,) else r.normal(size=shape)
        elif kind == "mm":
            v = r.uniform(-50, 50, shape)
            if len(shape) and shape[-1] == 3:
                v[..., 2] += 300.0
        elif kind == "weights":
            v = r.dirichlet(np.ones(4), shape[0]) if len(shape) == 2 and shape[1] == 4 else r.random(shape)
        elif kind == "linspace":
            v = np.linspace(-1.0, 1.0, shape[0]) if shape else r.random(shape)
        elif kind == "along":
            v = np.linspace(0.15, 0.85, shape[0]) if shape else r.random(shape)
        elif kind == "lens":
            v = r.uniform(-2, 2, shape)
        elif kind == "spd":
            a = r.normal(size=(6, 6))
            v = (a @ a.T + np.eye(6)).reshape(shape) if int(np.prod(shape)) == 36 else r.random(shape)
        else:
            v = r.normal(0, 10, shape)
        if v.size and self.chance(0.15):  # a few special values where the pipeline's arithmetic could put them
            flat = v.reshape(-1)
            for _ in range(int(r.integers(1, 4))):
                flat[int(r.integers(0, flat.size))] = SPECIALS[int(r.integers(0, len(SPECIALS)))]
        return v

    def arr(self, shape: tuple[int, ...], kind: str = "any", dtype=np.float64, out: bool = False, optional: bool = False):
        """An array of `shape` (or, at random, wrong in one way)."""
        if optional and self.chance(0.2):
            return None
        if dtype == np.float64 or dtype == np.float32:
            with np.errstate(all="ignore"):  # a special value past float32's range is an infinity there
                a = self.values(kind, shape).astype(dtype)
        elif dtype == np.bool_:
            a = self.rng.random(shape) < 0.5
        elif dtype == np.int64:
            a = self.rng.integers(-2, 6, shape).astype(np.int64)
        else:
            a = self.rng.integers(0, 256, shape).astype(dtype)
        if self.chance(self.bad):
            a = self.wrong(a, out)
        elif not out:
            self.inputs.append(a)
        return a

    def wrong(self, a: np.ndarray, out: bool):
        how = self.rng.choice(["dtype", "shape", "empty", "misaligned", "strided", "readonly", "none", "list",
                               "alias", "scalar", "huge"])
        if how == "dtype":
            with np.errstate(all="ignore"):
                return a.astype([np.float32, np.int64, np.int32, np.uint8, np.bool_, np.float64,
                                 np.complex128][int(self.rng.integers(0, 7))])
        if how == "shape":
            return np.resize(a, tuple(max(0, s + int(self.rng.integers(-1, 2))) for s in a.shape) if a.ndim else (2,)).astype(a.dtype) \
                if self.chance(0.5) else a.reshape(-1) if a.ndim > 1 else a.reshape(1, -1)
        if how == "empty":
            return np.zeros((0,) + a.shape[1:], a.dtype)
        if how == "misaligned" and a.itemsize > 1:
            raw = np.zeros(a.nbytes + 1, np.uint8)
            m = np.frombuffer(raw.data, a.dtype, a.size, offset=1).reshape(a.shape)
            m[...] = a
            return m
        if how == "strided" and a.ndim:
            return np.repeat(a, 2, axis=0)[::2] if a.shape[0] > 1 else np.stack([a, a], axis=-1)[..., 0]
        if how == "readonly":
            a.flags.writeable = False
            return a
        if how == "none":
            return None
        if how == "list":
            return a.tolist()
        if how == "alias" and out and self.inputs:
            src = self.inputs[int(self.rng.integers(0, len(self.inputs)))]
            flat = src.reshape(-1).view(np.uint8)
            if flat.size >= a.nbytes and a.nbytes:
                return flat[: a.nbytes].view(a.dtype).reshape(a.shape)
            return a
        if how == "scalar":
            return float(self.rng.normal())
        if how == "huge":
            return np.zeros((3000,) + a.shape[1:], a.dtype)
        return a

    def num(self, lo: float, hi: float) -> float:
        if self.chance(self.bad):
            return SPECIALS[int(self.rng.integers(0, len(SPECIALS)))]
        return float(self.rng.uniform(lo, hi))

    def count(self, lo: int, hi: int) -> int:
        if self.chance(self.bad):
            return COUNTS[int(self.rng.integers(0, len(COUNTS)))]
        return int(self.rng.integers(lo, hi + 1))

    def gray(self):
        h, w = (H, W) if not self.chance(0.1) else (int(self.rng.integers(0, 4)), int(self.rng.integers(0, 4)))
        g = self.rng.integers(0, 256, (h, w)).astype(np.uint8)
        if self.chance(0.1):
            g = np.zeros((h, w + 7), np.uint8)[:, :w]  # a padded row stride, as a camera's Y plane
        if self.chance(self.bad):
            g = [g[::-1], g.astype(np.float64), g[:, ::2], g[..., None], None][int(self.rng.integers(0, 5))]
        return g

    def lens(self, optional: bool = True):
        rows, cols = int(self.rng.integers(1, 6)), int(self.rng.integers(1, 6))
        return self.arr((rows, cols, 2), "lens", np.float32, optional=optional)


def _profiles(g: Gen):
    m, p = g.size((1, 2, 3, 6)), g.size((2, 3, 5, 12))
    return (g.arr((m,), "along"), g.arr((p,), "linspace"), g.count(1, 8)), m


def _lens4(g: Gen):
    t = g.lens()
    return (t, t.copy() if isinstance(t, np.ndarray) else t, g.num(0, 8), 2.0 if not g.chance(0.2) else g.num(0.5, 4))


def measure(g: Gen):
    n = g.size()
    prof, m = _profiles(g)
    return ("measure", g.gray(), g.arr((n, 4, 2), "px"), prof, (g.num(0, 1), g.num(1.5, 20)),
            (g.num(0, 8), g.num(0, 40), g.num(0, 1)), _lens4(g), g.arr((n, 4, m, 2), out=True),
            g.arr((n, 4, m), dtype=np.bool_, out=True), g.chance(0.5))


def refine_pass(g: Gen):
    n = g.size()
    prof, m = _profiles(g)
    outs = tuple(g.arr(s, dtype=d, out=True) for s, d in (((n, 4, m, 2), np.float64), ((n, 4, m), np.bool_),
                                                            ((n, 4, 2), np.float64), ((n, 4, 2), np.float64),
                                                            ((n, 4, m), np.float64), ((n, 4, m), np.float64),
                                                            ((n, 4, 2), np.float64), ((n, 4, 2), np.float64)))
    return ("refine_pass", g.gray(), g.arr((n, 4, 2), "px"), g.arr((n, 4, 2), "px"), prof, (g.num(0, 1), g.num(1.5, 20)),
            (g.num(0, 8), g.num(0, 40), g.num(0, 1)), _lens4(g), outs, g.chance(0.5))


def track_passes(g: Gen):
    n = g.size()
    coarse, _ = _profiles(g)
    fine, _ = _profiles(g)
    return ("track_passes", g.gray(), g.arr((n, 4, 2), "px"), coarse, (g.num(0, 2), g.num(1.5, 30)), fine,
            (g.num(0, 1), g.num(1.5, 20)), g.count(1, 3), (g.num(0, 8), g.num(0, 40), g.num(0, 1)), _lens4(g),
            (g.num(1, 3), g.num(0, 0.1)), (g.arr((n, 4, 2), out=True), g.arr((n, 4, 2), out=True), g.arr((n, 6), out=True)))


def lookup(g: Gen):
    n = g.size()
    return ("lookup", g.lens(optional=False), g.num(0, 8), 2.0 if not g.chance(0.2) else g.num(0.5, 4),
            g.arr((n, 2), "px", out=True))


def fit(g: Gen):
    n, m = g.size(), g.size((1, 2, 5, 8))
    return ("fit", g.arr((n, 4, m, 2), "px"), g.arr((n, 4, m), dtype=np.bool_), g.arr((n, 4, 2), out=True),
            g.arr((n, 4, 2), out=True), g.arr((n, 4, m), out=True), g.arr((n, 4, m), out=True))


def corners(g: Gen):
    n, m = g.size(), g.size((1, 2, 5, 8))
    return ("corners", g.arr((n, 4, 2), "px"), g.arr((n, 4, 2), "unit"), g.arr((n, 4, m), "pos"), g.arr((n, 4, 2), "px"),
            g.arr((n, 4, 2), out=True))


def sides(g: Gen):
    n = g.size()
    return ("sides", g.arr((n, 4, 2), "px"), g.arr((n, 4), out=True))


def code(g: Gen):
    n, cells = g.size(), g.size((1, 4, 36))
    per = g.size((1, 4))
    return ("code", g.gray(), g.arr((n, 4, 2), "px"), g.arr((cells * per, 4), "weights"),
            g.arr((n, cells), dtype=np.uint8) if not g.chance(0.5) else (g.rng.random((n, cells)) < 0.5).astype(np.uint8),
            g.num(0, 40), g.count(0, 5), g.arr((n,), dtype=np.bool_, out=True))


def refine(g: Gen):
    n = g.size((0, 4, 8, 12))
    return ("refine", g.arr((n, 3), "mm"), g.arr((n, 2), "px"), g.arr((4,), "k"), g.arr((3, 3), "rot", out=True),
            g.arr((3,), "mm", out=True), g.count(0, 5), g.arr((n,), out=True), g.arr((6, 6), out=True))


def ippe_square(g: Gen):
    n = g.size()
    return ("ippe_square", g.arr((n, 4, 2), "px"), g.arr((4,), "k"), g.num(1, 40), g.arr((n, 2, 3, 3), out=True),
            g.arr((n, 2, 3), out=True), g.arr((n, 2), out=True))


def flat_fits(g: Gen):
    return ("flat_fits", g.arr((4, 2), "px"), g.arr((4,), "k"), g.num(1, 40), g.arr((3, 3), "rot"), g.arr((3,), "mm"),
            g.arr((4, 3), "mm"), g.num(-1, 1), g.count(0, 3), g.arr((2, 3, 3), out=True), g.arr((2, 3), out=True),
            g.arr((2, 4), out=True), g.arr((2, 6, 6), out=True), g.arr((2,), dtype=np.uint8, out=True))


def one_face(g: Gen):
    return ("one_face", g.arr((4, 2), "px"), g.arr((4,), "k"), g.num(1, 40), g.arr((3, 3), "rot"), g.arr((3,), "mm"),
            g.arr((3,), "unit"), g.arr((4, 3), "mm"), g.arr((3, 3), "rot"), g.arr((3,), "mm"), g.num(1, 4), g.count(0, 3),
            g.arr((3, 3), out=True), g.arr((3,), out=True), g.arr((6, 6), out=True), g.arr((2,), out=True))


def bracelet_search(g: Gen):
    n = g.size((1, 2, 3, 5, 17))
    prior = g.chance(0.5)
    return ("bracelet_search", g.arr((4 * n, 2), "px"), g.arr((4,), "k"), g.arr((n,), "pos"), g.arr((n, 3, 3), "rot"),
            g.arr((n, 3), "mm"), g.arr((n, 3), "unit"), g.arr((4 * n, 3), "mm"),
            g.arr((3, 3), "rot") if prior else None, g.arr((3,), "mm") if prior else None, g.count(0, 3), g.count(0, 5),
            g.num(0, 5), g.arr((3, 3), out=True), g.arr((3,), out=True), g.arr((6, 6), out=True), g.arr((3,), out=True))


def facing(g: Gen):
    n = g.size()
    return ("facing", g.arr((n, 3), "mm"), g.arr((n, 3), "unit"), g.arr((n, 4, 3), "mm"), g.arr((3, 3), "rot"),
            g.arr((3,), "mm"), g.num(-2, 1), g.arr((4,), "k"), g.lens(), g.num(0, 8), 2.0, g.arr((n, 4, 2), out=True),
            g.arr((n,), dtype=np.uint8, out=True))


def deskew(g: Gen):
    n, a, b = g.size(), g.size(), g.size()
    return ("deskew", g.arr((n, 4, 2), "px"), g.arr((n, 4), "px"), g.arr((a, 4, 2), "px"), g.arr((a, 4), "px"),
            g.arr((n,), dtype=np.int64), g.num(0.01, 0.1), g.arr((b, 4, 2), "px"), g.arr((b, 4), "px"),
            g.arr((n,), dtype=np.int64), g.num(0.02, 0.2), g.num(0, H), g.num(0, 1e-4), g.arr((n, 4, 2), out=True),
            g.arr((n, 2), out=True), g.arr((n,), out=True))


def smooth_step(g: Gen):
    motion = np.concatenate([g.values("rot", (3, 3)).ravel(), g.values("mm", (3,)), g.values("unit", (6,))])
    return ("smooth_step", motion if not g.chance(g.bad) else g.wrong(motion, False), g.num(0.001, 0.1),
            g.arr((3, 3), "rot"), g.arr((3,), "mm"), g.arr((6, 6), "spd"), g.arr((3,), "pos"),
            g.arr((19,), "pos", out=True),
            g.arr((18,), out=True), g.arr((6, 6), out=True), g.arr((6, 6), out=True))


def sigmas68(g: Gen):
    m = g.size()
    return ("sigmas68", g.arr((m, 6, 6), "spd"), g.arr((m,), "pos"), g.arr((m, 3), "mm"), g.arr((3, 3), "rot"),
            g.arr((3,), "mm"), g.arr((6, 6), "spd"), g.num(-1, 1), g.arr((m,), out=True))


def inverse6(g: Gen):
    return ("inverse6", g.arr((6, 6), "spd"), g.arr((6, 6), out=True))


def rotations(g: Gen):
    return ("rotations", g.arr((3, 3), "rot", optional=True), g.arr((3, 3), "rot", optional=True),
            g.arr((3,), "unit", optional=True), g.arr((3,), out=True, optional=True), g.arr((3, 3), out=True, optional=True))


ENTRIES = {f.__name__: f for f in (measure, refine_pass, track_passes, lookup, fit, corners, sides, code, refine,
                                   ippe_square, flat_fits, one_face, bracelet_search, facing, deskew, smooth_step,
                                   sigmas68, inverse6, rotations)}


def calls(entry: str, bad: float = 0.08):
    """A hypothesis strategy of (function name, arguments) for one entry point."""
    make = ENTRIES[entry]
    return st.composite(lambda draw: make(Gen(draw, bad)))()


def call(kernel, case: tuple) -> str:
    """Runs one case: 'ok', or the exception's type when it is one the property allows (else it propagates)."""
    name, *args = case
    try:
        getattr(kernel, name)(*args)
    except ALLOWED as e:
        return type(e).__name__
    return "ok"
