"""`movitd run`: the daemon's front door. Loads the config, wires the signals, runs the Daemon.

SIGTERM/SIGINT stop it (camera closed, sinks flushed, files synced; a second signal changes
nothing, the first one's shutdown just goes on), SIGHUP reloads the config file.
"""

from __future__ import annotations

import argparse
import logging
import signal

from ..instance import SYSTEM_DIR, InstanceLock, InstanceLocked, config_key, output_keys, runtime_dir
from ..notify import Notifier
from .args import positive_int

log = logging.getLogger("movitd")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="/etc/movitd/movitd.yaml", help="config file (YAML)")
    parser.add_argument("--frames", type=positive_int, default=None, help="stop after this many frames")
    parser.add_argument("--lock-dir", default=None,
                        help="where the one-instance locks go (default: systemd's RuntimeDirectory, "
                             "/run/movitd as root, else $XDG_RUNTIME_DIR/movitd)")


def main(args: argparse.Namespace) -> int:
    # the config's lock first, before OpenCV and the config are even loaded: a second daemon on the
    # same config is told at once; the locks of the outputs follow once the config says what they are
    probe = () if args.lock_dir else (SYSTEM_DIR,)  # a user who cannot write /run/movitd still finds its locks
    lock_dir = args.lock_dir or runtime_dir()
    notifier = Notifier.from_environment()
    locks = [InstanceLock(lock_dir, [config_key(args.config)], probe)]
    if not _acquire(locks[0], notifier):
        return 2
    try:
        from ..service import SETUP_ERRORS, Daemon, Setup
        try:
            setup = Setup.load(args.config)
        except SETUP_ERRORS as e:
            log.error("%s", e)
            notifier.status(f"config error: {e}")
            return 2
        outputs = InstanceLock(lock_dir, output_keys(setup.cfg), probe)
        locks.append(outputs)
        if not _acquire(outputs, notifier):
            return 2
        # a SIGHUP's config takes its new outputs' locks before it is accepted; once its session
        # runs, the outputs it dropped are let go
        daemon = Daemon(setup, notifier, claim=lambda cfg: outputs.hold(output_keys(cfg)),
                        settled=lambda cfg: outputs.keep_only(output_keys(cfg)))
        return _run(daemon, notifier, args, SETUP_ERRORS)
    finally:
        for lock in locks:
            lock.release()


def _acquire(lock: InstanceLock, notifier: Notifier) -> bool:
    try:
        lock.acquire()
    except (InstanceLocked, OSError) as e:
        log.error("%s", e)
        notifier.status(f"not started: {e}")
        return False
    return True


def _run(daemon, notifier: Notifier, args: argparse.Namespace, setup_errors: tuple) -> int:
    # the handlers only set flags: one that took a lock could deadlock against the code it interrupted
    signal.signal(signal.SIGTERM, lambda *_: daemon.stop())
    signal.signal(signal.SIGINT, lambda *_: daemon.stop())
    signal.signal(signal.SIGHUP, lambda *_: daemon.reload())
    try:
        return daemon.run(max_frames=args.frames)
    except setup_errors as e:  # the camera backend could not be built
        log.error("%s", e)
        notifier.status(f"error: {e}")
        return 2
    finally:
        # all is closed and synced: a signal now must not kill the exiting interpreter (Python puts
        # back the default action of a signal it handled when it finalizes, but leaves SIG_IGN alone)
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
