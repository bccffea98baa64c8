"""`movitd predict`: the dissertation's performance model (chapter 5) as a planning tool.

    movitd predict sizes        [--camera c920|FILE] [--sizes-mm 26.7,53.3,80] [--distances-mm 200:1000:100]
    movitd predict map          --config CFG --object NAME [--camera-at X,Y,Z] [--look-at X,Y,Z] [--x A:B:STEP] [--y A:B:STEP]
    movitd predict trajectory   [JOINTS.csv] [--config CFG] [--age-group 3-5] [--limb arm] [--root-at X,Y,Z] [--yaw-deg 45]
    movitd predict requirements --config CFG [--height-mm 450]
    movitd predict bracelets    (the geometry table of hw/bracelets.md)

Every model run takes --noise-px (corner noise, 1 sigma per coordinate), --n trials (1000),
--seed, --csv FILE and --plot FILE.png (matplotlib: `pip install 'movitd[plot]'`).
Exit 0; `requirements` exits 1 when the set-up misses a requirement; bad input exits 2.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from .. import config as config_mod
from ..calibration import CalibrationError
from ..vision.geometry import bracelet_model, marker_set
from ..predict import bracelets, requirements
from ..predict.camera import ModelCamera, camera_for
from .args import positive_float, positive_int
from ..config import default_bracelets
from ..predict.kinematics import AGE_GROUPS, ModelInputError, age_group_for, limb_sizes, read_joint_csv
from ..predict.montecarlo import ErrorStats, NoiseModel
from ..predict.usecases import (DISSERTATION_SIZES_8Q_MM, axis_sizes, limb_to_camera, look_at, trajectory,
                                workspace_map)

# RMS corner error (detected - true) of movitd's detector on rendered crawling, measured at
# 0.16-0.24 px (tests/test_predict.py): the median is ~0.045 px, the RMS is set by the tails
DEFAULT_NOISE_PX = 0.2


def _floats(text: str, count: int | None = None) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if count is not None and len(vals) != count:
        raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers, got {text!r}")
    return vals


def _range(text: str) -> tuple[float, ...]:
    """A:B:STEP inclusive, or a comma list."""
    if ":" not in text:
        return _floats(text)
    try:
        a, b, step = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP:STEP, got {text!r}") from None
    if step <= 0 or b < a:
        raise argparse.ArgumentTypeError(f"{text!r}: STEP must be > 0 and STOP >= START")
    return tuple(float(x) for x in np.arange(a, b + step / 2, step))


def _common(p: argparse.ArgumentParser, config_required: bool = False, plot: bool = True) -> None:
    p.add_argument("--config", required=config_required, help="movitd config (markers, camera, motion)")
    p.add_argument("--camera", help="a calibration file, or c920 for the dissertation's Table 4.1 camera "
                                    "(default: the config's camera.calibration, else the nominal OV5647)")
    p.add_argument("--mode", type=lambda t: tuple(int(x) for x in t.lower().split("x")), metavar="WxH",
                   help="sensor mode the calibration is scaled to (default: camera.mode, 1296x972)")
    p.add_argument("--noise-px", type=float, default=DEFAULT_NOISE_PX,
                   help=f"corner noise, 1 sigma per coordinate (default {DEFAULT_NOISE_PX}; the dissertation's OpenCV 3.1 corners ~0.5)")
    p.add_argument("--n", type=positive_int, default=1000, help="Monte Carlo trials per pose (default 1000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--csv", type=Path, help="write the rows as CSV here")
    if plot:
        p.add_argument("--plot", type=Path, help="write a PNG plot here (needs matplotlib)")


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="case", required=True, metavar="CASE")
    p = sub.add_parser("sizes", help="marker sizes along the optical axis (Fig. 5.5), with Appendix A's closed form")
    _common(p)
    p.add_argument("--sizes-mm", type=_floats, default=DISSERTATION_SIZES_8Q_MM,
                   help="outer marker sizes 8q, white border included, as the dissertation quotes them (default 26.7,53.3,80)")
    p.add_argument("--distances-mm", type=_range, default=_range("200:1000:100"))
    p = sub.add_parser("map", help="error map over the workspace plane z = 0 at a camera pose (Fig. 5.4)")
    _common(p, config_required=True)
    p.add_argument("--object", default="reference", help="reference, a bracelet or a single of the config")
    p.add_argument("--camera-at", type=lambda t: _floats(t, 3), default=(0.0, 0.0, 450.0), help="X,Y,Z mm (world)")
    p.add_argument("--look-at", type=lambda t: _floats(t, 3), default=(0.0, 0.0, 0.0), help="X,Y,Z mm (world)")
    p.add_argument("--x", type=_range, default=_range("-200:200:50"), help="grid along x, START:STOP:STEP mm (a negative start: --x=-200:200:50)")
    p.add_argument("--y", type=_range, default=_range("-150:150:50"), help="grid along y, START:STOP:STEP mm")
    p = sub.add_parser("trajectory", help="a bracelet on a limb moving through joint-angle samples (5.4.3), "
                                          "with its speed and eq 3.8's exposure limit")
    _common(p)
    p.add_argument("joints", type=Path, nargs="?", default=SAMPLE_JOINTS,
                   help="CSV: t_s, theta1_deg, theta4_deg [, theta2_deg, theta3_deg, theta5_deg] (default: the "
                        "shipped sample, the dissertation's forward arm propulsion, section 2.4.4)")
    p.add_argument("--age-group", default=None,
                   help=f"Table 5.2 sizes: {', '.join(AGE_GROUPS)} (default: the group whose wrist or ankle fits "
                        f"the bracelet worn: --object's, the config's, or the default bracelets')")
    p.add_argument("--limb", choices=("arm", "leg"), default="arm")
    p.add_argument("--object", help="the config's bracelet to wear (default: a 5-face bracelet for the age group's limb)")
    p.add_argument("--root-at", type=lambda t: _floats(t, 3), default=(0.0, -150.0, 450.0),
                   help="shoulder/hip in the camera frame, X,Y,Z mm")
    p.add_argument("--yaw-deg", type=float, default=45.0, help="the motion plane's angle to the image plane")
    p.add_argument("--gamma", type=float, help="blur allowed in grid cells (default motion.blur_gamma, 0.5)")
    p = sub.add_parser("requirements", help="chapter 2's requirements against the configured set-up")
    _common(p, config_required=True, plot=False)
    p.add_argument("--height-mm", type=positive_float, default=450.0, help="camera above the infant's back (SIPPC-3: <= 470)")
    p.add_argument("--max-error-fraction", type=positive_float, default=0.1,
                   help="allowed p95 error of the smallest motion, as a fraction of it (default 0.1)")
    p.add_argument("--speed-window-s", type=positive_float, default=0.25)
    sub.add_parser("bracelets", help="the bracelet geometry table per age group (hw/bracelets.md)")


SAMPLE_JOINTS = Path(__file__).resolve().parents[1] / "shipped" / "joints-arm-forward-propulsion.csv"


class _Bad(Exception):
    """Bad input: one message, exit 2."""


def _load(args: argparse.Namespace):
    cfg = config_mod.load(args.config) if getattr(args, "config", None) else None
    mode = args.mode or (tuple(cfg.camera.mode) if cfg else (1296, 972))
    source = args.camera or (cfg.camera.calibration if cfg else None)
    cam = ModelCamera(camera_for(source, mode))
    if args.n < 1:
        raise _Bad(f"--n must be >= 1, got {args.n}")
    if args.noise_px < 0:
        raise _Bad(f"--noise-px must be >= 0, got {args.noise_px:g}")
    return cfg, cam, NoiseModel(args.noise_px, args.seed)


def _stats_cols(s: ErrorStats) -> dict[str, float]:
    return {"mean_mm": s.mean_mm, "rms_mm": s.rms_mm, "p68_mm": s.p68_mm, "p95_mm": s.p95_mm,
            "rms_x_mm": s.rms_axis_mm[0], "rms_y_mm": s.rms_axis_mm[1], "rms_z_mm": s.rms_axis_mm[2],
            "bias_z_mm": s.bias_mm[2], "lost": s.lost}


def _write_csv(rows: list[dict], path: Path | None) -> None:
    if path is None or not rows:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {path}")


def _emit(rows: list[dict], args: argparse.Namespace, title: str) -> None:
    """Table on stdout (and CSV if asked)."""
    print(title)
    if not rows:
        print("(no rows)")
        return
    keys = list(rows[0])

    def fmt(v) -> str:
        if isinstance(v, float):
            return "inf" if math.isinf(v) else "nan" if math.isnan(v) else f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"
        return str(v)
    cells = [[fmt(r[k]) for k in keys] for r in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    print("  ".join(k.rjust(w) for k, w in zip(keys, widths)))
    for c in cells:
        print("  ".join(v.rjust(w) for v, w in zip(c, widths)))
    _write_csv(rows, args.csv)


def _pyplot():
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise _Bad("--plot needs matplotlib, an optional extra: pip install 'movitd[plot]' "
                   "(or pip install matplotlib)") from None
    return plt


def _sizes(args, cfg, cam, noise) -> int:
    rows = axis_sizes(cam, noise, tuple(args.sizes_mm), tuple(args.distances_mm), args.n)
    out = [{"marker_8q_mm": r.outer_mm, "black_mm": r.black_mm, "distance_mm": r.distance_mm,
            **_stats_cols(r.stats), "error_pct": 100 * r.stats.rms_mm / r.distance_mm, "std_z_mm": r.std_z_mm,
            "A17_19_mm_per_px": r.per_px_mm, "A_iid_mm": r.iid_mm} for r in rows]
    _emit(out, args, f"marker sizes on the optical axis, facing the camera: {cam.calibration.source}, "
                     f"noise {noise.sigma_px:g} px, n = {args.n}\n"
                     "Monte Carlo with movitd's PoseSolver; A17_19 = Appendix A's error for a 1 px corner error "
                     "(the marker a pixel larger all round); A_iid = the same carried to independent noise of "
                     "this sigma (first order: compare with std_z_mm; bias_z_mm is second order)")
    if args.plot:
        plt = _pyplot()
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for outer in args.sizes_mm:
            rs = [r for r in rows if r.outer_mm == outer]
            ax.errorbar([r.distance_mm for r in rs], [r.stats.rms_mm for r in rs],
                        yerr=[r.std_z_mm for r in rs], marker="o", capsize=3, label=f"{outer:g} mm (8q) Monte Carlo")
            ax.plot([r.distance_mm for r in rs], [r.iid_mm for r in rs], "--", color="grey")
        ax.set_xlabel("distance along the optical axis (mm)")
        ax.set_ylabel("RMS position error (mm)")
        ax.set_title(f"{cam.calibration.source}, {noise.sigma_px:g} px; dashed: Appendix A")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def _object(cfg, name: str | None):
    ms = marker_set(cfg.markers)
    by_name = {m.name: m for m in ms.objects}
    if name not in by_name:
        raise _Bad(f"no object {name!r} in the config; it has {', '.join(by_name)}")
    return by_name[name]


def _map(args, cfg, cam, noise) -> int:
    model = _object(cfg, args.object)
    world_to_cam = look_at(np.array(args.camera_at), np.array(args.look_at))
    rows = workspace_map(model, world_to_cam, cam, noise, np.array(args.x), np.array(args.y), args.n)
    out = [{"x_mm": r.x_mm, "y_mm": r.y_mm, "distance_mm": r.distance_mm, "faces": r.faces, **_stats_cols(r.stats)}
           for r in rows]
    _emit(out, args, f"{model.name} on the plane z = 0, camera at {args.camera_at} looking at {args.look_at}: "
                     f"{cam.calibration.source}, noise {noise.sigma_px:g} px, n = {args.n}")
    if args.plot:
        plt = _pyplot()
        grid = np.array([r.stats.rms_mm for r in rows]).reshape(len(args.y), len(args.x))
        fig, ax = plt.subplots(figsize=(6.5, 5))
        im = ax.imshow(grid, origin="lower", extent=(min(args.x), max(args.x), min(args.y), max(args.y)),
                       aspect="equal", cmap="viridis")
        fig.colorbar(im, label="RMS position error (mm)")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"{model.name}, camera at {args.camera_at}")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def _age_group(args, cfg) -> tuple[str, str]:
    """(age group, why): stated, or from the diameter of the bracelet the limb wears."""
    if args.age_group is not None:
        return args.age_group, "given"
    bracelets = cfg.markers.bracelets if cfg is not None else default_bracelets()
    kind = "wrist" if args.limb == "arm" else "ankle"
    name = args.object if args.object in bracelets else next((n for n in bracelets if kind in n), None)
    if name is None:
        return "3-5", f"no {kind} bracelet in the config: the smallest infants"
    d = bracelets[name].diameter_mm
    source = "the config's" if cfg is not None else "the default"
    return age_group_for(d, args.limb), f"from {source} {name} bracelet, {d:g} mm"


def _trajectory(args, cfg, cam, noise) -> int:
    age_group, why = _age_group(args, cfg)
    args.age_group = age_group
    sizes = limb_sizes(age_group, args.limb)
    samples = read_joint_csv(args.joints)
    print(f"joints: {args.joints}; age group {age_group} months ({why})")
    if args.object:
        if cfg is None:
            raise _Bad("--object needs --config")
        model = _object(cfg, args.object)
    else:
        model = bracelet_model(f"{args.limb} bracelet", (1, 2, 3, 4, 5), sizes.diameter)
    gamma = args.gamma if args.gamma is not None else (cfg.motion.blur_gamma if cfg else 0.5)
    rows = trajectory(model, sizes, samples, limb_to_camera(np.array(args.root_at), args.yaw_deg), cam, noise,
                      gamma, args.n)
    out = [{"t_s": r.t_s, "x_mm": r.position_mm[0], "y_mm": r.position_mm[1], "z_mm": r.position_mm[2],
            "speed_mm_s": r.speed_mm_s, "t_exp_max_ms": r.t_exp_max_ms, "faces": r.faces, **_stats_cols(r.stats)}
           for r in rows]
    _emit(out, args, f"{model.name} ({len(model.faces)} faces, q {model.q_mm:.2f} mm) on a {args.age_group}-month "
                     f"{args.limb}, root at {args.root_at} mm, motion plane at {args.yaw_deg:g} deg: "
                     f"{cam.calibration.source}, noise {noise.sigma_px:g} px, n = {args.n}, gamma {gamma:g}")
    finite = [r.t_exp_max_ms for r in rows if math.isfinite(r.t_exp_max_ms)]
    if finite:
        print(f"fastest {max(r.speed_mm_s for r in rows):.0f} mm/s: exposure must stay <= {min(finite):.2f} ms")
    if args.plot:
        plt = _pyplot()
        fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
        t = [r.t_s for r in rows]
        axes[0].errorbar(t, [r.stats.mean_mm for r in rows],
                         yerr=[max(r.stats.p68_mm - r.stats.mean_mm, 0.0) for r in rows], fmt=".", capsize=2)
        axes[0].set_ylabel("error (mm)")
        axes[0].set_title(f"{model.name}: mean error, bars to the 68th percentile")
        axes[1].plot(t, [r.speed_mm_s for r in rows])
        axes[1].set_ylabel("speed (mm/s)")
        axes[2].plot(t, [min(r.t_exp_max_ms, 50.0) for r in rows])
        axes[2].set_ylabel("t_exp max (ms)")
        axes[2].set_xlabel("t (s)")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def _requirements(args, cfg, cam, noise) -> int:
    ms = marker_set(cfg.markers)
    rep = requirements.check(cfg, ms, cam, noise, height_mm=args.height_mm, n=args.n,
                             max_error_fraction=args.max_error_fraction, speed_window_s=args.speed_window_s)
    print("Table 2.3 from the kinematics (eq 5.1, 3-5-month sizes of Table 5.2):")
    for name, mm, ref in rep.table_2_3:
        print(f"  {name:30s} {mm:6.1f} mm   (dissertation {ref:.1f})")
    print(f"set-up: {cam.calibration.source}, camera {args.height_mm:g} mm above the back, noise {noise.sigma_px:g} px, "
          f"n = {args.n}; {rep.bracelet} in the reference frame: RMS {rep.stats.rms_mm:.2f} mm, p95 {rep.stats.p95_mm:.2f} mm")
    rows = [{"requirement": c.name, "needs": c.required, "predicted": c.predicted, "margin": c.margin,
             "verdict": "meets" if c.ok else "FAILS"} for c in rep.checks]
    for r in rows:
        print(f"  [{r['verdict']:5s}] {r['requirement']}: needs {r['needs']}; predicted {r['predicted']}; "
              f"margin x{r['margin']:.2f}")
    for w in rep.warnings:
        print(f"  warning: {w}")
    _write_csv(rows, args.csv)
    print("the set-up meets chapter 2's requirements" if rep.ok else "the set-up does NOT meet chapter 2's requirements")
    return 0 if rep.ok else 1


def main(args: argparse.Namespace) -> int:
    if args.case == "bracelets":
        print(bracelets.markdown() + "\n" + bracelets.band_markdown(), end="")
        return 0
    try:
        cfg, cam, noise = _load(args)
        if getattr(args, "plot", None):
            _pyplot()  # fail before the long run, not after it
        return {"sizes": _sizes, "map": _map, "trajectory": _trajectory, "requirements": _requirements}[args.case](
            args, cfg, cam, noise)
    except (_Bad, ModelInputError, CalibrationError, config_mod.ConfigError) as e:
        print(f"movitd predict: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"movitd predict: {e}", file=sys.stderr)
        return 2
