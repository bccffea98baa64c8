"""The sink seam. A sink must never block or raise into the tracking loop: it counts and logs."""

from __future__ import annotations

from typing import Protocol

from ..records import FrameRecord


class Sink(Protocol):
    description: str  # for logs: "udp 127.0.0.1:5005 json"

    def send(self, record: FrameRecord) -> None:
        """Queue or send one record; failures are counted and rate-limited in the log, never raised."""
        ...

    def stats(self) -> dict:
        """Counters for the status line and health endpoint (sent, dropped, errors, ...)."""
        ...

    def close(self) -> None: ...
