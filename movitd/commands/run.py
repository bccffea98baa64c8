"""`movitd run`: the daemon's front door. Loads the config, builds the Service, wires the signals."""

from __future__ import annotations

import argparse
import logging
import signal

from .. import calibration as calib
from .. import config as config_mod
from ..service import Service

log = logging.getLogger("movitd")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="/etc/movitd/movitd.yaml", help="config file (YAML)")
    parser.add_argument("--frames", type=int, default=None, help="stop after this many frames")


def main(args: argparse.Namespace) -> int:
    try:
        cfg = config_mod.load(args.config)
        service = Service(cfg)
    except (config_mod.ConfigError, calib.CalibrationError, ValueError) as e:
        log.error("%s", e)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: service.stop())
    signal.signal(signal.SIGINT, lambda *_: service.stop())
    return service.run(max_frames=args.frames)
