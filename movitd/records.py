"""The frame record: what the pipeline concludes about one frame, and what the sinks send.

One record per frame. Every configured limb and single appears in every record; one that was
not seen has ``valid=False`` and no position (never zeros). Positions are in the reference
marker's frame (x right, y up on the printed marker, z out of it), in millimetres.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

PROTOCOL_VERSION = 1  # the "v" of FRAME messages; see docs/protocol.md


@dataclass(frozen=True)
class MarkerPose:
    """One detected marker, in the camera frame (only reported when asked, e.g. `track --markers`)."""

    id: int
    corners_px: tuple[tuple[float, float], ...]
    rvec: tuple[float, float, float]
    tvec_mm: tuple[float, float, float]


@dataclass(frozen=True)
class ReferenceState:
    valid: bool
    reproj_px: float | None = None
    held: bool = False  # this frame missed or rejected the reference: an earlier pose is kept (see age_ms)
    age_ms: float = 0.0  # age of the reference pose in use; 0 when measured on this frame


@dataclass(frozen=True)
class ObjectState:
    """A limb (bracelet) or a single marker as seen in one frame."""

    valid: bool
    pos_mm: tuple[float, float, float] | None = None  # reference frame
    faces: tuple[int, ...] = ()  # marker ids the pose was solved from
    reproj_px: float | None = None
    cam_pos_mm: tuple[float, float, float] | None = None  # camera frame; valid even without the reference
    sigma_mm: float | None = None  # 68 % radius of the position's error (reference frame), from this frame's noise
    speed_mm_s: float | None = None  # from the limb's motion model
    too_fast: bool = False  # moving faster than the exposure allows (eq 3.8): expect blur


NOT_SEEN = ObjectState(valid=False)


@dataclass(frozen=True)
class FrameRecord:
    seq: int
    t_capture_ns: int  # CLOCK_MONOTONIC, mid-exposure
    exposure_us: int
    gain: float
    reference: ReferenceState
    limbs: dict[str, ObjectState]
    singles: dict[str, ObjectState] = field(default_factory=dict)
    markers: tuple[MarkerPose, ...] | None = None
    t_processed_ns: int = 0  # CLOCK_MONOTONIC, when the pose was ready
    rejected: bool = False  # dropped: the compiled kernel refused one of this frame's inputs (a record of nothing seen)

    def to_dict(self) -> dict:
        """The JSON FRAME message body (gpsd style: a `class` and a protocol version)."""
        d: dict = {
            "class": "FRAME", "v": PROTOCOL_VERSION, "seq": self.seq,
            "t_capture_ns": self.t_capture_ns, "exposure_us": self.exposure_us,
            "gain": round(self.gain, 3),
            "reference": _reference_dict(self.reference),
            "limbs": {k: _object_dict(v) for k, v in self.limbs.items()},
        }
        if self.singles:  # only configs with single markers carry the key
            d["singles"] = {k: _object_dict(v) for k, v in self.singles.items()}
        if self.markers is not None:
            d["markers"] = [
                {"id": m.id, "corners_px": [[round(u, 3), round(v, 3)] for u, v in m.corners_px],
                 "rvec": [round(x, 6) for x in m.rvec], "tvec_mm": [round(x, 3) for x in m.tvec_mm]}
                for m in self.markers]
        return d


def _reference_dict(r: ReferenceState) -> dict:
    if not r.valid:
        return {"valid": False}
    d: dict = {"valid": True}
    if r.reproj_px is not None:
        d["reproj_px"] = round(r.reproj_px, 2)
    d["held"] = r.held
    if _finite(r.age_ms):
        d["age_ms"] = round(r.age_ms)  # whole ms, as the binary encoding carries it
    return d


def _object_dict(o: ObjectState) -> dict:
    """An untracked object is exactly {"valid": false}: faces seen without a reference are not a reading."""
    if not o.valid or o.pos_mm is None:
        return {"valid": False}
    d: dict = {"valid": True, "pos_mm": [round(x * 10.0) / 10.0 for x in o.pos_mm]}  # 0.1 mm, as the binary
    if o.faces:
        d["faces"] = sorted(o.faces)  # sorted: the same list however the detector ordered them
    if o.reproj_px is not None:
        d["reproj_px"] = round(o.reproj_px, 2)
    if _finite(o.sigma_mm):
        d["sigma_mm"] = round(o.sigma_mm * 10.0) / 10.0  # 0.1 mm, as the binary
    if _finite(o.speed_mm_s):
        d["speed_mm_s"] = round(o.speed_mm_s)  # whole mm/s, as the binary
    if o.too_fast or _finite(o.speed_mm_s):
        d["too_fast"] = o.too_fast
    return d


def _finite(v: float | None) -> bool:
    """Known and a real number: NaN or infinity from a degenerate fit is sent as "not available"."""
    return v is not None and math.isfinite(v)


@dataclass
class Tally:
    """What a run of records saw: `movitd run`'s status line and `movitd track`'s summary both say it."""

    frames: int = 0
    reference: int = 0
    tracked: dict[str, int] = field(default_factory=dict)  # limbs and singles, by name
    reproj_px: list[float] = field(default_factory=list)  # of every valid object
    keep_reproj: bool = True  # the summary's median needs them; the live status line does not

    def add(self, r: FrameRecord) -> None:
        self.frames += 1
        self.reference += r.reference.valid
        for objects in (r.limbs, r.singles):
            for name, o in objects.items():
                self.tracked[name] = self.tracked.get(name, 0) + o.valid
                if self.keep_reproj and o.valid and o.reproj_px is not None:
                    self.reproj_px.append(o.reproj_px)

    def percent(self, count: int) -> float:
        return 100.0 * count / max(self.frames, 1)

    @property
    def median_reproj_px(self) -> float:
        return statistics.median(self.reproj_px) if self.reproj_px else float("nan")
