"""The inputs behind the golden vectors in this folder; `python tests/golden/vectors.py` rewrites them.

Rewrite only on purpose (a new protocol minor/major), and update docs/protocol.md with them.
"""

from __future__ import annotations

from pathlib import Path

from movitd.protocol import Encoder, Heartbeat, Hello, Status
from movitd.records import NOT_SEEN, FrameRecord, ObjectState, ReferenceState

HERE = Path(__file__).parent
LIMBS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle")
KEY = b"movitd-golden-vector-key-not-secret"
T0 = 1_234_567_890_123_456  # CLOCK_MONOTONIC ns at mid-exposure

TRACKED = FrameRecord(
    seq=4242, t_capture_ns=T0, exposure_us=2500, gain=2.0, reference=ReferenceState(True, 0.42),
    limbs={"left_wrist": ObjectState(True, (-123.45, 45.67, 12.3), (1, 2), 0.55,
                                     sigma_mm=1.84, speed_mm_s=212.6),
           "right_wrist": ObjectState(True, (150.1, 40.2, -5.5), (6, 7, 8), 0.6,
                                      sigma_mm=1.25, speed_mm_s=431.5, too_fast=True),
           "left_ankle": NOT_SEEN,
           "right_ankle": ObjectState(True, (130.0, -210.4, 20.25), (17,), 1.2, sigma_mm=6.05)},
    t_processed_ns=T0 + 18_000_000)
NOTHING = FrameRecord(seq=4243, t_capture_ns=T0 + 25_000_000, exposure_us=2500, gain=2.0,
                      reference=ReferenceState(False), limbs={n: NOT_SEEN for n in LIMBS},
                      t_processed_ns=T0 + 40_000_000)
T_SENT_NOTHING = T0 + 41_000_000
HELD = FrameRecord(  # the reference missed on this frame: the pose of 3 frames (75 ms) ago is kept
    seq=4245, t_capture_ns=T0 + 75_000_000, exposure_us=2500, gain=2.0,
    reference=ReferenceState(True, 0.42, held=True, age_ms=75.0),
    limbs={"left_wrist": ObjectState(True, (-118.0, 47.1, 12.9), (2,), 0.71, sigma_mm=3.5, speed_mm_s=95.0),
           "right_wrist": NOT_SEEN, "left_ankle": NOT_SEEN, "right_ankle": NOT_SEEN},
    t_processed_ns=T0 + 92_000_000)
T_SENT_HELD = T0 + 93_000_000
T_SENT = T0 + 19_500_000
HELLO = Hello(msg_seq=0, session=0x1A2B3C4D, t_sent_ns=T0 - 1_000_000_000, digest="0123456789abcdef", fps=40.0,
              daemon="movitd 0.1.0", limbs=LIMBS, singles=())
# read in msg_seq order the send times never decrease (docs/protocol.md §1.1): 8 is sent at T0 + 41 ms,
# these at 50 and 60 ms, and 11 at T0 + 93 ms
HEARTBEAT = Heartbeat(msg_seq=9, t_sent_ns=T0 + 50_000_000, state="nothing-tracked", frames=7)
STATUS = Status(msg_seq=10, t_sent_ns=T0 + 60_000_000, state="camera-lost", detail="no frame for 2.0 s")


def vectors() -> dict[str, bytes]:
    plain, keyed = Encoder(LIMBS), Encoder(LIMBS, key=KEY)
    return {
        "frame_tracked": plain.frame_binary(TRACKED, 7, T_SENT),
        "frame_nothing_tracked": plain.frame_binary(NOTHING, 8, T_SENT_NOTHING),
        "frame_reference_held": plain.frame_binary(HELD, 11, T_SENT_HELD),
        "frame_tracked_hmac": keyed.frame_binary(TRACKED, 7, T_SENT),
        "hello": plain.hello_binary(HELLO),
        "heartbeat": plain.heartbeat_binary(HEARTBEAT),
        "status": plain.status_binary(STATUS),
    }


def json_vectors() -> dict[str, bytes]:
    plain, keyed = Encoder(LIMBS), Encoder(LIMBS, key=KEY)
    return {"frame_tracked": plain.frame_json(TRACKED, 7, T_SENT),
            "frame_tracked_hmac": keyed.frame_json(TRACKED, 7, T_SENT),
            "hello": plain.hello_json(HELLO),
            "frame_nothing_tracked": plain.frame_json(NOTHING, 8, T_SENT_NOTHING),
            "frame_reference_held": plain.frame_json(HELD, 11, T_SENT_HELD)}


if __name__ == "__main__":
    lines = ["# movitd protocol v1.1 binary golden vectors: name: hex (see docs/protocol.md)"]
    lines += [f"{name}: {data.hex()}" for name, data in vectors().items()]
    (HERE / "binary.hex").write_text("\n".join(lines) + "\n")
    (HERE / "json.ndjson").write_bytes(b"".join(json_vectors().values()))
    for name, data in vectors().items():
        print(f"{name} ({len(data)} bytes): {data.hex()}")
    for name, data in json_vectors().items():
        print(f"{name} json ({len(data)} bytes)")
