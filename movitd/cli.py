"""`movitd COMMAND ...`: each command lives in its own module, imported only when it is run.

A command module provides `configure(parser)` to declare its arguments and `main(args) -> int`.
Importing lazily keeps `movitd --help` and boot fast on a Pi 3.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from . import __version__, logs

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("movitd.commands.run", "run the tracking daemon on the configured camera and outputs"),
    "track": ("movitd.commands.track", "track a recorded video or image folder, one record per frame"),
    "calibrate-exposure": ("movitd.commands.calibrate_exposure", "set exposure from the speed budget and tune gain on live frames"),
    "calibrate-camera": ("movitd.commands.calibrate_camera", "intrinsic calibration from ChArUco photos"),
    "markers": ("movitd.commands.markers", "print markers, bracelets and calibration boards"),
    "predict": ("movitd.commands.predict", "the performance model: errors, exposure limits, the requirements check"),
    "listen": ("movitd.commands.listen", "receive and print the stream, as the gesture computer would"),
    "status": ("movitd.commands.status", "print the running daemon's status from its health endpoint"),
    "install-service": ("movitd.commands.install_service", "install (or --uninstall) the systemd unit, the service user and /etc/movitd/"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="movitd", description="MoViT tracking daemon")
    parser.add_argument("--version", action="version", version=f"movitd {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = next((a for a in argv if a in COMMANDS), None)
    module = None
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.configure(p)
    try:
        args = parser.parse_args(argv)
        logs.setup(verbose=args.verbose)
        return int(module.main(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return _stdout_closed(chosen)
    except Exception as e:  # a bug, not bad input: one line for a person, the traceback with -v
        verbose = "-v" in argv or "--verbose" in argv
        if verbose:
            logging.getLogger("movitd").exception("internal error")
        print(f"movitd {chosen or ''}: internal error: {type(e).__name__}: {e}"
              f"{'' if verbose else ' (run with -v for the traceback; please report it)'}", file=sys.stderr)
        return 70  # EX_SOFTWARE


def _stdout_closed(command: str | None) -> int:
    """The reader went away (`movitd status --json | head`): say so once, and let the exit flush nothing."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's exit would flush into the closed pipe again
    except (OSError, ValueError):
        pass
    try:
        print(f"movitd {command or ''}: output closed before everything was written (broken pipe)", file=sys.stderr)
    except OSError:
        pass
    return 1


if __name__ == "__main__":
    sys.exit(main())
