#!/usr/bin/env python3
"""Decoder fuzz: mutated messages of every class and encoding through movitd.client.Receiver.

    python3 bench/fuzz_client.py [--cases 100000] [--seed 1]

The golden vectors (tests/golden/, docs/protocol.md section 8) are the seeds: FRAME (tracked,
nothing tracked, reference held), HELLO, HEARTBEAT, STATUS, each as binary, as JSON and as a
serial COBS frame, each once without a key and once tagged with one (the receiver then holding the
key). Every case is one seed mutated at random: bits flipped, bytes set, inserted, deleted,
truncated, appended, a slice repeated, spliced with another message; binary ones half the time
with their CRC (and the header's length) made right again, so the body parsers are reached; JSON
ones half the time changed in their structure (a value of another type, huge, negative, NaN, a
key dropped or added) and written out again. A fresh Receiver takes each case.

What counts (per class and encoding):
  crash         anything but a return from Receiver.feed
  uncounted     a case neither accepted nor counted as rejected or unknown
  false accept  with the key: accepted, yet not the seed message itself
  out of range  accepted with a value the protocol cannot carry (msg_seq or seq outside u32, a
                time below 0, a position or number that is not finite)
Prints a table (markdown) and exits 1 on any of them. tests/test_fuzz_client.py runs a few
thousand cases of each.
"""

from __future__ import annotations

import argparse
import binascii
import collections
import copy
import json
import math
import random
import struct
import sys
from dataclasses import fields, is_dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from movitd.client import Receiver  # noqa: E402
from movitd.protocol import (CRC_LEN, FLAG_TAG, HEADER, TAG_LEN, Encoder, Frame, Heartbeat, Hello,  # noqa: E402
                             ProtocolError, Status, cobs_decode, cobs_encode, decode, iter_hex_vectors, tag)

GOLDEN = REPO / "tests" / "golden"
KEY = b"movitd-fuzz-key-not-secret-0123456789"
CLASSES = ("FRAME", "HELLO", "HEARTBEAT", "STATUS")
ENCODINGS = ("binary", "json", "serial")


def seeds() -> dict[tuple[str, str, bool], list[bytes]]:
    """(class, encoding, keyed) -> seed messages, from the golden vectors."""
    binary = [m for name, m in iter_hex_vectors((GOLDEN / "binary.hex").read_text()) if not name.endswith("_hmac")]
    lines = [line for line in (GOLDEN / "json.ndjson").read_bytes().splitlines() if line.strip()]
    lines = [line for line in lines if b'"hmac"' not in line]
    out: dict[tuple[str, str, bool], list[bytes]] = collections.defaultdict(list)
    for m in binary:
        cls = type(decode(m)).__name__.upper()
        for keyed in (False, True):
            b = tag_binary(m) if keyed else m
            out[(cls, "binary", keyed)].append(b)
            out[(cls, "serial", keyed)].append(cobs_encode(b))
    for line in lines:
        cls = json.loads(line)["class"]
        for keyed in (False, True):
            out[(cls, "json", keyed)].append(tag_json(line) if keyed else line)
    limbs = decode(binary[[type(decode(m)) for m in binary].index(Hello)]).limbs
    for m in binary:  # the golden JSON has no HEARTBEAT or STATUS line: the daemon's encoder writes them
        msg = decode(m)
        if isinstance(msg, (Heartbeat, Status)):
            for keyed in (False, True):
                line = Encoder(limbs, key=KEY if keyed else None).encode(msg, "json").rstrip(b"\n")
                out[(type(msg).__name__.upper(), "json", keyed)].append(line)
    return out


def tag_binary(m: bytes) -> bytes:
    """The same message as a sender holding KEY writes it."""
    head = bytearray(m[:-CRC_LEN])
    head[5] |= FLAG_TAG
    head += tag(KEY, bytes(head))
    return bytes(head) + struct.pack("<I", binascii.crc32(head))


def tag_json(line: bytes) -> bytes:
    return line[:-1] + b',"hmac":"' + tag(KEY, line).hex().encode() + b'"}'


def fix_crc(m: bytes, rng: random.Random) -> bytes:
    """The header's length and the CRC made right again, so the mutation reaches the body parser."""
    m = bytearray(m)
    if len(m) >= HEADER.size + CRC_LEN:
        if rng.random() < 0.5:
            tagged = m[5] & FLAG_TAG
            body = len(m) - HEADER.size - CRC_LEN - (TAG_LEN if tagged else 0)
            if 0 <= body < 65536:
                struct.pack_into("<H", m, 6, body)
        struct.pack_into("<I", m, len(m) - CRC_LEN, binascii.crc32(m[:-CRC_LEN]))
    return bytes(m)


def mutate_bytes(m: bytes, rng: random.Random, others: list[bytes]) -> bytes:
    m = bytearray(m)
    for _ in range(rng.choice((1, 1, 1, 2, 3, 8))):
        op = rng.randrange(9)
        i = rng.randrange(len(m)) if m else 0
        if op == 0 and m:
            m[i] ^= 1 << rng.randrange(8)
        elif op == 1 and m:
            m[i] = rng.randrange(256)
        elif op == 2:
            m[i:i] = bytes(rng.randrange(256) for _ in range(rng.choice((1, 2, 4, 16))))
        elif op == 3 and m:
            del m[i:i + rng.choice((1, 2, 4, 16))]
        elif op == 4:
            del m[rng.randrange(len(m) + 1):]
        elif op == 5:
            m += bytes(rng.randrange(256) for _ in range(rng.choice((1, 8, 64))))
        elif op == 6 and m:
            j = rng.randrange(i, len(m) + 1)
            m[j:j] = m[i:j][:64]
        elif op == 7:
            other = rng.choice(others)
            cut = rng.randrange(len(other) + 1)
            m = m[:i] + bytearray(other[cut:])
        elif op == 8 and m:
            m[i] = rng.choice((0x00, 0xFF, 0x7F, 0x80))
    return bytes(m)


WEIRD = [None, True, False, 0, -1, 1 << 31, 1 << 32, 1 << 63, 1 << 64, 1 << 70, 10 ** 400, -(1 << 40), 1e308, -1e308,
         1.5, "x", "", "nan", "1.5", [],
         {}, [1, 2], [1.0, 2.0, 3.0], [None, None, None], {"valid": True}, "NaN", float("nan"), float("inf"),
         [[[[[[[[[[1]]]]]]]]]], "\udcff", "é" * 300]


def weird(rng: random.Random):
    return copy.deepcopy(rng.choice(WEIRD))  # a fresh one: a later change must not alter the list


def mutate_json(line: bytes, rng: random.Random) -> bytes:
    """A structural change, written out again (json.dumps writes NaN and Infinity as Python does)."""
    d = json.loads(line)
    paths = list(walk(d))
    for _ in range(rng.choice((1, 1, 2, 3))):
        path = rng.choice(paths)
        parent, key = locate(d, path)
        op = rng.randrange(4)
        if op == 0 or not isinstance(parent, dict):
            parent[key] = weird(rng)
        elif op == 1:
            parent.pop(key, None)
        elif op == 2:
            parent[f"unknown_{rng.randrange(10)}"] = weird(rng)
        else:
            value = parent.get(key)
            parent[key] = -value if isinstance(value, (int, float)) and not isinstance(value, bool) else weird(rng)
        paths = list(walk(d))
        if not paths:
            break
    try:
        return json.dumps(d, separators=(",", ":"), ensure_ascii=rng.random() < 0.5).encode("utf-8", "surrogatepass")
    except (ValueError, UnicodeEncodeError):
        return line


def walk(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield path + (k,)
            yield from walk(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield path + (i,)
            yield from walk(v, path + (i,))


def locate(d, path):
    node = d
    for p in path[:-1]:
        node = node[p]
    return node, path[-1]


def out_of_range(msg) -> str | None:
    """A value an accepted message must not carry."""
    if not 0 <= msg.msg_seq < 1 << 32:
        return f"msg_seq {msg.msg_seq}"
    if isinstance(msg, Frame):
        if not 0 <= msg.seq < 1 << 32:
            return f"seq {msg.seq}"
        if msg.t_capture_ns < 0:
            return f"t_capture_ns {msg.t_capture_ns}"
    t = getattr(msg, "t_sent_ns", None)
    if t is not None and not isinstance(msg, Frame) and t < 0:
        return f"t_sent_ns {t}"
    for value in numbers(msg):
        if isinstance(value, float) and not math.isfinite(value):
            return f"a number {value}"
    return None


def numbers(obj):
    if is_dataclass(obj):
        for f in fields(obj):
            yield from numbers(getattr(obj, f.name))
    elif isinstance(obj, (tuple, list)):
        for v in obj:
            yield from numbers(v)
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield obj


def one_case(data: bytes, encoding: str, key: bytes | None) -> tuple[str, object]:
    """('accepted', message) / ('rejected', reason) / ('unknown', None) / ('uncounted', None)."""
    rx = Receiver(key=key)
    if encoding == "serial":
        try:
            data = cobs_decode(data)
        except ProtocolError:
            return "rejected", "cobs"  # serial_messages counts it as rx.rejected["cobs"]
    got = rx.feed(data)
    if got is not None:
        return "accepted", got.message
    if sum(rx.rejected.values()) == 1:
        return "rejected", next(iter(rx.rejected))
    if rx.unknown == 1:
        return "unknown", None
    return "uncounted", None


def run(cases: int, seed: int, report=print) -> dict:
    rng = random.Random(seed)
    table = {}
    all_seeds = seeds()
    everything = [m for ms in all_seeds.values() for m in ms]
    for (cls, encoding, keyed), bases in sorted(all_seeds.items()):
        key = KEY if keyed else None
        # a mutation that splices in a whole genuine message of this key and encoding is a replay, not a forgery
        genuine = [decode(cobs_decode(b) if encoding == "serial" else b, key) for (_, e, k), ms in all_seeds.items()
                   if e == encoding and k == keyed for b in ms]
        counts = collections.Counter()
        reasons = collections.Counter()
        examples: dict[str, str] = {}
        for _ in range(cases):
            base = rng.choice(bases)
            if encoding == "json" and rng.random() < 0.5:
                data = mutate_json(base, rng)
                if rng.random() < 0.3:
                    data = mutate_bytes(data, rng, everything)
            else:
                raw = cobs_decode(base) if encoding == "serial" else base
                data = mutate_bytes(raw, rng, everything)
                if encoding != "json" and rng.random() < 0.5:
                    data = fix_crc(data, rng)
                if encoding == "serial":
                    data = cobs_encode(data) if rng.random() < 0.7 else mutate_bytes(cobs_encode(data), rng, [b"\1"])
                    data = data.replace(b"\0", b"\1") if rng.random() < 0.5 else data
            try:
                outcome, detail = one_case(data, encoding, key)
            except Exception as e:  # a crash: the receiver raised
                outcome, detail = "crash", repr(e)
            counts[outcome] += 1
            if outcome == "rejected":
                reasons[detail] += 1
            elif outcome == "accepted":
                if key is not None and detail not in genuine:
                    outcome = "false accept"
                    counts[outcome] += 1
                bad = out_of_range(detail)
                if bad:
                    outcome = "out of range"
                    counts[outcome] += 1
                    detail = bad
            if outcome in ("crash", "uncounted", "false accept", "out of range") and outcome not in examples:
                examples[outcome] = f"{detail!r:.120} from {data[:80]!r}"
        table[(cls, encoding, keyed)] = {"counts": counts, "reasons": reasons, "examples": examples}
        report(f"{cls} {encoding} {'key' if keyed else 'no key'}: {dict(counts)} {dict(reasons.most_common(4))}"
               + (f" EXAMPLES {examples}" if examples else ""))
    return table


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=100_000, help="per class, encoding and key")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    table = run(args.cases, args.seed, report=lambda s: print(s, file=sys.stderr, flush=True))
    print(f"{args.cases} mutated messages per class, encoding and key (seed {args.seed})\n")
    print("| class | encoding | key | accepted | rejected | unknown type | crash | uncounted | false accept "
          "| out of range | rejections by reason |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    bad = 0
    for (cls, encoding, keyed), r in table.items():
        c = r["counts"]
        bad += c["crash"] + c["uncounted"] + c["false accept"] + c["out of range"]
        reasons = ", ".join(f"{k} {v}" for k, v in r["reasons"].most_common())
        print(f"| {cls} | {encoding} | {'yes' if keyed else 'no'} | {c['accepted']} | {c['rejected']} | {c['unknown']} "
              f"| {c['crash']} | {c['uncounted']} | {c['false accept']} | {c['out of range']} | {reasons} |")
    for (cls, encoding, keyed), r in table.items():
        for kind, example in r["examples"].items():
            print(f"- {cls} {encoding} {'key' if keyed else 'no key'} {kind}: {example}")
    print(f"\n{'clean' if not bad else f'{bad} bad cases'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
