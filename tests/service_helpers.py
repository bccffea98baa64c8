"""What the service tests share: a sink that keeps what it is sent, and waiting without fixed sleeps."""

import json
import time


class Recording:
    """A sink (movitd/sinks/base.py) that keeps what it is sent, decoded."""

    description, format = "recording", "json"

    def __init__(self):
        self.messages = []

    def send(self, message):
        self.messages.append(json.loads(message))

    def stats(self):
        return {"sent": len(self.messages)}

    def close(self):
        pass


def wait_for(condition, seconds=60.0):
    """Poll `condition` until true or `seconds` pass (a hang guard, not a timing assumption)."""
    end = time.monotonic() + seconds
    while not condition() and time.monotonic() < end:
        time.sleep(0.02)
    return condition()
