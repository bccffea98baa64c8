"""`movitd install-service [--uninstall] [--root DIR]`: put movitd under systemd, saying each step."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from ..install import InstallError, install, uninstall

log = logging.getLogger("movitd.install")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--uninstall", action="store_true",
                        help="disable and remove the unit (the user, an edited config and the session files stay)")
    parser.add_argument("--root", type=Path, default=Path("/"),
                        help="install into this root directory instead of the running system (images, tests)")
    parser.add_argument("--no-enable", dest="enable", action="store_false", help="install, but do not enable")


def main(args: argparse.Namespace) -> int:
    try:
        report = uninstall(args.root) if args.uninstall else install(args.root, enable=args.enable)
    except (InstallError, OSError) as e:
        log.error("install-service: %s", e)
        return 1
    for line in report.lines:
        print(line)
    for line in report.warnings:
        print(f"warning: {line}", file=sys.stderr)
    return 0
