"""`movitd calibrate-exposure`: exposure from the speed budget, gain tuned on live frames."""

from __future__ import annotations

import argparse
import sys

from .. import calibration, config, configedit
from ..calibrate_exposure import report, run
from ..camera.base import CameraError, EndOfStream


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="/etc/movitd/movitd.yaml", help="config file (YAML)")
    parser.add_argument("--write", action="store_true", help="store camera.exposure_us and camera.gain in the config")
    parser.add_argument("--seconds", type=float, default=3.0, help="how long to check the detection rate")


def main(args: argparse.Namespace) -> int:
    try:
        cfg = config.load(args.config)
    except config.ConfigError as e:
        print(f"movitd calibrate-exposure: {e}", file=sys.stderr)
        return 2
    try:
        result, plan = run(cfg, args.seconds)
    except (CameraError, EndOfStream, calibration.CalibrationError, ValueError) as e:
        print(f"movitd calibrate-exposure: {e}", file=sys.stderr)
        return 1
    print(report(cfg, result, plan))
    if args.write:
        try:
            configedit.write_camera_values(cfg.source, {"exposure_us": plan.exposure_us, "gain": result.gain})
        except (OSError, config.ConfigError) as e:
            print(f"movitd calibrate-exposure: {cfg.source} not changed: {e}", file=sys.stderr)
            return 1
        print(f"wrote camera.exposure_us {plan.exposure_us} and camera.gain {result.gain:g} to {cfg.source}")
    return 0
