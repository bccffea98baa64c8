"""The OV5647's sensor modes, as its Linux driver programs them, and the size/fps check.

Numbers come from the mainline `drivers/media/i2c/ov5647.c` mode table (pixel rate, line length
`hts`) with its minimum vertical blanking of 24 lines and the 4-line integration margin libcamera
keeps for this sensor. They reproduce the frame-rate limits `rpicam-hello --list-cameras` prints
for the Pi camera v1 (58.92, 43.25, 30.62, 15.63 fps), and they give the row time we need to put a
rolling-shutter frame's timestamp at the middle of its exposure.
"""

from __future__ import annotations

from dataclasses import dataclass

VBLANK_MIN_LINES = 24  # ov5647.c OV5647_VBLANK_MIN
INTEGRATION_MARGIN_LINES = 4  # libcamera CameraHelperOv5647 frameIntegrationDiff
EXPOSURE_MIN_LINES = 4  # ov5647.c OV5647_EXPOSURE_MIN
GAIN_MIN, GAIN_MAX = 1.0, 1023 / 16  # ov5647.c analogue gain 16..1023 in 1/16 steps


class ModeError(ValueError):
    """A size/fps pair the sensor cannot deliver; a configuration mistake, not a camera failure."""


@dataclass(frozen=True)
class SensorMode:
    size: tuple[int, int]
    pixel_rate: float  # pixels per second
    hts: int  # line length in pixel clocks
    note: str

    @property
    def line_us(self) -> float:
        return self.hts / self.pixel_rate * 1e6

    @property
    def readout_us(self) -> float:
        """Rolling shutter: time from the first row's read to the last row's."""
        return self.size[1] * self.line_us

    @property
    def max_fps(self) -> float:
        return 1e6 / ((self.size[1] + VBLANK_MIN_LINES) * self.line_us)

    def exposure_range_us(self, fps: float) -> tuple[float, float]:
        """Shortest and longest exposure at this frame rate (the frame period minus the margin)."""
        return (EXPOSURE_MIN_LINES * self.line_us,
                1e6 / fps - INTEGRATION_MARGIN_LINES * self.line_us)

    def describe(self) -> str:
        return f"{self.size[0]}x{self.size[1]} <= {self.max_fps:.1f} fps ({self.note})"


OV5647_MODES: tuple[SensorMode, ...] = (
    SensorMode((640, 480), 55_000_000, 1852, "4x4 binned, full view"),
    SensorMode((1296, 972), 81_666_700, 1896, "2x2 binned, full view"),
    SensorMode((1920, 1080), 81_666_700, 2416, "centre crop"),
    SensorMode((2592, 1944), 87_500_000, 2844, "full resolution"),
)


def alternatives() -> str:
    return "; ".join(m.describe() for m in OV5647_MODES)


def find_mode(size: tuple[int, int]) -> SensorMode | None:
    return next((m for m in OV5647_MODES if m.size == tuple(size)), None)


def ov5647_row_time_s(size: tuple[int, int]) -> float | None:
    """The OV5647's rolling shutter in the mode of this size: seconds from one row to the next (its
    line time), or None for a size it has no mode of."""
    mode = find_mode(size)
    return None if mode is None else mode.line_us * 1e-6


def select_mode(size: tuple[int, int], fps: float) -> SensorMode:
    """The OV5647 mode for camera.mode at camera.fps, or ModeError listing what it can do."""
    mode = find_mode(size)
    if mode is None:
        raise ModeError(f"camera.mode {size[0]}x{size[1]}: the OV5647 has no such mode; "
                        f"it offers {alternatives()}")
    if fps > mode.max_fps:
        faster = [m.describe() for m in OV5647_MODES if m.max_fps >= fps]
        hint = f"; modes that reach {fps:g} fps: {', '.join(faster)}" if faster else ""
        raise ModeError(f"camera.fps {fps:g}: the OV5647 delivers {size[0]}x{size[1]} at up to "
                        f"{mode.max_fps:.1f} fps{hint}. All modes: {alternatives()}")
    return mode
