"""Retry pacing for things that come back (a camera, a serial adapter): double the wait up to a cap.

Pure stdlib, so the receiving side (movitd.client) can use it too.
"""

from __future__ import annotations


class Backoff:
    """Exponential back-off: `next()` gives the wait before the next try, `reset()` after a success."""

    def __init__(self, start_s: float, max_s: float):
        self.start_s, self.max_s = start_s, max_s
        self.delay_s = start_s

    def next(self) -> float:
        delay, self.delay_s = self.delay_s, min(self.delay_s * 2.0, self.max_s)
        return delay

    def reset(self) -> None:
        self.delay_s = self.start_s
