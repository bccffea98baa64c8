"""The read-only health/status endpoint: /healthz, /status, /metrics and the set-up page at /.

The tracking loop feeds a movitd.status.StatusBoard; this package only reads it, on its own thread.
"""

from .server import HealthServer, HealthServerError

__all__ = ["HealthServer", "HealthServerError"]
