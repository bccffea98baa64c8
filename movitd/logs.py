"""Where log records go: the journal when systemd started us with stderr on it, stderr otherwise.

systemd sets JOURNAL_STREAM=<dev>:<inode> when it connects stderr to journald; it is honoured only
if stderr still is that stream (a shell under `systemd-run --pty` inherits the variable but not the
stream). In the journal every record carries its logger, priority and any `extra=` fields in
capitals (FRAME=17, LIMB=left_wrist), so `journalctl -u movitd FRAME=17` finds one frame.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Mapping, TextIO

STDERR_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def stderr_is_journal(env: Mapping[str, str] = os.environ, stream: TextIO | None = None) -> bool:
    value = env.get("JOURNAL_STREAM", "")
    dev, _, inode = value.partition(":")
    if not (dev.isdigit() and inode.isdigit()):
        return False
    try:
        st = os.fstat((stream or sys.stderr).fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return st.st_dev == int(dev) and st.st_ino == int(inode)


def journal_handler() -> logging.Handler | None:
    try:
        from systemd.journal import JournalHandler
    except ImportError:
        return None
    handler = JournalHandler(SYSLOG_IDENTIFIER="movitd")
    handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))  # the journal stamps time and level
    return handler


def setup(verbose: bool = False, env: Mapping[str, str] = os.environ) -> logging.Handler | None:
    """Install the root handler, like logging.basicConfig: not when the root has one already."""
    root = logging.getLogger()
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    if root.handlers:
        return None
    handler = journal_handler() if stderr_is_journal(env) else None
    if handler is None:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(STDERR_FORMAT))
    root.addHandler(handler)
    return handler
