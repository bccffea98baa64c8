"""The JSON and serial framing, field by field: a HELLO read back whole (daemon, singles), a FRAME's
pose-ready latency, malformed messages refused with their reason, COBS's own errors, and the
deframer's limit (the longest binary message at its worst-case COBS overhead fits, with a byte to spare;
a byte more does not), and a key file others may read refused with the fix."""

from __future__ import annotations

import json

import pytest

from movitd.protocol import (MAX_BINARY, Deframer, Encoder, Frame, Hello, ProtocolError, cobs_decode, cobs_encode,
                             decode, serial_frame)
from movitd.records import FrameRecord, ObjectState, ReferenceState

LIMBS, SINGLES = ("left_wrist", "right_ankle"), ("cup",)


def test_a_json_hello_reads_back_whole():
    hello = Hello(7, 0xDEADBEEF, 123456789, "0123456789abcdef", 40.0, "movitd 1.2.3", LIMBS, SINGLES)
    got = decode(Encoder(LIMBS, SINGLES).hello_json(hello))
    assert got == hello
    assert got.daemon == "movitd 1.2.3" and got.singles == SINGLES


def test_a_json_hello_without_singles_has_none():
    hello = Hello(7, 1, 2, "0123456789abcdef", 40.0, "movitd", LIMBS, ())
    d = json.loads(Encoder(LIMBS).hello_json(hello))
    d.pop("singles", None)
    assert decode(json.dumps(d).encode()).singles == ()


def test_a_json_frame_carries_its_pose_ready_latency():
    seen = ObjectState(True, (1.0, 2.0, 3.0), (1,), 0.2)
    record = FrameRecord(5, 10**15, 4000, 2.0, ReferenceState(True, 0.1),
                         {"left_wrist": seen, "right_ankle": seen}, {"cup": seen}, t_processed_ns=10**15 + 2_345_000)
    got = decode(Encoder(LIMBS, SINGLES).frame_json(record, 9, 10**15 + 3_000_000))
    assert isinstance(got, Frame) and got.proc_latency_us == 2345 and got.send_latency_us == 3000


def frame_dict() -> dict:
    seen = ObjectState(True, (1.0, 2.0, 3.0), (1,), 0.2)
    record = FrameRecord(5, 10**15, 4000, 2.0, ReferenceState(True, 0.1), {"left_wrist": seen, "right_ankle": seen},
                         {"cup": seen})
    return json.loads(Encoder(LIMBS, SINGLES).frame_json(record, 9, 10**15 + 3_000_000))


@pytest.mark.parametrize("change, why", [
    (lambda d: d.update(limbs=[1, 2]), "TypeError('limbs and singles must be objects')"),
    (lambda d: d["reference"].update(valid=1), "TypeError('valid must be true/false, got 1')"),
])
def test_a_malformed_json_frame_is_refused_with_its_reason(change, why):
    d = frame_dict()
    change(d)
    with pytest.raises(ProtocolError) as e:
        decode(json.dumps(d).encode())
    assert str(e.value) == f"malformed 'FRAME' message: {why}"


def test_a_hello_whose_limbs_are_not_names_is_refused_with_its_reason():
    hello = Hello(7, 1, 2, "0123456789abcdef", 40.0, "movitd", LIMBS, ())
    d = json.loads(Encoder(LIMBS).hello_json(hello))
    d["limbs"] = "left_wrist"
    with pytest.raises(ProtocolError) as e:
        decode(json.dumps(d).encode())
    assert str(e.value) == "malformed 'HELLO' message: TypeError(\"expected a list of names, got 'left_wrist'\")"


@pytest.mark.parametrize("data, why", [(b"\x03a\x00b", "COBS: zero byte inside a frame"),
                                       (b"\x00ab", "COBS: zero byte inside a frame"),
                                       (b"\x05ab", "COBS: block runs past the end of the frame")])
def test_cobs_says_what_is_wrong_with_a_frame(data, why):
    with pytest.raises(ProtocolError) as e:
        cobs_decode(data)
    assert str(e.value) == why


def test_the_deframer_takes_the_longest_message_at_its_worst_overhead_and_not_a_byte_more():
    worst = bytes(range(1, 256)) * (MAX_BINARY // 255) + bytes(range(1, 1 + MAX_BINARY % 255))  # no zero byte
    assert len(worst) == MAX_BINARY
    d = Deframer()
    assert [cobs_decode(f) for f in d.feed(serial_frame(worst))] == [worst] and d.overruns == 0
    assert len(cobs_encode(worst)) == 4113 and d.max_frame == MAX_BINARY + 16 + 2 == 4114  # a byte of slack
    assert len(d.feed(b"\x01" * 4114 + b"\x00")) == 1 and d.overruns == 0
    assert d.feed(b"\x01" * 4115 + b"\x00") == [] and d.overruns == 1


def test_a_key_file_others_may_read_is_refused_with_the_fix(tmp_path):
    import os

    from movitd.protocol import KeyFileError, load_key

    path = tmp_path / "key"
    path.write_bytes(b"k" * 32)
    os.chmod(path, 0o640)
    with pytest.raises(KeyFileError) as e:
        load_key(path)
    assert str(e.value) == f"key file {path}: mode -rw-r----- lets group/others access it; run: chmod 600 {path}"
