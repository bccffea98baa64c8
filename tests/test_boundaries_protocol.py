"""The wire format at its edges: just inside and just outside every range, saturation and key rule
that docs/protocol.md states (positions in 0.1 mm, reprojection in 1/20 px, sigma in 0.1 mm)."""

from __future__ import annotations

import binascii
import struct

import pytest

from movitd import protocol as p
from movitd.records import FrameRecord, ObjectState, ReferenceState


def _one(obj: ObjectState, ref: ReferenceState = ReferenceState(True)) -> p.Tracked:
    rec = FrameRecord(1, 0, 1, 1.0, ref, {"a": obj})
    return p.decode(p.Encoder(["a"]).frame_binary(rec, 0, 0), names=["a"]).objects[0]


def _ref(ref: ReferenceState) -> p.Tracked:
    rec = FrameRecord(1, 0, 1, 1.0, ref, {})
    return p.decode(p.Encoder([]).frame_binary(rec, 0, 0)).reference


# --- positions: ±3276.7 mm in 0.1 mm steps; INT16_MIN is "not tracked" --------------------------

@pytest.mark.parametrize("mm", [3276.7, -3276.7, 0.05, -0.04])
def test_positions_just_inside_the_range_are_sent_exactly_and_not_flagged(mm):
    o = _one(ObjectState(True, (mm, 0.0, 0.0), (1,)))
    assert o.valid and not o.clamped
    assert o.pos_mm[0] == pytest.approx(round(mm * 10) / 10, abs=1e-9)


@pytest.mark.parametrize("mm, sent", [(3276.76, 3276.7), (-3276.76, -3276.7), (-3276.8, -3276.7), (-1e9, -3276.7)])
def test_positions_just_outside_are_clamped_flagged_and_never_the_untracked_code(mm, sent):
    o = _one(ObjectState(True, (0.0, mm, 0.0), (1,)))
    assert o.valid and o.clamped and o.pos_mm == (0.0, sent, 0.0)
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True), {"a": ObjectState(True, (0.0, mm, 0.0), (1,))})
    body = p.Encoder(["a"]).frame_binary(rec, 0, 0)[p.HEADER.size + p.FRAME_FIXED.size:]
    _, _, y, _, _ = p.OBJECT.unpack_from(body)
    assert y == round(sent * 10) != p.NO_POS


def test_an_untracked_object_carries_int16_min_and_the_face_count_saturates_at_15():
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True), {"a": ObjectState(False)})
    body = p.Encoder(["a"]).frame_binary(rec, 0, 0)[p.HEADER.size + p.FRAME_FIXED.size:]
    assert p.OBJECT.unpack_from(body) == (0, p.NO_POS, p.NO_POS, p.NO_POS, p.NO_REPROJ)
    assert _one(ObjectState(True, (1.0, 2.0, 3.0), tuple(range(15)))).n_faces == 15
    assert _one(ObjectState(True, (1.0, 2.0, 3.0), tuple(range(16)))).n_faces == 15
    assert _one(ObjectState(True, (1.0, 2.0, 3.0), (4, 5))).n_faces == 2


# --- reprojection: 1/20 px, measured values saturate at 254 (12.7 px), 0xFF = not available -----

@pytest.mark.parametrize("px, back", [(12.7, 12.7), (12.75, 12.7), (500.0, 12.7), (0.0, 0.0), (0.05, 0.05)])
def test_a_saturated_reprojection_decodes_as_12_7_px_never_as_not_available(px, back):
    assert _one(ObjectState(True, (0, 0, 0), (1,), px)).reproj_px == pytest.approx(back)
    assert _ref(ReferenceState(True, px)).reproj_px == pytest.approx(back)


def test_a_missing_reprojection_is_not_available_for_objects_and_the_reference():
    assert _one(ObjectState(True, (0, 0, 0), (1,), None)).reproj_px is None
    assert _ref(ReferenceState(True, None)).reproj_px is None


# --- 1.1 u16 fields: saturate at 0xFFFE, 0xFFFF = not available ---------------------------------

def test_sigma_speed_and_age_saturate_just_below_the_not_available_code():
    o = _one(ObjectState(True, (0, 0, 0), (1,), 0.1, sigma_mm=6553.4, speed_mm_s=65534.0))
    assert (o.sigma_mm, o.speed_mm_s) == (6553.4, 65534.0)
    o = _one(ObjectState(True, (0, 0, 0), (1,), 0.1, sigma_mm=1e9, speed_mm_s=1e9))
    assert (o.sigma_mm, o.speed_mm_s) == (6553.4, 65534.0)
    assert _ref(ReferenceState(True, 0.1, True, 1e9)).age_ms == 65534.0
    assert _ref(ReferenceState(True, 0.1, True, 65534.0)).age_ms == 65534.0
    o = _one(ObjectState(True, (0, 0, 0), (1,), 0.1, sigma_mm=-1.0, speed_mm_s=float("nan")))
    assert o.sigma_mm == 0.0 and o.speed_mm_s is None


def test_the_held_flag_and_too_fast_flag_travel_in_their_extension_bits():
    r = _ref(ReferenceState(True, 0.1, True, 40.0))
    assert r.held and r.age_ms == 40.0
    r = _ref(ReferenceState(True, 0.1, False, 0.0))
    assert not r.held and r.age_ms == 0.0
    assert _one(ObjectState(True, (0, 0, 0), (1,), too_fast=True)).too_fast
    assert not _one(ObjectState(True, (0, 0, 0), (1,), too_fast=False)).too_fast


def test_latencies_saturate_at_u32_and_never_go_negative():
    rec = FrameRecord(1, 10**12, 1, 1.0, ReferenceState(True), {}, t_processed_ns=10**12 - 5000)
    f = p.decode(p.Encoder([]).frame_binary(rec, 0, 10**12 - 1000))
    assert (f.send_latency_us, f.proc_latency_us) == (0, 0)
    f = p.decode(p.Encoder([]).frame_binary(rec, 0, 10**12 + 2**32 * 1000 + 10**9))
    assert f.send_latency_us == p.U32_MAX
    f = p.decode(p.Encoder([]).frame_binary(rec, 0, 10**12 + 1499))
    assert f.send_latency_us == 1


def test_gain_travels_in_hundredths():
    rec = FrameRecord(1, 0, 1, 2.345, ReferenceState(True), {})
    assert p.decode(p.Encoder([]).frame_binary(rec, 0, 0)).gain == pytest.approx(2.34, abs=0.011)


def test_255_limbs_and_singles_fit_a_binary_frame_256_do_not():
    names = [f"n{i}" for i in range(255)]
    p.Encoder(names[:200], names[200:])
    with pytest.raises(ValueError, match="255"):
        p.Encoder(names, ["one more"])


# --- strings and framing ------------------------------------------------------------------------

def test_names_longer_than_255_bytes_are_cut_at_a_character_boundary():
    h = p.Hello(1, 2, 3, "00" * 8, 40.0, "é" * 200, ("x" * 300,), ())
    back = p.decode(p.Encoder(["x"]).hello_binary(h))
    assert back.daemon == "é" * 127 and back.limbs == ("x" * 255,)
    assert back.fps == 40.0 and back.clock == p.CLOCK


def test_a_frame_of_exactly_max_frame_bytes_passes_the_deframer_and_one_more_is_an_overrun():
    d = p.Deframer(max_frame=10)
    assert d.feed(b"\x01" * 10 + b"\x00") == [b"\x01" * 10]
    assert d.overruns == 0
    assert d.feed(b"\x01" * 11 + b"\x00" + b"\x02\x00") == [b"\x02"]
    assert d.overruns == 1
    d.feed(b"\x01" * 10)
    assert d.overruns == 1  # 10 waiting is still a frame
    d.feed(b"\x01")
    assert d.overruns == 2  # 11 without a delimiter: dropped
    assert d.feed(b"\x03\x00") == [b"\x03"]


def test_empty_frames_between_delimiters_are_skipped():
    assert p.Deframer().feed(b"\x00\x00\x02\x05\x00\x00") == [b"\x02\x05"]


@pytest.mark.parametrize("n", [253, 254, 255, 508, 509])
def test_cobs_around_its_254_byte_blocks(n):
    data = bytes((i % 255) + 1 for i in range(n))
    enc = p.cobs_encode(data)
    assert 0 not in enc and p.cobs_decode(enc) == data
    assert len(enc) == n + 1 + n // 254  # one code byte per full block of 254, and the last block's


def test_a_truncated_cobs_block_and_a_zero_in_a_frame_are_errors():
    with pytest.raises(p.ProtocolError, match="past the end"):
        p.cobs_decode(b"\x05ab")
    with pytest.raises(p.ProtocolError, match="zero"):
        p.cobs_decode(b"\x03a\x00")


def test_a_message_one_byte_short_or_long_of_its_header_length_is_rejected():
    msg = p.Encoder([]).heartbeat_binary(p.Heartbeat(5, 6, "tracking", 7))
    assert p.decode(msg) == p.Heartbeat(5, 6, "tracking", 7)
    for bad in (msg[:-1], msg + b"\x00"):
        with pytest.raises(p.ProtocolError, match="length mismatch|CRC"):
            p.decode(bad)
    with pytest.raises(p.ProtocolError, match="truncated"):
        p.decode(msg[:p.HEADER.size + p.CRC_LEN - 1])


def test_unknown_state_names_travel_as_other_in_heartbeats_and_by_name_in_status():
    enc = p.Encoder([])
    assert p.decode(enc.heartbeat_binary(p.Heartbeat(1, 2, "dancing", 3))).state == "other"
    assert p.decode(enc.status_binary(p.Status(1, 2, "dancing", "why"))).state == "dancing"
    for name, code in p.STATES.items():
        assert p.decode(enc.heartbeat_binary(p.Heartbeat(1, 2, name, 3))).state == name
        assert p.state_code(name) == code


def test_msg_seq_wraps_at_32_bits():
    msg = p.Encoder([]).heartbeat_binary(p.Heartbeat(2**32 + 3, 0, "tracking", 0))
    assert p.decode(msg).msg_seq == 3


# --- keys: >= 16 bytes, no access for group or others -------------------------------------------

@pytest.mark.parametrize("mode", [0o640, 0o620, 0o610, 0o604, 0o602, 0o601, 0o660])
def test_a_key_file_any_group_or_other_bit_opens_is_refused(tmp_path, mode):
    key = tmp_path / "key"
    key.write_text("k" * 32)
    key.chmod(mode)
    with pytest.raises(p.KeyFileError, match="chmod 600"):
        p.load_key(key)
    assert p.load_key(key, private=False) == b"k" * 32


@pytest.mark.parametrize("mode", [0o600, 0o400, 0o700])
def test_a_key_file_for_its_owner_alone_is_read(tmp_path, mode):
    key = tmp_path / "key"
    key.write_text("k" * 32)
    key.chmod(mode)
    assert p.load_key(key) == b"k" * 32


def test_a_key_of_exactly_16_bytes_is_enough_and_15_is_not(tmp_path):
    key = tmp_path / "key"
    key.write_bytes(b"  " + b"a" * 16 + b"\n")
    key.chmod(0o600)
    assert p.load_key(key) == b"a" * 16
    key.write_bytes(b"a" * 15 + b"\n\n")
    with pytest.raises(p.KeyFileError, match="15 bytes, need at least 16"):
        p.load_key(key)


# --- HMAC fields --------------------------------------------------------------------------------

KEY = b"0123456789abcdef0123"


def test_a_json_hmac_field_of_31_33_or_uppercase_digits_is_malformed():
    line = p.Encoder([], key=KEY).heartbeat_json(p.Heartbeat(1, 2, "tracking", 3)).rstrip(b"\n")
    assert p.decode(line, KEY).authenticated
    hexpart = line[-34:-2]
    for bad in (hexpart[:-1], hexpart + b"0", b"A" * 32):
        with pytest.raises(p.ProtocolError, match="malformed hmac"):
            p.decode(line[:-34] + bad + b'"}', KEY)


def test_a_binary_tag_from_another_key_is_refused_and_without_a_key_read_unauthenticated():
    msg = p.Encoder([], key=KEY).heartbeat_binary(p.Heartbeat(1, 2, "tracking", 3))
    assert p.decode(msg, KEY).authenticated
    with pytest.raises(p.ProtocolError, match="HMAC"):
        p.decode(msg, b"another key of 16+")
    assert not p.decode(msg).authenticated


def test_the_1_1_extension_sizes_at_their_minimum_are_read_and_one_less_is_malformed():
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True, 0.1, True, 7.0),
                      {"a": ObjectState(True, (1, 2, 3), (1,), 0.1, sigma_mm=2.0, speed_mm_s=3.0)})
    msg = p.Encoder(["a"]).frame_binary(rec, 0, 0)
    body = bytearray(msg[p.HEADER.size:-p.CRC_LEN])
    off = p.FRAME_FIXED.size + p.OBJECT.size
    assert body[off] == p.REF_EXT.size and body[off + 1 + p.REF_EXT.size] == p.OBJ_EXT.size
    f = p.decode(msg, names=["a"])
    assert f.reference.age_ms == 7.0 and f.objects[0].sigma_mm == 2.0

    def reframed(b: bytes) -> bytes:
        head = p.HEADER.pack(p.MAGIC, p.MAJOR, p.MINOR, p.FRAME, 0, len(b), 0)
        return head + b + struct.pack("<I", binascii.crc32(head + b))

    short = bytearray(body)
    short[off] = p.REF_EXT.size - 1
    with pytest.raises(p.ProtocolError, match="reference extension"):
        p.decode(reframed(bytes(short)))
    short = bytearray(body)
    short[off + 1 + p.REF_EXT.size] = p.OBJ_EXT.size - 1
    with pytest.raises(p.ProtocolError, match="object extensions"):
        p.decode(reframed(bytes(short)))


# --- the words of each rejection (what `movitd listen` and the logs show) -------------------------

def _reframe(body: bytes, mtype: int = p.FRAME, major: int = p.MAJOR) -> bytes:
    head = p.HEADER.pack(p.MAGIC, major, p.MINOR, mtype, 0, len(body), 0)
    return head + body + struct.pack("<I", binascii.crc32(head + body))


def test_each_binary_rejection_says_exactly_what_was_wrong():
    msg = p.Encoder([]).heartbeat_binary(p.Heartbeat(5, 6, "tracking", 7))
    cases = [
        (msg[:9], "truncated: 9 bytes"),
        (b"XX" + msg[2:], "bad magic"),
        (msg + b"\x00", f"length mismatch: {len(msg) + 1} bytes, header says {len(msg)}"),
        (msg[:-1] + bytes([msg[-1] ^ 1]), "CRC mismatch"),
        (_reframe(b"", p.HEARTBEAT, major=p.MAJOR + 1), f"protocol major {p.MAJOR + 1}, this receiver speaks {p.MAJOR}"),
    ]
    for data, message in cases:
        with pytest.raises(p.ProtocolError) as e:
            p.decode(data)
        assert str(e.value) == message
    with pytest.raises(p.ProtocolError) as e:
        p.decode(_reframe(b"\x01", p.HEARTBEAT))
    assert str(e.value).startswith("malformed HEARTBEAT body: ")  # and struct's own words
    with pytest.raises(p.ProtocolError) as e:
        p.decode(msg, KEY)
    assert str(e.value) == "untagged message while a key is configured"
    tagged = p.Encoder([], key=KEY).heartbeat_binary(p.Heartbeat(5, 6, "tracking", 7))
    with pytest.raises(p.ProtocolError) as e:
        p.decode(tagged, b"another key of 16+")
    assert str(e.value) == "HMAC mismatch"


def test_each_json_rejection_says_exactly_what_was_wrong():
    line = p.Encoder([], key=KEY).heartbeat_json(p.Heartbeat(1, 2, "tracking", 3))
    cases = [
        (b'{"class":"HEARTBEAT"}', KEY, "untagged message while a key is configured"),
        (line.replace(line[-35:-3], b"0" * 31), KEY, "malformed hmac field (32 lowercase hex digits)"),
        (line.replace(b'"frames":3', b'"frames":4'), KEY, "HMAC mismatch"),
        (b"{nope", None, "not JSON: Expecting property name enclosed in double quotes: line 1 column 2 (char 1)"),
        (b'{"v":2,"class":"FRAME"}', None, "protocol major 2, this receiver speaks 1"),
        (b'{"v":1,"class":"HEARTBEAT","msg_seq":1}', None, "malformed 'HEARTBEAT' message: KeyError('t_sent_ns')"),
        (b'{"v":1,"class":"STATUS","msg_seq":true}', None,
         "malformed 'STATUS' message: TypeError('expected an integer, got True')"),
    ]
    for data, key, message in cases:
        with pytest.raises(p.ProtocolError) as e:
            p.decode(data, key)
        assert str(e.value) == message, data
    with pytest.raises(p.ProtocolError) as e:
        p.decode_json(b"[1]")
    assert str(e.value) == "not a JSON object"


def test_frame_extension_errors_name_the_sizes():
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True), {"a": ObjectState(True, (1, 2, 3), (1,))})
    body = bytearray(p.Encoder(["a"]).frame_binary(rec, 0, 0)[p.HEADER.size:-p.CRC_LEN])
    off = p.FRAME_FIXED.size + p.OBJECT.size
    short = bytearray(body)
    short[off] = 2
    with pytest.raises(p.ProtocolError) as e:
        p.decode(_reframe(bytes(short)))
    assert str(e.value) == "FRAME reference extension of 2 bytes, 1.1 needs 3"
    short = bytearray(body)
    short[off + 1 + p.REF_EXT.size] = 4
    with pytest.raises(p.ProtocolError) as e:
        p.decode(_reframe(bytes(short)))
    assert str(e.value) == "FRAME object extensions of 4 bytes do not fit the body"
    with pytest.raises(p.ProtocolError) as e:
        p.decode(_reframe(bytes(body[:off - 1])))
    assert str(e.value) == "FRAME body too short for 1 objects"


def test_a_json_object_that_is_not_valid_has_no_faces_and_no_position():
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True), {"a": ObjectState(False)})
    f = p.decode(p.Encoder(["a"]).frame_json(rec, 3, 0))
    assert f.objects == (p.Tracked(False, None, 0),) and f.objects[0].n_faces == 0
    assert f.by_name() == {"a": p.Tracked(False)}


def test_json_frames_carry_speed_blur_and_the_held_reference():
    rec = FrameRecord(1, 0, 1, 1.0, ReferenceState(True, 0.2, True, 30.0),
                      {"a": ObjectState(True, (1.0, 2.0, 3.0), (1, 2), 0.4, sigma_mm=1.5, speed_mm_s=120.0, too_fast=True)})
    f = p.decode(p.Encoder(["a"]).frame_json(rec, 3, 0))
    o = f.objects[0]
    assert (o.pos_mm, o.n_faces, o.reproj_px, o.sigma_mm, o.speed_mm_s, o.too_fast) == ((1.0, 2.0, 3.0), 2, 0.4, 1.5, 120.0, True)
    assert f.reference.held and f.reference.age_ms == 30.0


def test_hex_vector_lines_take_comments_and_blank_lines():
    text = "# header\n\na: 0102 # first\nb:ff\n  # more\n"
    assert list(p.iter_hex_vectors(text)) == [("a", b"\x01\x02"), ("b", b"\xff")]
