"""The wire format: golden vectors, sizes, versioning rules, and decoders that reject garbage cleanly."""

from __future__ import annotations

import binascii
import os
import struct
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings, strategies as st

from movitd import protocol as p
from movitd.records import FrameRecord, ObjectState, ReferenceState

sys.path.insert(0, str(Path(__file__).parent / "golden"))
import vectors as gv  # noqa: E402

GOLDEN = dict(p.iter_hex_vectors((gv.HERE / "binary.hex").read_text()))
GOLDEN_JSON = (gv.HERE / "json.ndjson").read_bytes().splitlines(keepends=True)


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


def test_golden_nothing_tracked_frame_says_so_with_flags():
    f = p.decode(GOLDEN["frame_nothing_tracked"], names=gv.LIMBS)
    assert not f.reference.valid and f.reference.reproj_px is None
    assert all(not o.valid and o.pos_mm is None for o in f.objects)


def test_golden_hello_heartbeat_status_decode():
    h = p.decode(GOLDEN["hello"])
    assert (h.session, h.digest, h.fps, h.daemon) == (0x1A2B3C4D, "0123456789abcdef", 40.0, "movitd 0.1.0")
    assert h.limbs == gv.LIMBS and h.singles == () and (h.major, h.minor) == (1, 0)
    assert p.decode(GOLDEN["heartbeat"]) == gv.HEARTBEAT
    assert p.decode(GOLDEN["status"]) == gv.STATUS


def test_golden_json_frame_decodes_like_the_binary_one_within_quantisation():
    j = p.decode(GOLDEN_JSON[0])
    b = p.decode(GOLDEN["frame_tracked"], names=gv.LIMBS)
    assert j.names == gv.LIMBS and (j.seq, j.msg_seq, j.t_capture_ns, j.send_latency_us) == (b.seq, b.msg_seq, b.t_capture_ns, b.send_latency_us)
    for oj, ob in zip(j.objects, b.objects):
        assert oj.valid == ob.valid and oj.n_faces == ob.n_faces
        if oj.valid:
            assert ob.pos_mm == pytest.approx(oj.pos_mm, abs=0.051)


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


def test_binary_frame_for_four_limbs_and_reference_fits_in_100_bytes_with_and_without_hmac():
    r = busiest_record()
    assert len(p.Encoder(gv.LIMBS).frame_binary(r, 1, r.t_capture_ns + 10**8)) == 77
    assert len(p.Encoder(gv.LIMBS, key=gv.KEY).frame_binary(r, 1, r.t_capture_ns + 10**8)) == 93
    assert len(p.serial_frame(GOLDEN["frame_tracked_hmac"])) <= 95  # COBS + delimiter


def test_json_frame_with_three_of_four_limbs_tracked_fits_in_600_bytes():
    assert len(GOLDEN_JSON[0]) <= 600 and len(GOLDEN_JSON[1]) <= 600  # with the HMAC field too


def four_tracked_record() -> FrameRecord:
    """All four bracelets tracked from three faces (the most a camera sees of a five-sided bracelet)."""
    o = ObjectState(True, (-987.65, -987.65, -987.65), (45, 46, 47), 1.234)
    return FrameRecord(seq=9_999_999, t_capture_ns=9_999_999_999_999_999, exposure_us=33333, gain=16.0,
                       reference=ReferenceState(True, 1.234), limbs={n: o for n in gv.LIMBS},
                       t_processed_ns=9_999_999_999_999_999 + 99_999_999)


def test_json_frame_with_all_four_limbs_tracked_fits_in_600_bytes():
    r = four_tracked_record()
    line = p.Encoder(gv.LIMBS).frame_json(r, 99_999_999, r.t_capture_ns + 10**8)
    assert len(line) <= 600, len(line)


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
    # 77 bytes with zeros in them: COBS adds exactly one byte (no run of 254 non-zero bytes)
    assert len(p.cobs_encode(GOLDEN["frame_tracked"])) == 78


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
