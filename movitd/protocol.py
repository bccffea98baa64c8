"""The movitd wire protocol v1: message types, their JSON and binary encodings, and the decoders.

docs/protocol.md is the specification; this module is its reference implementation and is
deliberately stdlib-only (struct, json, binascii, hmac) so that `movitd.client` can
be imported on the gesture computer without OpenCV or numpy.

Every message, in either encoding, carries `msg_seq`: one counter per daemon process, +1 for
every message of any type, running on across a reload's new session (docs/protocol.md §7.1). A receiver finds link loss and reordering from its gaps; the FRAME's
own `seq` (the camera frame number) tells frames the daemon skipped apart from frames the link
lost.
"""

from __future__ import annotations

import binascii
import hashlib
import hmac
import json
import math
import struct
from dataclasses import dataclass
from typing import Iterable, Sequence, Union

from .records import PROTOCOL_VERSION, FrameRecord

MAJOR = PROTOCOL_VERSION  # incompatible change => bump
MINOR = 1  # appended fields => bump (1.1: sigma, speed, too_fast per object; held, age of the reference)
MAGIC = b"MV"
CLOCK = "CLOCK_MONOTONIC"

# message types (binary `type` byte; JSON `class`)
HELLO, FRAME, HEARTBEAT, STATUS = 1, 2, 3, 4
CLASS_NAMES = {HELLO: "HELLO", FRAME: "FRAME", HEARTBEAT: "HEARTBEAT", STATUS: "STATUS"}

FLAG_TAG = 0x01  # an HMAC tag precedes the CRC
TAG_LEN = 16  # bytes of HMAC-SHA256 kept
CRC_LEN = 4

# object status byte (FRAME, per limb/single)
OBJ_VALID = 0x01
OBJ_CLAMPED = 0x02  # a coordinate was beyond ±3276.7 mm and was clamped
OBJ_FACES_SHIFT = 4  # bits 4..7: number of faces the pose used (0..15, saturating)
EXT_TOO_FAST = 0x01  # object extension flags (1.1): moving faster than the exposure allows
EXT_HELD = 0x01  # reference extension flags (1.1): an earlier reference pose is kept

# state codes (HEARTBEAT, STATUS); unknown names travel as OTHER with the name in STATUS
STATES = {"starting": 1, "tracking": 2, "no-reference": 3, "nothing-tracked": 4,
          "camera-lost": 5, "stopped": 6, "source-ended": 7}
STATE_NAMES = {v: k for k, v in STATES.items()}
STATE_OTHER = 255

HEADER = struct.Struct("<2sBBBBHI")  # magic, major, minor, type, flags, body length, msg_seq
FRAME_FIXED = struct.Struct("<IQIIIHBBB")  # seq, t_capture_ns, send_us, proc_us, exposure_us, gain_cB, ref status, ref reproj, n objects
OBJECT = struct.Struct("<BhhhB")  # status, x, y, z (0.1 mm), reproj (1/20 px)
# 1.1, after the objects: u8 size R, reference extension (R bytes), u8 size S, n object extensions (S bytes each);
# later minors may only lengthen them, receivers read what they know and skip the rest
REF_EXT = struct.Struct("<BH")  # flags (bit 0 held), age of the reference pose (ms)
OBJ_EXT = struct.Struct("<BHH")  # flags (bit 0 too_fast), sigma (0.1 mm), speed (mm/s)
HEARTBEAT_BODY = struct.Struct("<QBI")  # t_sent_ns, state code, frames sent
HELLO_FIXED = struct.Struct("<IQ8sHB")  # session, t_sent_ns, digest, fps (1/100 Hz), clock id
STATUS_FIXED = struct.Struct("<QB")  # t_sent_ns, state code
CRC = struct.Struct("<I")

POS_SCALE = 10.0  # binary positions in 0.1 mm units
REPROJ_SCALE = 20.0  # binary reprojection errors in 1/20 px units
GAIN_SCALE = 100.0
U16_MAX, U32_MAX, I16_MAX = 0xFFFF, 0xFFFFFFFF, 0x7FFF
NO_REPROJ = 0xFF  # reprojection error not available; measured values saturate at 254 (12.7 px)
NO_U16 = 0xFFFF  # sigma, speed, age not available; measured values saturate at 0xFFFE
SIGMA_SCALE = 10.0  # binary sigma in 0.1 mm units (JSON rounds to the same steps)
NO_POS = -0x8000  # INT16_MIN in x, y, z of an object that is not tracked: absurd if the flag is ignored
MAX_MESSAGE = 1400  # one Ethernet datagram with room for IP/UDP headers: JSON FRAMEs above it are fragmented
MAX_BINARY = 4096  # no binary message is longer (the daemon refuses a config that would need more)


class ProtocolError(ValueError):
    """A message that must be dropped: truncated, corrupted, forged, or of another major version."""


# --- decoded messages --------------------------------------------------------------------------

@dataclass(frozen=True)
class Tracked:
    """One object (or the reference) as received. `pos_mm` is None whenever `valid` is False."""

    valid: bool
    pos_mm: tuple[float, float, float] | None = None
    n_faces: int = 0
    reproj_px: float | None = None
    clamped: bool = False
    sigma_mm: float | None = None  # 68 % radius of the position error (1.1; None from a 1.0 sender)
    speed_mm_s: float | None = None  # from the limb's motion model (1.1)
    too_fast: bool = False  # faster than the exposure allows: expect blur (1.1)
    held: bool = False  # reference only: an earlier pose kept because this frame missed or rejected it (1.1)
    age_ms: float | None = None  # reference only: age of the pose in use, 0 when measured on this frame (1.1)


@dataclass(frozen=True)
class Hello:
    msg_seq: int
    session: int  # random per daemon start; a new value means counters restart
    t_sent_ns: int
    digest: str  # 16 hex digits: hash of the marker/limb configuration
    fps: float
    daemon: str
    limbs: tuple[str, ...]
    singles: tuple[str, ...]
    major: int = MAJOR
    minor: int = MINOR
    clock: str = CLOCK
    authenticated: bool = False

    @property
    def names(self) -> tuple[str, ...]:
        """Object order of binary FRAMEs: limbs, then singles."""
        return self.limbs + self.singles


@dataclass(frozen=True)
class Frame:
    msg_seq: int
    seq: int  # camera frame number
    t_capture_ns: int  # sender's CLOCK_MONOTONIC, mid-exposure
    send_latency_us: int  # capture -> send
    proc_latency_us: int  # capture -> pose ready
    exposure_us: int
    gain: float
    reference: Tracked
    objects: tuple[Tracked, ...]  # in HELLO order (limbs then singles)
    names: tuple[str, ...] | None = None  # JSON always; binary once a matching HELLO was seen
    authenticated: bool = False

    @property
    def t_sent_ns(self) -> int:
        return self.t_capture_ns + self.send_latency_us * 1000

    def by_name(self) -> dict[str, Tracked]:
        names = self.names or tuple(f"#{i}" for i in range(len(self.objects)))
        return dict(zip(names, self.objects))


@dataclass(frozen=True)
class Heartbeat:
    msg_seq: int
    t_sent_ns: int
    state: str
    frames: int  # FRAMEs sent this session
    authenticated: bool = False


@dataclass(frozen=True)
class Status:
    msg_seq: int
    t_sent_ns: int
    state: str
    detail: str
    authenticated: bool = False


@dataclass(frozen=True)
class Unknown:
    """A message type this receiver does not know; valid CRC/tag, to be ignored."""

    msg_seq: int
    type: int | str
    authenticated: bool = False


Message = Union[Hello, Frame, Heartbeat, Status, Unknown]


# --- helpers -----------------------------------------------------------------------------------

def config_digest(markers: object) -> str:
    """16 hex digits identifying the marker/limb configuration (any JSON-able description).

    The daemon passes its MarkersConfig as a dict; a receiver compares the HELLO's digest with
    the one it was set up for, so a bracelet swapped in the config cannot go unnoticed.
    """
    canonical = json.dumps(markers, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def tag(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()[:TAG_LEN]


def _u(value: float, limit: int) -> int:
    """Round and saturate into 0..limit (fields where saturation is stated in the spec)."""
    v = int(round(value))
    return 0 if v < 0 else limit if v > limit else v


def _str8(s: str) -> bytes:
    b = s.encode("utf-8")[:255]
    while True:  # never cut a UTF-8 sequence in half
        try:
            b.decode("utf-8")
            return bytes([len(b)]) + b
        except UnicodeDecodeError:
            b = b[:-1]


def state_code(state: str) -> int:
    return STATES.get(state, STATE_OTHER)


# --- encoder -----------------------------------------------------------------------------------

def _latencies_us(record: FrameRecord, t_sent_ns: int) -> tuple[int, int | None]:
    """capture -> send and capture -> pose ready, in µs (the latter None when unknown)."""
    send = _u((t_sent_ns - record.t_capture_ns) / 1000, U32_MAX)
    if not record.t_processed_ns:
        return send, None
    return send, _u((record.t_processed_ns - record.t_capture_ns) / 1000, U32_MAX)


def longest_messages(limbs: dict[str, Sequence[int]], singles: dict[str, int], key: bool = False,
                     daemon: str = "movitd 0.0.0") -> dict[str, int]:
    """The longest FRAME (JSON and binary) and HELLO (binary) a configuration can send, in bytes.

    `limbs`: name -> the bracelet's face ids; `singles`: name -> id. The FRAME has every object
    valid with every field at its widest within the ranges docs/protocol.md §3 states (positions
    within the binary's ±3276.7 mm, sigma < 1000 mm, speed < 10000 mm/s, every face of a bracelet
    used), every counter at 10 digits and a 19-digit timestamp. Binary sizes are exact."""
    from .records import ObjectState, ReferenceState

    def widest(ids: Sequence[int]) -> ObjectState:
        return ObjectState(True, (-3276.7, -3276.7, -3276.7), tuple(ids), 12.34, sigma_mm=999.9,
                           speed_mm_s=9999.0, too_fast=False)

    record = FrameRecord(
        seq=U32_MAX, t_capture_ns=10**18, exposure_us=99999, gain=16.125,
        reference=ReferenceState(True, 12.34, held=False, age_ms=65534.0),
        limbs={name: widest(ids) for name, ids in limbs.items()},
        singles={name: widest((i,)) for name, i in singles.items()}, t_processed_ns=10**18 + U32_MAX * 1000)
    enc = Encoder(tuple(limbs), tuple(singles), b"k" * 16 if key else None)
    t_sent = 10**18 + U32_MAX * 1000
    hello = Hello(U32_MAX, U32_MAX, t_sent, "0" * 16, 655.35, daemon, tuple(limbs), tuple(singles))
    return {"frame_json": len(enc.frame_json(record, U32_MAX, t_sent)),
            "frame_binary": len(enc.frame_binary(record, U32_MAX, t_sent)),
            "hello_binary": len(enc.hello_binary(hello))}


class Encoder:
    """Builds the bytes of each message in one encoding, optionally tagged with an HMAC.

    Stateless apart from the key and the object order; the caller owns msg_seq so that one
    message encoded in both formats carries the same number.
    """

    def __init__(self, limbs: Sequence[str], singles: Sequence[str] = (), key: bytes | None = None):
        self.limbs = tuple(limbs)
        self.singles = tuple(singles)
        self.key = key
        if len(self.limbs) + len(self.singles) > 255:
            raise ValueError("at most 255 limbs and singles fit a binary FRAME")

    # binary

    def _pack(self, mtype: int, msg_seq: int, body: bytes) -> bytes:
        flags = FLAG_TAG if self.key else 0
        head = HEADER.pack(MAGIC, MAJOR, MINOR, mtype, flags, len(body), msg_seq & U32_MAX)
        msg = head + body
        if self.key:
            msg += tag(self.key, msg)
        return msg + CRC.pack(binascii.crc32(msg))

    def frame_binary(self, record: FrameRecord, msg_seq: int, t_sent_ns: int) -> bytes:
        ref = record.reference
        send_us, proc_us = _latencies_us(record, t_sent_ns)
        parts = [FRAME_FIXED.pack(
            record.seq & U32_MAX, record.t_capture_ns, send_us, proc_us or 0,
            _u(record.exposure_us, U32_MAX), _u(record.gain * GAIN_SCALE, U16_MAX),
            OBJ_VALID if ref.valid else 0,
            _u(ref.reproj_px * REPROJ_SCALE, NO_REPROJ - 1) if ref.reproj_px is not None else NO_REPROJ,
            len(self.limbs) + len(self.singles))]
        objects = [table.get(name) for names, table in ((self.limbs, record.limbs), (self.singles, record.singles))
                   for name in names]
        parts += [_pack_object(o) for o in objects]
        parts.append(_REF_EXT_HEAD + _pack_ref_ext(ref) + _OBJ_EXT_HEAD)
        parts += [_pack_object_ext(o) for o in objects]
        return self._pack(FRAME, msg_seq, b"".join(parts))

    def hello_binary(self, h: Hello) -> bytes:
        body = HELLO_FIXED.pack(h.session & U32_MAX, h.t_sent_ns, bytes.fromhex(h.digest),
                                _u(h.fps * 100, U16_MAX), 1) + _str8(h.daemon)
        body += bytes([len(h.limbs)]) + b"".join(_str8(n) for n in h.limbs)
        body += bytes([len(h.singles)]) + b"".join(_str8(n) for n in h.singles)
        return self._pack(HELLO, h.msg_seq, body)

    def heartbeat_binary(self, hb: Heartbeat) -> bytes:
        return self._pack(HEARTBEAT, hb.msg_seq,
                          HEARTBEAT_BODY.pack(hb.t_sent_ns, state_code(hb.state), hb.frames & U32_MAX))

    def status_binary(self, st: Status) -> bytes:
        body = STATUS_FIXED.pack(st.t_sent_ns, state_code(st.state)) + _str8(st.state) + _str8(st.detail)
        return self._pack(STATUS, st.msg_seq, body)

    # JSON

    def _line(self, d: dict) -> bytes:
        text = json.dumps(d, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()
        if self.key:
            text = text[:-1] + b',"hmac":"' + tag(self.key, text).hex().encode() + b'"}'
        return text + b"\n"

    def frame_json(self, record: FrameRecord, msg_seq: int, t_sent_ns: int) -> bytes:
        d = record.to_dict()
        d["msg_seq"] = msg_seq
        send_us, proc_us = _latencies_us(record, t_sent_ns)
        d["latency_us"] = send_us
        if proc_us is not None:
            d["proc_us"] = proc_us
        return self._line(d)

    def hello_json(self, h: Hello) -> bytes:
        return self._line({
            "class": "HELLO", "v": MAJOR, "msg_seq": h.msg_seq, "proto_major": MAJOR, "proto_minor": MINOR,
            "daemon": h.daemon, "session": h.session, "t_sent_ns": h.t_sent_ns, "clock": CLOCK,
            "digest": h.digest, "fps": round(h.fps, 2), "limbs": list(h.limbs), "singles": list(h.singles)})

    def heartbeat_json(self, hb: Heartbeat) -> bytes:
        return self._line({"class": "HEARTBEAT", "v": MAJOR, "msg_seq": hb.msg_seq,
                           "t_sent_ns": hb.t_sent_ns, "state": hb.state, "frames": hb.frames})

    def status_json(self, st: Status) -> bytes:
        return self._line({"class": "STATUS", "v": MAJOR, "msg_seq": st.msg_seq,
                           "t_sent_ns": st.t_sent_ns, "state": st.state, "detail": st.detail})

    def encode(self, message: Hello | Heartbeat | Status, fmt: str) -> bytes:
        """A non-FRAME message in `fmt` ("json" or "binary")."""
        kind = type(message).__name__.lower()
        return getattr(self, f"{kind}_{fmt}")(message)


def _clamp_pos(v: float) -> tuple[int, bool]:
    q = int(round(v * POS_SCALE))
    if q > I16_MAX:
        return I16_MAX, True
    if q < -I16_MAX:
        return -I16_MAX, True
    return q, False


def _tracked(o) -> bool:
    return o is not None and o.valid and o.pos_mm is not None


def _pack_object(o) -> bytes:
    if not _tracked(o):
        return _UNTRACKED
    (x, cx), (y, cy), (z, cz) = (_clamp_pos(c) for c in o.pos_mm)
    status = OBJ_VALID | (OBJ_CLAMPED if cx or cy or cz else 0) | (min(len(o.faces), 15) << OBJ_FACES_SHIFT)
    reproj = _u(o.reproj_px * REPROJ_SCALE, NO_REPROJ - 1) if o.reproj_px is not None else NO_REPROJ
    return OBJECT.pack(status, x, y, z, reproj)


def _u16_or_none(value: float | None, scale: float) -> int:
    """A 1.1 quantity in its u16 steps, saturating at 0xFFFE; 0xFFFF when unknown (None, NaN, ±inf)."""
    if value is None or not math.isfinite(value):
        return NO_U16
    return _u(value * scale, NO_U16 - 1)


def _pack_object_ext(o) -> bytes:
    if not _tracked(o):
        return _UNTRACKED_EXT
    return OBJ_EXT.pack(EXT_TOO_FAST if o.too_fast else 0, _u16_or_none(o.sigma_mm, SIGMA_SCALE),
                        _u16_or_none(o.speed_mm_s, 1.0))


def _pack_ref_ext(ref) -> bytes:
    if not ref.valid:
        return REF_EXT.pack(0, NO_U16)
    return REF_EXT.pack(EXT_HELD if ref.held else 0, _u16_or_none(ref.age_ms, 1.0))


_UNTRACKED = OBJECT.pack(0, NO_POS, NO_POS, NO_POS, NO_REPROJ)
_UNTRACKED_EXT = OBJ_EXT.pack(0, NO_U16, NO_U16)
_REF_EXT_HEAD = bytes([REF_EXT.size])
_OBJ_EXT_HEAD = bytes([OBJ_EXT.size])


# --- decoders ----------------------------------------------------------------------------------

def decode(data: bytes, key: bytes | None = None, names: Sequence[str] | None = None) -> Message:
    """One message in either encoding (JSON starts with '{', binary with the magic 'MV').

    With a key, untagged and wrongly tagged messages are rejected. `names` (from a HELLO) names
    the objects of binary FRAMEs. Raises ProtocolError for anything that must be dropped.
    """
    if data[:1] == b"{":
        return decode_json(data, key)
    return decode_binary(data, key, names)


def decode_binary(data: bytes, key: bytes | None = None, names: Sequence[str] | None = None) -> Message:
    data = bytes(data)
    if len(data) < HEADER.size + CRC_LEN:
        raise ProtocolError(f"truncated: {len(data)} bytes")
    magic, major, minor, mtype, flags, length, msg_seq = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("bad magic")
    tagged = bool(flags & FLAG_TAG)
    expected = HEADER.size + length + (TAG_LEN if tagged else 0) + CRC_LEN
    if len(data) != expected:
        raise ProtocolError(f"length mismatch: {len(data)} bytes, header says {expected}")
    (crc,) = CRC.unpack_from(data, len(data) - CRC_LEN)
    if binascii.crc32(data[:-CRC_LEN]) != crc:
        raise ProtocolError("CRC mismatch")
    if major != MAJOR:
        raise ProtocolError(f"protocol major {major}, this receiver speaks {MAJOR}")
    end = HEADER.size + length
    if key is not None:
        if not tagged:
            raise ProtocolError("untagged message while a key is configured")
        if not hmac.compare_digest(data[end:end + TAG_LEN], tag(key, data[:end])):
            raise ProtocolError("HMAC mismatch")
    body = data[HEADER.size:end]
    auth = key is not None
    try:
        if mtype == FRAME:
            return _frame_binary(body, msg_seq, names, auth)
        if mtype == HELLO:
            return _hello_binary(body, msg_seq, major, minor, auth)
        if mtype == HEARTBEAT:
            t, code, frames = HEARTBEAT_BODY.unpack_from(body)
            return Heartbeat(msg_seq, t, STATE_NAMES.get(code, "other"), frames, auth)
        if mtype == STATUS:
            t, code = STATUS_FIXED.unpack_from(body)
            name, off = _read_str8(body, STATUS_FIXED.size)
            detail, _ = _read_str8(body, off)
            return Status(msg_seq, t, name, detail, auth)
    except (struct.error, IndexError, UnicodeDecodeError) as e:
        raise ProtocolError(f"malformed {CLASS_NAMES.get(mtype)} body: {e}") from None
    return Unknown(msg_seq, mtype, auth)


def _read_str8(body: bytes, off: int) -> tuple[str, int]:
    n = body[off]
    if off + 1 + n > len(body):
        raise ProtocolError("string runs past the end of the body")
    return body[off + 1:off + 1 + n].decode("utf-8"), off + 1 + n


def _unq_reproj(v: int) -> float | None:
    return None if v == NO_REPROJ else v / REPROJ_SCALE


def _unq_u16(v: int, scale: float = 1.0) -> float | None:
    return None if v == NO_U16 else v / scale


def _frame_extensions(body: bytes, off: int, n: int) -> tuple[tuple[int, int], list[tuple[int, int, int]] | None]:
    """The 1.1 fields after the objects: (ref flags, age), [(flags, sigma, speed)] — or none from a 1.0 sender."""
    if off == len(body):
        return (0, NO_U16), None
    ref_size = body[off]
    if ref_size < REF_EXT.size:
        raise ProtocolError(f"FRAME reference extension of {ref_size} bytes, 1.1 needs {REF_EXT.size}")
    ref_ext = REF_EXT.unpack_from(body, off + 1)
    off += 1 + ref_size
    obj_size = body[off]
    off += 1
    if obj_size < OBJ_EXT.size or off + n * obj_size > len(body):
        raise ProtocolError(f"FRAME object extensions of {obj_size} bytes do not fit the body")
    return ref_ext, [OBJ_EXT.unpack_from(body, off + i * obj_size) for i in range(n)]


def _frame_binary(body: bytes, msg_seq: int, names: Sequence[str] | None, auth: bool) -> Frame:
    seq, t_cap, send_us, proc_us, exposure, gain_c, ref_status, ref_reproj, n = FRAME_FIXED.unpack_from(body)
    end = FRAME_FIXED.size + n * OBJECT.size
    if len(body) < end:
        raise ProtocolError(f"FRAME body too short for {n} objects")
    (ref_flags, age), exts = _frame_extensions(body, end, n)
    objects = []
    for i in range(n):
        status, x, y, z, reproj = OBJECT.unpack_from(body, FRAME_FIXED.size + i * OBJECT.size)
        valid = bool(status & OBJ_VALID)
        if not valid:
            objects.append(Tracked(False, None, status >> OBJ_FACES_SHIFT, None, bool(status & OBJ_CLAMPED)))
            continue
        flags, sigma, speed = exts[i] if exts is not None else (0, NO_U16, NO_U16)
        objects.append(Tracked(
            True, (x / POS_SCALE, y / POS_SCALE, z / POS_SCALE), status >> OBJ_FACES_SHIFT, _unq_reproj(reproj),
            bool(status & OBJ_CLAMPED), _unq_u16(sigma, SIGMA_SCALE), _unq_u16(speed), bool(flags & EXT_TOO_FAST)))
    ref_valid = bool(ref_status & OBJ_VALID)
    reference = Tracked(ref_valid, None, 0, _unq_reproj(ref_reproj), held=ref_valid and bool(ref_flags & EXT_HELD),
                        age_ms=_unq_u16(age) if ref_valid else None)
    known = tuple(names) if names is not None and len(names) == n else None
    return Frame(msg_seq, seq, t_cap, send_us, proc_us, exposure, gain_c / GAIN_SCALE, reference,
                 tuple(objects), known, auth)


def _hello_binary(body: bytes, msg_seq: int, major: int, minor: int, auth: bool) -> Hello:
    session, t, digest, fps_c, clock = HELLO_FIXED.unpack_from(body)
    daemon, off = _read_str8(body, HELLO_FIXED.size)
    lists = []
    for _ in range(2):
        count = body[off]
        off += 1
        items = []
        for _ in range(count):
            s, off = _read_str8(body, off)
            items.append(s)
        lists.append(tuple(items))
    return Hello(msg_seq, session, t, digest.hex(), fps_c / 100, daemon, lists[0], lists[1], major, minor,
                 CLOCK if clock == 1 else f"clock {clock}", auth)


def decode_json(data: bytes, key: bytes | None = None) -> Message:
    data = bytes(data).rstrip(b"\r\n")
    if key is not None:
        marker = data.rfind(b',"hmac":"')
        if marker < 0:
            raise ProtocolError("untagged message while a key is configured")
        hexpart = data[marker + 9:]
        if (len(hexpart) != TAG_LEN * 2 + 2 or not hexpart.endswith(b'"}')
                or hexpart[:-2].strip(b"0123456789abcdef")):
            raise ProtocolError("malformed hmac field (32 lowercase hex digits)")
        sent = bytes.fromhex(hexpart[:-2].decode("ascii"))
        if not hmac.compare_digest(sent, tag(key, data[:marker] + b"}")):
            raise ProtocolError("HMAC mismatch")
    try:
        d = json.loads(data, parse_constant=_not_json_constant, parse_float=_finite_float)
    except (ValueError, RecursionError) as e:
        raise ProtocolError(f"not JSON: {e}") from None
    if not isinstance(d, dict):
        raise ProtocolError("not a JSON object")
    auth = key is not None
    try:
        if d.get("v") != MAJOR:
            raise ProtocolError(f"protocol major {d.get('v')!r}, this receiver speaks {MAJOR}")
        cls = d["class"]
        msg_seq = _int(d["msg_seq"], 32)
        if cls == "FRAME":
            return _frame_json(d, msg_seq, auth)
        if cls == "HELLO":
            return Hello(msg_seq, _int(d["session"], 32), _int(d["t_sent_ns"]), str(d["digest"]), _float(d["fps"]),
                         str(d["daemon"]), _names(d["limbs"]), _names(d.get("singles", [])),
                         _int(d["proto_major"], 8), _int(d["proto_minor"], 8), str(d.get("clock", CLOCK)), auth)
        if cls == "HEARTBEAT":
            return Heartbeat(msg_seq, _int(d["t_sent_ns"]), str(d["state"]), _int(d["frames"], 32), auth)
        if cls == "STATUS":
            return Status(msg_seq, _int(d["t_sent_ns"]), str(d["state"]), str(d["detail"]), auth)
        return Unknown(msg_seq, str(cls), auth)
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
        if isinstance(e, ProtocolError):
            raise
        raise ProtocolError(f"malformed {d.get('class')!r} message: {e!r}") from None


def _not_json_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"{text[:20]} is out of range")
    return v


def _int(v, bits: int = 64) -> int:
    """Every integer of the protocol is unsigned: u64 times, u32 counters and numbers (the binary's widths)."""
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"expected an integer, got {v!r}")
    if not 0 <= v < 1 << bits:
        raise ValueError(f"{v} is not a u{bits}")
    return v


def _names(v) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
        raise TypeError(f"expected a list of names, got {v!r}")
    return tuple(v)


def _tracked_json(o: dict) -> Tracked:
    valid = o["valid"]
    if not isinstance(valid, bool):
        raise TypeError(f"valid must be true/false, got {valid!r}")
    pos = o.get("pos_mm")
    if pos is not None:
        if not isinstance(pos, list) or len(pos) != 3:
            raise TypeError(f"pos_mm must be [x, y, z], got {pos!r}")
        pos = tuple(_float(c) for c in pos)
    faces = o.get("faces", [])
    if not isinstance(faces, list):
        raise TypeError(f"faces must be a list, got {faces!r}")
    if not valid:
        return Tracked(False)
    return Tracked(True, pos, len(faces), _number(o.get("reproj_px")), False, _number(o.get("sigma_mm")),
                   _number(o.get("speed_mm_s")), _bool(o.get("too_fast", False)), _bool(o.get("held", False)),
                   _number(o.get("age_ms")))


def _number(v) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"expected a number, got {v!r}")
    return float(v)  # an integer too large for a float raises OverflowError: malformed


def _float(v) -> float:
    """A number that must be there: not a string that float() would read ("nan"), not null."""
    if v is None:
        raise TypeError("expected a number, got null")
    return _number(v)


def _bool(v) -> bool:
    if not isinstance(v, bool):
        raise TypeError(f"expected true/false, got {v!r}")
    return v


def _frame_json(d: dict, msg_seq: int, auth: bool) -> Frame:
    limbs, singles = d["limbs"], d.get("singles", {})
    if not isinstance(limbs, dict) or not isinstance(singles, dict):
        raise TypeError("limbs and singles must be objects")
    names = tuple(limbs) + tuple(singles)
    objects = tuple(_tracked_json(o) for o in list(limbs.values()) + list(singles.values()))
    t_cap = _int(d["t_capture_ns"])
    return Frame(msg_seq, _int(d["seq"], 32), t_cap, _int(d["latency_us"], 32), _int(d.get("proc_us", 0), 32),
                 _int(d["exposure_us"], 32), _float(d["gain"]), _tracked_json(d["reference"]), objects, names, auth)


# --- COBS framing (serial) ---------------------------------------------------------------------

def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: no 0x00 in the output, ≤ 1 byte overhead per 254."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError("COBS: zero byte inside a frame")
        end = i + code
        if end > n:
            raise ProtocolError("COBS: block runs past the end of the frame")
        chunk = data[i + 1:end]
        if 0 in chunk:
            raise ProtocolError("COBS: zero byte inside a frame")
        out += chunk
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)


def serial_frame(message: bytes) -> bytes:
    """A binary message as it goes on the wire: COBS-encoded, 0x00-terminated."""
    return cobs_encode(message) + b"\x00"


class Deframer:
    """Splits a serial byte stream into messages at 0x00; starting mid-frame costs one frame."""

    def __init__(self, max_frame: int = MAX_BINARY + MAX_BINARY // 254 + 2):
        self._buf = bytearray()
        self.max_frame = max_frame
        self.overruns = 0  # frames longer than max_frame (garbage or a lost delimiter)

    def feed(self, data: bytes) -> list[bytes]:
        """Complete frames (still COBS-encoded) found so far."""
        self._buf += data
        if b"\x00" not in data:
            if len(self._buf) > self.max_frame:
                self._buf.clear()
                self.overruns += 1
            return []
        *frames, rest = self._buf.split(b"\x00")
        self._buf = bytearray(rest)
        out = []
        for f in frames:
            if len(f) > self.max_frame:
                self.overruns += 1
            elif f:
                out.append(bytes(f))
        return out


def iter_hex_vectors(text: str) -> Iterable[tuple[str, bytes]]:
    """`name: hex` lines of tests/golden/*.hex (comments with #)."""
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, hexdata = line.partition(":")
            yield name.strip(), bytes.fromhex(hexdata.strip())


# --- keys --------------------------------------------------------------------------------------

class KeyFileError(ValueError):
    """The HMAC key file is missing, unreadable, too short or readable by others."""


MIN_KEY_LEN = 16


def load_key(path, private: bool = True) -> bytes:
    """The shared HMAC key: the file's bytes with surrounding whitespace removed (≥ 16 bytes).

    With `private`, refuse a file that group or others may access: a key anyone on the Pi can
    read authenticates nothing.
    """
    import os
    import stat

    try:
        st = os.stat(path)
        if private and st.st_mode & 0o077:
            raise KeyFileError(f"key file {path}: mode {stat.filemode(st.st_mode)} lets group/others access it; "
                               f"run: chmod 600 {path}")
        with open(path, "rb") as f:
            key = f.read().strip()
    except FileNotFoundError:
        raise KeyFileError(f"key file {path}: missing") from None
    except OSError as e:
        raise KeyFileError(f"key file {path}: cannot read: {e.strerror}") from None
    if len(key) < MIN_KEY_LEN:
        raise KeyFileError(f"key file {path}: key is {len(key)} bytes, need at least {MIN_KEY_LEN} "
                           "(e.g. head -c 32 /dev/urandom | xxd -p -c 64 > FILE)")
    return key
