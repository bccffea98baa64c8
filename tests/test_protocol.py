"""The wire format: golden vectors, sizes, versioning rules, and decoders that reject garbage cleanly."""

from __future__ import annotations

import binascii
import json
import os
import re
import struct
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from movitd import protocol as p
from movitd.records import NOT_SEEN, FrameRecord, ObjectState, ReferenceState

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import vectors as gv  # noqa: E402

GOLDEN = dict(p.iter_hex_vectors((gv.HERE / "binary.hex").read_text()))
GOLDEN_JSON = (gv.HERE / "json.ndjson").read_bytes().splitlines(keepends=True)
SPEC = (Path(__file__).parents[1] / "docs" / "protocol.md").read_text()


def recrc(msg: bytes) -> bytes:
    """What a forger without the key can do: fix up the CRC after tampering."""
    body = msg[:-4]
    return body + struct.pack("<I", binascii.crc32(body))


# --- golden vectors -----------------------------------------------------------------------------

def test_golden_binary_vectors_are_what_the_encoder_produces_today():
    assert GOLDEN == gv.vectors()


def test_golden_json_vectors_are_what_the_encoder_produces_today():
    assert GOLDEN_JSON == list(gv.json_vectors().values())


def test_the_spec_quotes_every_golden_vector():
    spec = "".join((Path(__file__).parents[1] / "docs" / "protocol.md").read_text().split())
    for name, data in GOLDEN.items():
        assert data.hex() in spec, f"docs/protocol.md lacks the {name} vector"
    for line in GOLDEN_JSON:
        assert "".join(line.decode().split()) in spec


def test_crc_is_crc32_iso_hdlc_as_specified():
    assert binascii.crc32(b"123456789") == 0xCBF43926


def test_golden_tracked_frame_decodes_to_its_fields():
    f = p.decode(GOLDEN["frame_tracked"], names=gv.LIMBS)
    assert isinstance(f, p.Frame)
    assert (f.msg_seq, f.seq, f.t_capture_ns) == (7, 4242, gv.T0)
    assert (f.send_latency_us, f.proc_latency_us, f.exposure_us, f.gain) == (19500, 18000, 2500, 2.0)
    assert f.t_sent_ns == gv.T_SENT
    assert f.reference.valid and f.reference.reproj_px == pytest.approx(0.4)
    by = f.by_name()
    assert list(by) == list(gv.LIMBS)
    assert by["left_wrist"].pos_mm == pytest.approx((-123.4, 45.7, 12.3), abs=0.051)
    assert by["left_wrist"].n_faces == 2 and by["right_wrist"].n_faces == 3
    assert by["right_ankle"].pos_mm == pytest.approx((130.0, -210.4, 20.2), abs=0.051)
    assert by["left_ankle"] == p.Tracked(valid=False)  # not tracked: a flag and no position, never zeros
    # 1.1: uncertainty, speed and blur per object; the reference measured on this very frame
    assert [(o.sigma_mm, o.speed_mm_s, o.too_fast) for o in f.objects] == [
        (1.8, 213.0, False), (1.2, 432.0, True), (None, None, False), (6.0, None, False)]
    assert not f.reference.held and f.reference.age_ms == 0.0


def test_golden_held_reference_frame_says_how_old_the_reference_is():
    for f in (p.decode(GOLDEN["frame_reference_held"], names=gv.LIMBS), p.decode(GOLDEN_JSON[4])):
        assert f.reference.valid and f.reference.held and f.reference.age_ms == 75.0
        wrist = f.by_name()["left_wrist"]
        assert (wrist.sigma_mm, wrist.speed_mm_s, wrist.too_fast, wrist.n_faces) == (3.5, 95.0, False, 1)


def test_the_spec_states_every_golden_frame_field():
    """Issue 12.12: the text gives each frame vector's times and latencies, so a reader can check them."""
    spec = SPEC.split("## 8. Golden vectors", 1)[1]
    for name in ("frame_tracked", "frame_nothing_tracked", "frame_reference_held"):
        bullet = " ".join(re.search(rf"\* \*\*{name}\*\*(.*?)(?=\n\* \*\*)", spec, re.S).group(1).split())
        f = p.decode(GOLDEN[name], names=gv.LIMBS)
        said = {k: int(v) for k, v in re.findall(r"`(msg_seq|seq|t_capture_ns)` (\d+)", bullet)}
        assert said == {"msg_seq": f.msg_seq, "seq": f.seq, "t_capture_ns": f.t_capture_ns}, name
        assert f"send latency {f.send_latency_us} µs" in bullet and f"processing {f.proc_latency_us} µs" in bullet
        assert f"exposure {f.exposure_us} µs" in bullet and f"gain {f.gain:.2f}" in bullet


def test_golden_nothing_tracked_frame_says_so_with_flags():
    f = p.decode(GOLDEN["frame_nothing_tracked"], names=gv.LIMBS)
    assert not f.reference.valid and f.reference.reproj_px is None
    assert all(not o.valid and o.pos_mm is None for o in f.objects)


def test_golden_hello_heartbeat_status_decode():
    h = p.decode(GOLDEN["hello"])
    assert (h.session, h.digest, h.fps, h.daemon) == (0x1A2B3C4D, "0123456789abcdef", 40.0, "movitd 0.1.0")
    assert h.limbs == gv.LIMBS and h.singles == () and (h.major, h.minor) == (1, 1)
    assert p.decode(GOLDEN["heartbeat"]) == gv.HEARTBEAT
    assert p.decode(GOLDEN["status"]) == gv.STATUS


def test_golden_vectors_in_msg_seq_order_never_go_back_in_time_and_the_spec_does_the_sums():
    """§1.1: the send times of a process never decrease in msg_seq order; the text quotes each one."""
    names = ("hello", "frame_tracked", "frame_nothing_tracked", "heartbeat", "status", "frame_reference_held")
    messages = sorted((p.decode(GOLDEN[n]) for n in names), key=lambda m: m.msg_seq)
    times = [m.t_sent_ns for m in messages]  # a FRAME's: t_capture_ns + 1000 * send_latency_us
    assert [m.msg_seq for m in messages] == [0, 7, 8, 9, 10, 11]
    assert times == sorted(times)
    assert "send times, in `msg_seq` order 0, 7, 8, 9, 10, 11, are " + ", ".join(
        str(t) for t in times[:1]) in " ".join(SPEC.split())
    for t in times:
        assert str(t) in SPEC


@pytest.mark.parametrize("value, text", [(20.25, "20.2"), (20.35, "20.4"), (-123.45, "-123.4"), (-118.04, "-118.0")])
def test_the_json_position_rule_of_the_spec(value, text):
    """§2.3: JSON writes round(x * 10) / 10, the binary's integer over ten, as the shortest decimal."""
    r = FrameRecord(1, 5_000, 1, 1.0, ReferenceState(True), {"a": ObjectState(True, (value, 0.0, 0.0), (1,), 0.5)})
    line = p.Encoder(("a",)).frame_json(r, 1, 6_000).decode()
    assert f'"pos_mm":[{text},0.0,0.0]' in line
    assert f"→ `{text}`" in SPEC or f"| {text} |" in SPEC


def test_golden_json_frame_decodes_like_the_binary_one_within_quantisation():
    j = p.decode(GOLDEN_JSON[0])
    b = p.decode(GOLDEN["frame_tracked"], names=gv.LIMBS)
    assert j.names == gv.LIMBS and (j.seq, j.msg_seq, j.t_capture_ns, j.send_latency_us) == (b.seq, b.msg_seq, b.t_capture_ns, b.send_latency_us)
    for oj, ob in zip(j.objects, b.objects):
        assert oj.valid == ob.valid and oj.n_faces == ob.n_faces
        assert (oj.sigma_mm, oj.speed_mm_s, oj.too_fast) == (ob.sigma_mm, ob.speed_mm_s, ob.too_fast)
        if oj.valid:
            assert ob.pos_mm == pytest.approx(oj.pos_mm, abs=0.051)
    assert (j.reference.held, j.reference.age_ms) == (b.reference.held, b.reference.age_ms)


def test_golden_hmac_vectors_verify_with_the_key_and_fail_with_another():
    f = p.decode(GOLDEN["frame_tracked_hmac"], key=gv.KEY, names=gv.LIMBS)
    assert f.authenticated and f.seq == 4242
    j = p.decode(GOLDEN_JSON[1], key=gv.KEY)
    assert j.authenticated and j.seq == 4242
    for data in (GOLDEN["frame_tracked_hmac"], GOLDEN_JSON[1]):
        with pytest.raises(p.ProtocolError, match="HMAC"):
            p.decode(data, key=b"another-key-of-sufficient-length")


def test_untagged_messages_are_rejected_when_a_key_is_configured():
    for data in (GOLDEN["frame_tracked"], GOLDEN_JSON[0]):
        with pytest.raises(p.ProtocolError, match="untagged"):
            p.decode(data, key=gv.KEY)


def test_a_receiver_without_a_key_still_reads_tagged_messages_but_not_as_authenticated():
    f = p.decode(GOLDEN["frame_tracked_hmac"], names=gv.LIMBS)
    assert f.seq == 4242 and not f.authenticated


# --- sizes --------------------------------------------------------------------------------------

def busiest_record() -> FrameRecord:
    """Everything valid with long numbers: the largest frame four bracelets can produce."""
    big = ObjectState(True, (-1234.56, -1234.56, -1234.56), (45, 46, 47, 48, 49), 12.345)
    return FrameRecord(seq=4_000_000_000, t_capture_ns=9_999_999_999_999_999, exposure_us=33333, gain=16.0,
                       reference=ReferenceState(True, 12.345), limbs={n: big for n in gv.LIMBS},
                       t_processed_ns=9_999_999_999_999_999 + 99_999_999)


def test_binary_frame_for_four_limbs_and_reference_is_102_bytes_118_with_hmac():
    r = busiest_record()
    assert len(p.Encoder(gv.LIMBS).frame_binary(r, 1, r.t_capture_ns + 10**8)) == 102
    assert len(p.Encoder(gv.LIMBS, key=gv.KEY).frame_binary(r, 1, r.t_capture_ns + 10**8)) == 118
    assert len(p.serial_frame(GOLDEN["frame_tracked_hmac"])) <= 120  # COBS + delimiter


def test_json_frame_with_three_of_four_limbs_tracked_is_the_size_the_spec_says():
    assert len(GOLDEN_JSON[0]) == 625 and "625 bytes in the golden vector" in SPEC
    assert len(GOLDEN_JSON[1]) == 625 + 42  # the HMAC field


def four_tracked_record() -> FrameRecord:
    """All four bracelets tracked from three faces (the most a camera sees of a five-sided bracelet),
    every 1.1 field at its longest."""
    o = ObjectState(True, (-987.65, -987.65, -987.65), (45, 46, 47), 1.234, sigma_mm=6553.4, speed_mm_s=65534,
                    too_fast=True)
    return FrameRecord(seq=9_999_999, t_capture_ns=9_999_999_999_999_999, exposure_us=33333, gain=16.0,
                       reference=ReferenceState(True, 1.234, held=True, age_ms=65534), limbs={n: o for n in gv.LIMBS},
                       t_processed_ns=9_999_999_999_999_999 + 99_999_999)


def json_bound(limbs: dict, singles: dict, key: bool = False) -> int:
    """docs/protocol.md §3's bound, as the text states it."""
    def faces(ids):
        return len(json.dumps(list(ids), separators=(",", ":")))
    objects = [(n, faces(ids)) for n, ids in limbs.items()] + [(n, faces([i])) for n, i in singles.items()]
    name = lambda n: len(json.dumps(n, ensure_ascii=False).encode()) - 2  # noqa: E731 (UTF-8 bytes as written)
    return (259 + (12 if singles else 0) + (0 if limbs else 1) + sum(132 + name(n) + f for n, f in objects)
            + (42 if key else 0))


DEFAULT_LIMBS = {"left_wrist": (1, 2, 3, 4, 5), "right_wrist": (6, 7, 8, 9, 10),
                 "left_ankle": (11, 12, 13, 14, 15), "right_ankle": (16, 17, 18, 19, 20)}
TWELVE_SINGLES = {f"single_{i}": 30 + i for i in range(12)}


@pytest.mark.parametrize("limbs, singles, key", [
    (DEFAULT_LIMBS, {}, False), (DEFAULT_LIMBS, {}, True), (DEFAULT_LIMBS, TWELVE_SINGLES, False),
    ({"arm": (1, 2, 3)}, {}, False), ({}, {"bär_🧸": 7}, False), ({"x" * 40: tuple(range(100, 115))}, {"s": 3}, True)])
def test_the_json_frame_bound_of_the_spec_is_the_longest_frame_the_encoder_writes(limbs, singles, key):
    sizes = p.longest_messages(limbs, singles, key)
    assert sizes["frame_json"] == json_bound(limbs, singles, key)
    assert sizes["frame_binary"] == 50 + 13 * (len(limbs) + len(singles)) + (16 if key else 0)


def test_the_spec_states_the_sizes_it_claims():
    assert p.longest_messages(DEFAULT_LIMBS, {})["frame_json"] == 884 and "**884 bytes**, 926 with HMAC" in SPEC
    assert p.longest_messages(DEFAULT_LIMBS, TWELVE_SINGLES)["frame_json"] == 2626 and "reach 2626 bytes" in SPEC
    assert p.longest_messages(DEFAULT_LIMBS, TWELVE_SINGLES)["frame_binary"] == 258 and "258 for" in SPEC
    r = four_tracked_record()  # every 1.1 field long, within the stated ranges
    assert len(p.Encoder(gv.LIMBS).frame_json(r, 99_999_999, r.t_capture_ns + 10**8)) <= json_bound(
        dict.fromkeys(gv.LIMBS, (45, 46, 47)), {})


# --- values at the edges ------------------------------------------------------------------------

def test_positions_beyond_the_int16_range_are_clamped_and_flagged():
    r = FrameRecord(1, 0, 1, 1.0, ReferenceState(True), {"a": ObjectState(True, (4000.0, -5000.0, 1.0), (1,))})
    f = p.decode(p.Encoder(["a"]).frame_binary(r, 0, 0), names=["a"])
    assert f.objects[0].clamped and f.objects[0].pos_mm == (3276.7, -3276.7, 1.0)


def test_limbs_follow_the_hello_order_whatever_the_record_dict_order():
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True),
                      {"b": ObjectState(True, (2.0, 0, 0)), "a": ObjectState(True, (1.0, 0, 0))})
    f = p.decode(p.Encoder(["a", "b"]).frame_binary(rec, 0, 0), names=["a", "b"])
    assert f.by_name()["a"].pos_mm[0] == 1.0 and f.by_name()["b"].pos_mm[0] == 2.0


def test_a_limb_missing_from_the_record_is_sent_as_not_tracked():
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True), {})
    f = p.decode(p.Encoder(["a"]).frame_binary(rec, 0, 0), names=["a"])
    assert f.objects == (p.Tracked(False),)


def test_binary_frame_without_matching_hello_names_has_no_names():
    f = p.decode(GOLDEN["frame_tracked"], names=["only", "three", "names"])
    assert f.names is None and list(f.by_name()) == ["#0", "#1", "#2", "#3"]


# --- versioning ---------------------------------------------------------------------------------

def with_body(msg: bytes, extra: bytes, **header) -> bytes:
    magic, major, minor, mtype, flags, length, seq = p.HEADER.unpack_from(msg)
    fields = dict(major=major, minor=minor, mtype=mtype, flags=flags)
    fields.update(header)
    body = msg[p.HEADER.size:p.HEADER.size + length] + extra
    head = p.HEADER.pack(magic, fields["major"], fields["minor"], fields["mtype"], fields["flags"], len(body), seq)
    return recrc(head + body + b"\0\0\0\0")


def test_fields_appended_by_a_newer_minor_are_ignored():
    newer = with_body(GOLDEN["frame_tracked"], b"\x01\x02\x03\x04future", minor=3)
    assert p.decode(newer, names=gv.LIMBS) == p.decode(GOLDEN["frame_tracked"], names=gv.LIMBS)


def test_unknown_message_types_are_returned_as_unknown_for_the_receiver_to_skip():
    msg = with_body(GOLDEN["heartbeat"], b"", mtype=77)
    assert p.decode(msg) == p.Unknown(9, 77)
    assert p.decode(b'{"class":"TELEMETRY","v":1,"msg_seq":5}') == p.Unknown(5, "TELEMETRY")


def test_another_major_version_is_rejected():
    with pytest.raises(p.ProtocolError, match="major"):
        p.decode(with_body(GOLDEN["frame_tracked"], b"", major=2))
    with pytest.raises(p.ProtocolError, match="major"):
        p.decode(GOLDEN_JSON[0].replace(b'"v":1', b'"v":2'))


# --- COBS ---------------------------------------------------------------------------------------

@given(st.binary(max_size=1200))
def test_cobs_round_trips_and_never_emits_the_delimiter(data):
    enc = p.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254
    assert p.cobs_decode(enc) == data


def test_cobs_of_the_golden_frame():
    # 102 bytes with zeros in them: COBS adds exactly one byte (no run of 254 non-zero bytes)
    assert len(p.cobs_encode(GOLDEN["frame_tracked"])) == 103


def test_cobs_runs_of_254_and_more_as_the_spec_spells_them():
    assert p.cobs_encode(b"\x01" * 254) == b"\xff" + b"\x01" * 254 + b"\x01"  # the final 0x01
    assert p.cobs_encode(b"\x01" * 300) == b"\xff" + b"\x01" * 254 + b"\x2f" + b"\x01" * 46
    assert p.cobs_encode(b"\x01" * 254 + b"\x00" + b"\x02") == b"\xff" + b"\x01" * 254 + b"\x01\x02\x02"
    # other encoders end a 254-byte last run without the 0x01: both decode to the same message
    assert p.cobs_decode(b"\xff" + b"\x01" * 254) == p.cobs_decode(b"\xff" + b"\x01" * 254 + b"\x01") == b"\x01" * 254


def test_the_spec_shows_the_heartbeat_as_it_goes_on_the_wire():
    wire = re.search(r"on wire\s+([0-9a-f]+)", SPEC).group(1)
    assert bytes.fromhex(wire) == p.serial_frame(GOLDEN["heartbeat"])


def test_deframer_started_mid_frame_loses_only_the_partial_frame():
    wire = b"".join(p.serial_frame(GOLDEN[n]) for n in ("frame_tracked", "heartbeat", "status"))
    first_end = wire.index(b"\x00") + 1
    d = p.Deframer()
    got = d.feed(wire[17:40]) + d.feed(wire[40:])
    decoded = []
    for f in got:
        try:
            decoded.append(p.decode(p.cobs_decode(f)))
        except p.ProtocolError:
            decoded.append("rejected")
    assert 17 < first_end and decoded == ["rejected", gv.HEARTBEAT, gv.STATUS]


# --- fuzz ---------------------------------------------------------------------------------------

def clean(data: bytes, key: bytes | None = None) -> p.Message | None:
    """Decode, allowing only ProtocolError; anything else is a decoder bug."""
    try:
        return p.decode(data, key=key, names=gv.LIMBS)
    except p.ProtocolError:
        return None


@settings(max_examples=300)
@given(st.binary(max_size=300))
def test_random_bytes_are_rejected_cleanly(data):
    assert clean(data) is None
    assert clean(b"MV\x01\x00" + data) is None


@settings(max_examples=300)
@given(st.text(max_size=200))
def test_random_text_starting_like_json_is_rejected_cleanly(text):
    assert clean(("{" + text).encode()) is None


@given(st.sampled_from(sorted(GOLDEN)), st.data())
def test_truncated_messages_are_rejected(name, data):
    msg = GOLDEN[name]
    cut = data.draw(st.integers(0, len(msg) - 1))
    assert clean(msg[:cut]) is None


@given(st.sampled_from(sorted(GOLDEN)), st.data())
def test_any_flipped_bit_is_caught_by_the_crc(name, data):
    msg = bytearray(GOLDEN[name])
    bits = data.draw(st.lists(st.integers(0, len(msg) * 8 - 1), min_size=1, max_size=3, unique=True))
    for bit in bits:
        msg[bit // 8] ^= 1 << bit % 8
    assert clean(bytes(msg)) is None  # CRC-32 catches every burst of up to 32 bits and any 3-bit error here


@given(st.data())
def test_tampering_that_fixes_up_the_crc_is_caught_by_the_hmac(data):
    msg = bytearray(GOLDEN["frame_tracked_hmac"])
    i = data.draw(st.integers(4, len(msg) - 5))  # anything after the magic and version, tag included
    msg[i] ^= data.draw(st.integers(1, 255))
    forged = recrc(bytes(msg))
    assert clean(forged, key=gv.KEY) is None


@given(st.data())
def test_tampered_json_is_caught_by_the_hmac(data):
    line = bytearray(GOLDEN_JSON[1].rstrip(b"\n"))
    i = data.draw(st.integers(0, len(line) - 1))
    new = data.draw(st.integers(32, 126))
    if line[i] == new:
        return
    line[i] = new
    assert clean(bytes(line), key=gv.KEY) is None


def test_decoded_values_never_come_from_a_frame_that_failed_its_crc():
    # every single-bit flip of every golden vector, exhaustively
    for name, msg in GOLDEN.items():
        for bit in range(len(msg) * 8):
            flipped = bytearray(msg)
            flipped[bit // 8] ^= 1 << bit % 8
            assert clean(bytes(flipped)) is None, (name, bit)


# --- configuration digest and keys --------------------------------------------------------------

def test_config_digest_changes_with_any_marker_id_and_is_stable_otherwise():
    a = {"bracelets": {"left_wrist": {"ids": [1, 2, 3]}}, "reference": {"id": 0}}
    b = {"bracelets": {"left_wrist": {"ids": [1, 2, 4]}}, "reference": {"id": 0}}
    assert p.config_digest(a) == p.config_digest(dict(a)) and len(p.config_digest(a)) == 16
    assert p.config_digest(a) != p.config_digest(b)


def test_key_file_must_exist_be_private_and_long_enough(tmp_path):
    key = tmp_path / "key"
    with pytest.raises(p.KeyFileError, match="missing"):
        p.load_key(key)
    key.write_text("0123456789abcdef0123456789abcdef\n")
    key.chmod(0o644)
    with pytest.raises(p.KeyFileError, match="chmod 600"):
        p.load_key(key)
    key.chmod(0o600)
    assert p.load_key(key) == b"0123456789abcdef0123456789abcdef"
    key.write_text("short")
    with pytest.raises(p.KeyFileError, match="at least 16"):
        p.load_key(key)
    if os.geteuid() != 0:  # root reads anything
        key.write_text("0123456789abcdef0123456789abcdef")
        key.chmod(0o000)
        with pytest.raises(p.KeyFileError, match="cannot read"):
            p.load_key(key)


@settings(max_examples=300)
@given(st.binary(max_size=600))
def test_cobs_decoder_and_deframer_reject_garbage_cleanly(data):
    try:
        p.cobs_decode(data)
    except p.ProtocolError:
        pass
    d = p.Deframer(max_frame=200)
    for frame in d.feed(data) + d.feed(data):
        assert 0 not in frame and 0 < len(frame) <= 200


# --- 1.1 fields: compatible both ways ----------------------------------------------------------

# frame_tracked as protocol 1.0 encoded it (docs/protocol.md version 1.0): no extensions
FRAME_1_0 = bytes.fromhex(
    "4d56010002003d000700000092100000c0ba8a3cd56204002c4c000050460000"
    "c4090000c800010804212efbc9017b000b31dd059201c9ff0c00008000800080"
    "ff111405c8f7ca001814791f22")


def test_a_1_0_frame_decodes_with_the_1_1_fields_not_available():
    f = p.decode(FRAME_1_0, names=gv.LIMBS)
    new = p.decode(GOLDEN["frame_tracked"], names=gv.LIMBS)
    assert [o.pos_mm for o in f.objects] == [o.pos_mm for o in new.objects]
    assert all(o.sigma_mm is None and o.speed_mm_s is None and not o.too_fast for o in f.objects)
    assert f.reference.valid and not f.reference.held and f.reference.age_ms is None


def receiver_written_from_the_1_0_document(data: bytes) -> dict:
    """What a stranger wrote from docs/protocol.md 1.0 alone: strict sizes, CRC, major, trailing bytes ignored."""
    magic, major, minor, mtype, flags, length, msg_seq = struct.unpack_from("<2sBBBBHI", data)
    assert magic == b"MV" and major == 1 and mtype == 2
    assert len(data) == 12 + length + (16 if flags & 1 else 0) + 4
    assert binascii.crc32(data[:-4]) == struct.unpack_from("<I", data, len(data) - 4)[0]
    n = data[40]
    objects = []
    for i in range(n):  # the 1.0 text: 8 bytes per object at 41 + 8 i; whatever follows is ignored
        status, x, y, z, reproj = struct.unpack_from("<BhhhB", data, 41 + 8 * i)
        objects.append((x / 10, y / 10, z / 10) if status & 1 else None)
    return {"seq": struct.unpack_from("<I", data, 12)[0], "reference": bool(data[38] & 1), "objects": objects}


def test_a_receiver_written_to_the_1_0_document_reads_1_1_frames_unchanged():
    for name in ("frame_tracked", "frame_nothing_tracked", "frame_reference_held", "frame_tracked_hmac"):
        old = receiver_written_from_the_1_0_document(GOLDEN[name])
        new = p.decode(GOLDEN[name], names=gv.LIMBS)
        assert old == {"seq": new.seq, "reference": new.reference.valid, "objects": [o.pos_mm for o in new.objects]}
    assert receiver_written_from_the_1_0_document(FRAME_1_0) == receiver_written_from_the_1_0_document(
        GOLDEN["frame_tracked"])


def extensions_as_the_1_1_document_lays_them_out(data: bytes) -> tuple[tuple, list[tuple]]:
    """§2.2.1 read with offsets from the start of the message: E = 41 + 8 n, R, reference, S, objects."""
    n = data[40]
    e = 41 + 8 * n
    r = data[e]
    ref = struct.unpack_from("<BH", data, e + 1)
    s = data[e + 1 + r]
    objs = [struct.unpack_from("<BHH", data, e + 2 + r + s * i) for i in range(n)]
    return ref, objs


def test_a_receiver_written_to_the_1_1_document_reads_the_extensions_as_the_reference_decoder():
    for name in ("frame_tracked", "frame_nothing_tracked", "frame_reference_held", "frame_tracked_hmac"):
        (ref_flags, age), objs = extensions_as_the_1_1_document_lays_them_out(GOLDEN[name])
        f = p.decode(GOLDEN[name], names=gv.LIMBS)
        assert (bool(ref_flags & 1), None if age == 0xFFFF else float(age)) == (f.reference.held, f.reference.age_ms)
        for (flags, sigma, speed), o in zip(objs, f.objects):
            if o.valid:
                assert (bool(flags & 1), None if sigma == 0xFFFF else sigma / 10,
                        None if speed == 0xFFFF else float(speed)) == (o.too_fast, o.sigma_mm, o.speed_mm_s)
            else:
                assert (flags, sigma, speed) == (0, 0xFFFF, 0xFFFF)  # "00 FF FF FF FF"


def test_json_1_0_receivers_see_only_new_keys_which_they_ignore():
    old_keys = {"valid", "pos_mm", "faces", "reproj_px"}
    d = json.loads(GOLDEN_JSON[0])
    for o in d["limbs"].values():
        assert set(o) - old_keys <= {"sigma_mm", "speed_mm_s", "too_fast"}
    assert set(d["reference"]) - old_keys == {"held", "age_ms"}


def test_extensions_shorter_than_1_1_defines_are_malformed_and_longer_ones_are_read_in_part():
    body = GOLDEN["frame_tracked"][12:-4]
    objects_end = 29 + 8 * 4
    short = body[:objects_end] + b"\x02" + body[objects_end + 1:]  # R = 2: a reference extension cut short
    with pytest.raises(p.ProtocolError, match="extension"):
        p.decode(recrc(GOLDEN["frame_tracked"][:12] + short + b"\0\0\0\0"))
    # a later minor grows every object extension by 2 bytes: a 1.1 receiver reads its 5 and skips the rest
    ref_ext, objs = body[objects_end:objects_end + 4], body[objects_end + 5:]
    grown = body[:objects_end] + ref_ext + b"\x07" + b"".join(objs[i:i + 5] + b"\xaa\xbb" for i in range(0, 20, 5))
    head = p.HEADER.pack(b"MV", 1, 2, p.FRAME, 0, len(grown), 7)
    later = p.decode(recrc(head + grown + b"\0\0\0\0"), names=gv.LIMBS)
    assert later.objects == p.decode(GOLDEN["frame_tracked"], names=gv.LIMBS).objects


def obj(**fields) -> ObjectState:
    return ObjectState(True, fields.pop("pos", (1.0, 2.0, 3.0)), (1,), 0.5, **fields)


def both_ways(o: ObjectState, ref: ReferenceState = ReferenceState(True, 0.3)) -> tuple[p.Tracked, p.Tracked, dict]:
    r = FrameRecord(1, 0, 1, 1.0, ref, {"a": o})
    enc = p.Encoder(["a"])
    b = p.decode(enc.frame_binary(r, 0, 0), names=["a"])
    line = enc.frame_json(r, 0, 0)
    return b.objects[0], p.decode(line).objects[0], json.loads(line)


def test_sigma_or_speed_that_is_not_a_number_is_sent_as_not_available():
    for bad in (float("nan"), float("inf"), -float("inf")):
        b, j, d = both_ways(obj(sigma_mm=bad, speed_mm_s=bad))
        assert b.sigma_mm is b.speed_mm_s is j.sigma_mm is j.speed_mm_s is None
        assert "sigma_mm" not in d["limbs"]["a"] and b.valid and j.valid


@settings(max_examples=200)
@given(st.floats(0, 6000), st.floats(0, 60000), st.booleans(), st.floats(0, 60000), st.booleans())
def test_json_and_binary_carry_the_same_1_1_values(sigma, speed, too_fast, age, held):
    b, j, _ = both_ways(obj(sigma_mm=sigma, speed_mm_s=speed, too_fast=too_fast))
    assert (b.sigma_mm, b.speed_mm_s, b.too_fast) == (j.sigma_mm, j.speed_mm_s, j.too_fast)
    assert b.sigma_mm == pytest.approx(sigma, abs=0.0501) and b.speed_mm_s == pytest.approx(speed, abs=0.501)
    r = FrameRecord(1, 0, 1, 1.0, ReferenceState(True, 0.3, held, age), {})
    enc = p.Encoder([])
    rb, rj = p.decode(enc.frame_binary(r, 0, 0)).reference, p.decode(enc.frame_json(r, 0, 0)).reference
    assert (rb.held, rb.age_ms) == (rj.held, rj.age_ms) == (held, float(round(age)))


def test_a_reference_that_is_not_valid_has_no_age_and_is_never_held():
    r = FrameRecord(1, 0, 1, 1.0, ReferenceState(False), {})
    enc = p.Encoder([])
    for ref in (p.decode(enc.frame_binary(r, 0, 0)).reference, p.decode(enc.frame_json(r, 0, 0)).reference):
        assert ref == p.Tracked(False)
    assert json.loads(enc.frame_json(r, 0, 0))["reference"] == {"valid": False}


def test_an_object_seen_without_the_reference_is_exactly_not_valid_in_json():
    seen = ObjectState(False, None, (3, 4), 0.4, cam_pos_mm=(1.0, 2.0, 400.0), sigma_mm=2.0)
    r = FrameRecord(1, 0, 1, 1.0, ReferenceState(False), {"a": seen})
    assert json.loads(p.Encoder(["a"]).frame_json(r, 0, 0))["limbs"]["a"] == {"valid": False}


# --- rounding, saturation and clamping: the table in docs/protocol.md §2.3 ----------------------

def spec_table(after_heading: str, first_column: str) -> list[list[str]]:
    section = SPEC.split(after_heading, 1)[1]
    rows = [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in section.splitlines() if line.startswith("|")]
    start = next(i for i, r in enumerate(rows) if r[0] == first_column)
    out = []
    for r in rows[start + 2:]:
        if len(r) != len(rows[start]):
            break
        out.append(r)
    return out


def encoded(field: str, value: float) -> tuple[int, object]:
    """(integer the binary stores, value JSON writes, or 'absent') for one row of the table."""
    o, ref, gain = obj(sigma_mm=1.0, speed_mm_s=1.0), ReferenceState(True, 0.3), 1.0
    if field == "position":
        o = obj(pos=(value, 0.0, 0.0))
    elif field == "reprojection":
        o = ObjectState(True, (1.0, 2.0, 3.0), (1,), value)
    elif field in ("sigma_mm", "speed_mm_s"):
        o = obj(**{field: value})
    elif field == "age_ms":
        ref = ReferenceState(True, 0.3, True, value)
    elif field == "gain":
        gain = value
    r = FrameRecord(1, 0, 1, gain, ref, {"a": o})
    enc = p.Encoder(["a"])
    body = enc.frame_binary(r, 0, 0)[12:-4]
    d = json.loads(enc.frame_json(r, 0, 0))
    o_at, ext = 29, 29 + 8 + 1 + 3 + 1
    status, x, _, _, reproj = p.OBJECT.unpack_from(body, o_at)
    flags, sigma, speed = p.OBJ_EXT.unpack_from(body, ext)
    stored = {"position": x, "reprojection": reproj, "sigma_mm": sigma, "speed_mm_s": speed,
              "age_ms": p.REF_EXT.unpack_from(body, 29 + 8 + 1)[1], "gain": p.FRAME_FIXED.unpack_from(body)[5]}[field]
    limb = d["limbs"]["a"]
    written = {"position": limb["pos_mm"][0], "reprojection": limb.get("reproj_px", "absent"),
               "sigma_mm": limb.get("sigma_mm", "absent"), "speed_mm_s": limb.get("speed_mm_s", "absent"),
               "age_ms": d["reference"].get("age_ms", "absent"), "gain": d["gain"]}[field]
    clamped = bool(status & p.OBJ_CLAMPED)
    return stored, written, clamped


def test_every_rounding_example_in_the_spec_is_what_both_encoders_produce():
    rows = spec_table("### 2.3 Rounding", "field")
    assert len(rows) >= 12
    for field, value, binary, json_text in rows:
        stored, written, clamped = encoded(field, float(value))
        assert stored == int(re.match(r"-?\d+", binary).group()), (field, value, binary)
        assert clamped == ("clamped" in binary), (field, value, binary)
        assert written == ("absent" if json_text == "absent" else json.loads(json_text)), (field, value, json_text)


# --- order of checks (docs/protocol.md §2.1) ----------------------------------------------------

def test_checks_come_in_the_order_the_spec_gives():
    good = GOLDEN["frame_tracked_hmac"]
    other_major = with_body(GOLDEN["frame_tracked"], b"", major=2)  # a good CRC, another major, and untagged
    corrupted_major = bytearray(other_major)
    corrupted_major[20] ^= 1  # and a bad CRC as well
    cases = [(good[:15], "truncated"), (b"XY" + good[2:], "magic"), (good + b"\0", "length"),
             (bytes(corrupted_major), "CRC"), (other_major, "major")]
    for data, reason in cases:
        with pytest.raises(p.ProtocolError, match=reason):
            p.decode(data, key=gv.KEY, names=gv.LIMBS)
    with pytest.raises(p.ProtocolError, match="HMAC"):  # the tag is checked after the version
        p.decode(recrc(good[:30] + bytes([good[30] ^ 1]) + good[31:]), key=gv.KEY)


def test_json_without_proc_us_decodes_as_unknown_which_binary_sends_as_0():
    r = FrameRecord(1, 5_000, 1, 1.0, ReferenceState(True), {})  # no t_processed_ns: processing time unknown
    enc = p.Encoder([])
    assert "proc_us" not in json.loads(enc.frame_json(r, 0, 10_000))
    assert p.decode(enc.frame_binary(r, 0, 10_000)).proc_latency_us == 0


def test_json_faces_are_sorted_as_in_the_golden_vectors_whatever_order_the_detector_gave():
    limb = ObjectState(True, (1.0, 2.0, 3.0), (8, 6, 7), 0.5)
    r = FrameRecord(1, 10, 2000, 2.0, ReferenceState(True, 0.3), {"left_wrist": limb})
    assert json.loads(p.Encoder(["left_wrist"]).frame_json(r, 0, 20))["limbs"]["left_wrist"]["faces"] == [6, 7, 8]
    assert r.to_dict()["limbs"]["left_wrist"]["faces"] == [6, 7, 8]  # `movitd track` prints the same
    golden = [json.loads(line) for line in GOLDEN_JSON if line.strip()]
    faces = [o["faces"] for m in golden if m["class"] == "FRAME" for o in m["limbs"].values() if "faces" in o]
    assert faces and all(f == sorted(f) for f in faces)
    assert "ascending" in SPEC.split("## 3. JSON encoding", 1)[1].split("\n## ", 1)[0]


def test_the_spec_says_unkeyed_json_has_no_integrity_check_and_what_to_use_instead():
    json_section = SPEC.split("## 3. JSON encoding", 1)[1].split("\n## ", 1)[0]
    assert "no integrity check of its own" in json_section and "UDP checksum" in json_section
    assert "**binary**" in json_section and "`auth.key_file`" in json_section


def test_the_spec_points_the_operator_to_the_output_config_keys_the_readme_documents():
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    overview = SPEC.split("## 1. Overview", 1)[1].split("\n## ", 1)[0]
    assert '"Configuration reference"' in overview and "## Configuration reference" in readme
    for key in ("`outputs`", "`auth.key_file`", "format: json|binary", "baud (115200)"):
        assert key in overview
    from movitd import config

    example = re.search(r"```yaml\n(.*?)```", overview, re.S).group(1)
    cfg = config.parse("markers: {reference: {id: 0, size_mm: 40}}\n" + "\n".join(
        line[2:] for line in example.splitlines()))
    assert [o.type for o in cfg.outputs] == ["udp", "serial"] and cfg.outputs[1].baud == 115200


# --- the configuration digest: the worked example of docs/protocol.md §2.8 ----------------------

def digest_section() -> str:
    return SPEC.split("## 2.8 Configuration digest", 1)[1].split("\n## ", 1)[0]


def worked_digest_examples() -> list[tuple[str, str, str, str]]:
    """Each worked example of §2.8: the YAML, its canonical text, its SHA-256 and its digest."""
    section = digest_section()
    examples = list(zip(re.findall(r"```yaml\n(.*?)```", section, re.S),
                        re.findall(r"```json\n(.*?)\n```", section, re.S),
                        re.findall(r"SHA-256 is\s+`([0-9a-f]{64})`", section),
                        re.findall(r"digest \*\*`([0-9a-f]{16})`\*\*", section)))
    assert len(examples) == 2, "a flat reference with bracelets, a reference body with the defaults"
    return examples


def default_limbs_from_the_spec() -> dict:
    """The table of default limbs in §2.8, read as a receiver would."""
    rows = re.findall(r"^ *\| `(\w+)` \| `(\[[\d,]+\])` \| `([\d.]+)` \| `(null)` \| `([\d.]+)` \|$",
                      digest_section(), re.M)
    return {name: {"diameter_mm": float(d), "face_size_mm": None, "ids": json.loads(ids), "thickness_mm": float(t)}
            for name, ids, d, _, t in rows}


def canonical_from_the_recipe(markers: dict) -> str:
    """§2.8 followed word by word on the YAML's own mapping, without movitd's config code."""
    def mm(v):
        return None if v is None else float(v)

    ref = markers["reference"]
    if "ids" in ref:  # a reference body: six keys, unset ones as the recipe says
        reference = {"columns": ref.get("columns"), "fold_deg": mm(ref.get("fold_deg", 110.0)),
                     "ids": [int(i) for i in ref["ids"]], "layout": ref["layout"], "size_mm": mm(ref["size_mm"]),
                     "spacing_mm": mm(ref.get("spacing_mm"))}
    else:
        reference = {"id": int(ref["id"]), "size_mm": mm(ref["size_mm"])}
    if "bracelets" in markers:
        bracelets = {name: {"diameter_mm": mm(b["diameter_mm"]), "face_size_mm": mm(b.get("face_size_mm")),
                            "ids": [int(i) for i in b["ids"]], "thickness_mm": mm(b.get("thickness_mm", 0.0))}
                     for name, b in markers["bracelets"].items()}
    else:
        bracelets = default_limbs_from_the_spec()
    doc = {
        "dictionary": markers.get("dictionary", "DICT_4X4_50"),
        "reference": reference,
        "bracelets": bracelets,
        "singles": {name: {"id": int(m["id"]), "size_mm": mm(m["size_mm"])}
                    for name, m in (markers.get("singles") or {}).items()},
    }
    return json.dumps(doc, sort_keys=True, separators=(",", ":"))


def test_the_worked_digest_examples_recompute_from_the_recipe_in_the_spec():
    import hashlib

    import yaml

    for yaml_text, canonical, sha, digest in worked_digest_examples():
        assert canonical_from_the_recipe(yaml.safe_load(yaml_text)["markers"]) == canonical
        assert f"one line, {len(canonical.encode())} bytes" in SPEC
        assert hashlib.sha256(canonical.encode()).hexdigest() == sha and sha[:16] == digest
        assert p.config_digest(json.loads(canonical)) == digest


def test_the_default_limbs_listed_in_the_digest_recipe_are_the_configs_defaults():
    from movitd import config

    spec = default_limbs_from_the_spec()
    assert list(spec) == list(config.default_bracelets())
    for name, b in config.default_bracelets().items():
        assert spec[name] == {"diameter_mm": b.diameter_mm, "face_size_mm": b.face_size_mm, "ids": list(b.ids),
                              "thickness_mm": b.thickness_mm}


def test_the_digest_escapes_non_ascii_names_as_the_recipe_says():
    """Lowercase hex, a surrogate pair outside the BMP, keys sorted by code point of the name."""
    text = json.dumps({"\U0001f9f8": 1, "\ufb01": 2, "b\u00e4r\x7f/": 3}, sort_keys=True, separators=(",", ":"))
    assert text == '{"b\\u00e4r\\u007f/":3,"\\ufb01":2,"\\ud83e\\uddf8":1}'
    for escaped in ("\\u00e4", "\\u007f", "\\ud83e\\uddf8"):
        assert escaped in digest_section()


def test_the_daemon_announces_the_worked_example_digests_for_those_configs():
    from movitd import config
    from movitd.stream import Streamer

    for yaml_text, _, _, digest in worked_digest_examples():
        assert Streamer(config.parse(yaml_text)).digest == digest
    assert Streamer(config.parse("markers: {reference: {id: 0, size_mm: 40}}\n")).digest == "a1e870ab96296367"
    assert "give `a1e870ab96296367`" in SPEC


def test_the_digest_recipe_names_every_key_of_the_marker_config():
    """A new markers key must be added to the recipe (docs/protocol.md §2.8, stream.digest_source) on purpose."""
    import dataclasses

    from movitd import config
    from movitd.stream import digest_source

    flat = config.parse("markers: {reference: {id: 0, size_mm: 40}, singles: {crib: {id: 30, size_mm: 50}}}\n")
    tent = config.parse("markers: {reference: {ids: [40, 41], layout: tent, size_mm: 30}}\n")
    seen: set[str] = set()
    for cfg in (flat, tent):
        d = digest_source(cfg.markers)
        seen |= set(d) | set(d["reference"]) | set(next(iter(d["bracelets"].values()))) | {
            k for m in d["singles"].values() for k in m}
    section = digest_section()
    for cls in (config.MarkersConfig, config.ReferenceConfig, config.BraceletConfig, config.SingleConfig):
        for f in dataclasses.fields(cls):
            assert f.name in seen, f"{cls.__name__}.{f.name} is not in the HELLO digest recipe"
            assert f"`{f.name}`" in section or f'"{f.name}"' in section, f"§2.8 does not name {f.name}"


def test_the_key_is_the_file_text_with_ascii_whitespace_trimmed_not_decoded_hex(tmp_path):
    key = tmp_path / "key"
    hex_text = "3f9a" * 16
    key.write_bytes(b" \t\x0b\x0c\r\n" + hex_text.encode() + b"\r\n\n")
    key.chmod(0o600)
    assert p.load_key(key) == hex_text.encode()  # 64 ASCII bytes, not the 32 bytes they spell
    key.write_bytes(b"two words of a pass phrase\n")
    assert p.load_key(key) == b"two words of a pass phrase"  # whitespace inside is kept


def test_the_readme_frame_record_example_has_the_keys_the_encoder_writes():
    readme = (Path(__file__).parents[1] / "README.md").read_text().split("## Frame records", 1)[1]
    example = json.loads(re.search(r"```json\n(.*?)```", readme, re.S).group(1))
    full = ObjectState(True, (1.0, 2.0, 3.0), (3, 4), 0.3, sigma_mm=2.4, speed_mm_s=180.0)
    d = FrameRecord(17, 123, 4000, 2.0, ReferenceState(True, 0.21), {"left_wrist": full, "right_wrist": NOT_SEEN}).to_dict()
    assert set(example) == set(d) and set(example["reference"]) == set(d["reference"])
    assert set(example["limbs"]["left_wrist"]) == set(d["limbs"]["left_wrist"])
    assert example["limbs"]["right_wrist"] == d["limbs"]["right_wrist"] == {"valid": False}
