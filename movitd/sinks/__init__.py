"""Where frame records go: UDP, serial, session files. Any number at once, from `outputs`."""

from __future__ import annotations

from typing import Sequence

from ..config import FileOutput, Output, SerialOutput, UdpOutput
from .base import Sink


def make_sinks(outputs: Sequence[Output], session: int = 0) -> list[Sink]:
    """One sink per configured output; modules are imported only for the kinds in use.

    `session` names the file sink's log so logs of one session across rotations group together.
    """
    sinks: list[Sink] = []
    for out in outputs:
        if isinstance(out, UdpOutput):
            from .udp import UdpSink
            sinks.append(UdpSink(out))
        elif isinstance(out, SerialOutput):
            from .serial import SerialSink
            sinks.append(SerialSink(out))
        elif isinstance(out, FileOutput):
            from .file import FileSink
            sinks.append(FileSink(out, session=session))
        else:
            raise TypeError(f"unknown output {out!r}")
    return sinks
