"""The Raspberry Pi's CPU temperature and throttling flags, where the machine has them.

A Pi 3 that under-volts or overheats slows its CPU and the frame rate falls with it; the status
page says so instead of leaving a person to guess. Temperature comes from sysfs; the throttling
word from the firmware's sysfs node when the kernel has it, else `vcgencmd get_throttled`.
Both are cached, so a page refreshing every second does not spawn a process every second.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path
from typing import Callable

THERMAL = Path("/sys/class/thermal/thermal_zone0/temp")
THROTTLED_SYSFS = Path("/sys/devices/platform/soc/soc:firmware/get_throttled")
CACHE_S = 5.0

# bit -> name, as the Raspberry Pi firmware documents get_throttled
FLAGS = {0: "under_voltage", 1: "arm_freq_capped", 2: "throttled", 3: "soft_temp_limit",
         16: "under_voltage_occurred", 17: "arm_freq_capped_occurred", 18: "throttled_occurred",
         19: "soft_temp_limit_occurred"}


def decode_throttled(word: int) -> dict:
    return {"raw": f"0x{word:x}", **{name: bool(word >> bit & 1) for bit, name in FLAGS.items()}}


def parse_vcgencmd(text: str) -> int | None:
    """`throttled=0x50005` -> 0x50005."""
    text = text.strip()
    if not text.startswith("throttled="):
        return None
    try:
        return int(text.split("=", 1)[1], 16)
    except ValueError:
        return None


class PiSensors:
    def __init__(self, thermal: Path = THERMAL, throttled_sysfs: Path = THROTTLED_SYSFS,
                 vcgencmd: str | None = None, clock: Callable[[], float] = time.monotonic):
        self.thermal = thermal
        self.throttled_sysfs = throttled_sysfs
        self.vcgencmd = vcgencmd if vcgencmd is not None else shutil.which("vcgencmd")
        self.clock = clock
        self._cached: dict | None = None
        self._t = -1e9

    def read(self) -> dict:
        """{"cpu_temp_c": float | None, "throttled": {...} | None} (cached for CACHE_S)."""
        now = self.clock()
        if self._cached is None or now - self._t >= CACHE_S:
            self._cached, self._t = {"cpu_temp_c": self._temperature(), "throttled": self._throttled()}, now
        return self._cached

    def _temperature(self) -> float | None:
        try:
            return round(int(self.thermal.read_text().strip()) / 1000.0, 1)
        except (OSError, ValueError):
            return None

    def _throttled(self) -> dict | None:
        try:
            return decode_throttled(int(self.throttled_sysfs.read_text().strip(), 16))
        except (OSError, ValueError):
            pass
        if self.vcgencmd is None:
            return None
        try:
            out = subprocess.run([self.vcgencmd, "get_throttled"], capture_output=True, text=True, timeout=1.0)
        except (OSError, subprocess.SubprocessError):
            return None
        word = parse_vcgencmd(out.stdout) if out.returncode == 0 else None
        return None if word is None else decode_throttled(word)
