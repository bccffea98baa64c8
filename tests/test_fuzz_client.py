"""Malformed messages through movitd.client: each one dropped and counted, none crashes the receiver.

The values the fuzz (bench/fuzz_client.py) found getting through or raising, pinned one by one,
and a few thousand mutated messages of every class and encoding (the bench runs 10^5 of each).
"""

import sys
from pathlib import Path

import pytest

from movitd.client import Receiver

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import fuzz_client  # noqa: E402

GOLDEN = Path(__file__).parent / "golden" / "json.ndjson"
FRAME = GOLDEN.read_bytes().splitlines()[0]
HELLO = GOLDEN.read_bytes().splitlines()[2]


@pytest.mark.parametrize("line", [
    FRAME.replace(b'"gain":2.0', b'"gain":1' + b"0" * 400),  # an integer no float holds: OverflowError
    FRAME.replace(b'"pos_mm":[-123.4', b'"pos_mm":[NaN'),  # not JSON (RFC 8259), Python reads it
    FRAME.replace(b'"pos_mm":[-123.4', b'"pos_mm":[Infinity'),
    FRAME.replace(b'"pos_mm":[-123.4', b'"pos_mm":[1e999'),  # a float that overflows to inf
    FRAME.replace(b'"pos_mm":[-123.4', b'"pos_mm":["nan"'),  # a string float() reads
    FRAME.replace(b'"gain":2.0', b'"gain":"2.0"'),
    FRAME.replace(b'"msg_seq":7', b'"msg_seq":-1'),
    FRAME.replace(b'"msg_seq":7', b'"msg_seq":4294967296'),
    FRAME.replace(b'"seq":4242', b'"seq":-4242'),
    FRAME.replace(b'"t_capture_ns":1234567890123456', b'"t_capture_ns":-1'),
    HELLO.replace(b'"t_sent_ns":1234566890123456', b'"t_sent_ns":-1234566890123456'),
    HELLO.replace(b'"fps":40.0', b'"fps":null'),
], ids=["huge-int", "NaN", "Infinity", "1e999", "nan-string", "gain-string", "msg_seq-negative", "msg_seq-2^32",
        "seq-negative", "t_capture-negative", "t_sent-negative", "fps-null"])
def test_a_json_value_the_protocol_cannot_carry_is_rejected_and_counted(line):
    rx = Receiver()
    assert rx.feed(line) is None
    assert rx.rejected == {"malformed": 1}


def test_the_golden_lines_still_pass():
    rx = Receiver()
    assert rx.feed(FRAME) is not None and rx.feed(HELLO) is not None and not rx.rejected


def test_thousands_of_mutated_messages_of_each_class_and_encoding_none_crashes_or_slips_through():
    table = fuzz_client.run(cases=1500, seed=25, report=lambda s: None)
    assert {(c, e) for c, e, _ in table} == {(c, e) for c in fuzz_client.CLASSES for e in fuzz_client.ENCODINGS}
    for case, r in table.items():
        c = r["counts"]
        assert c["crash"] == c["uncounted"] == c["false accept"] == c["out of range"] == 0, (case, r["examples"])
        assert c["rejected"] > 0 and c["accepted"] > 0, (case, c)  # the mutations reach both sides
