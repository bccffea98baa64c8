"""`movitd listen`: the receiving side, as the gesture computer sees the stream."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from typing import Iterator

from ..client import Received, Receiver, serial_messages, udp_messages
from ..protocol import Frame, Heartbeat, Hello, Status, Tracked, load_key
from .args import port, positive_float, positive_int


def configure(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--udp", type=port, metavar="PORT", help="listen on this UDP port")
    src.add_argument("--serial", metavar="DEV", help="read this serial device")
    parser.add_argument("--group", metavar="ADDR", help="UDP: join this multicast group")
    parser.add_argument("--interface", metavar="IP", default="0.0.0.0", help="UDP multicast: local interface IP")
    parser.add_argument("--baud", type=positive_int, default=115200, help="serial: baud rate (default 115200)")
    parser.add_argument("--key-file", metavar="F", help="shared HMAC key; untagged or forged messages are dropped")
    parser.add_argument("--json", action="store_true",
                        help="print each message as one JSON line, spelled as the wire's JSON (limbs, singles)")
    parser.add_argument("--quiet", action="store_true", help="only the summary line")
    parser.add_argument("--same-clock", action="store_true",
                        help="sender runs on this machine: also report capture->receive latency")
    parser.add_argument("--count", type=positive_int, metavar="N", help="exit after N frames")
    parser.add_argument("--timeout", type=positive_float, metavar="S", help="exit after S seconds without a message")


def main(args: argparse.Namespace) -> int:
    key = None
    if args.key_file:
        try:
            key = load_key(args.key_file, private=False)
        except ValueError as e:
            print(f"movitd listen: {e}", file=sys.stderr)
            return 2
    rx = Receiver(key=key, same_clock=args.same_clock)
    try:
        if args.udp is not None:
            source = udp_messages(args.udp, args.group, args.interface, receiver=rx, timeout_s=args.timeout)
        else:
            source = serial_messages(args.serial, args.baud, receiver=rx, timeout_s=args.timeout)
        return _listen(source, rx, args)
    except (FileNotFoundError, PermissionError) as e:  # a device or path to fix, not to wait for
        print(f"movitd listen: {e.strerror or e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"movitd listen: {e.strerror or e}", file=sys.stderr)
        return 1
    finally:
        print("summary " + json.dumps(rx.summary()), file=sys.stderr)


def _listen(source: Iterator[Received], rx: Receiver, args) -> int:
    out = sys.stdout
    last_line: float | None = None  # the live line's clock starts with the first message
    frames_at_line = 0
    for got in source:
        m = got.message
        if last_line is None:
            last_line, frames_at_line = time.monotonic(), rx.frames - isinstance(m, Frame)
        if not args.quiet:
            out.write((json.dumps(_as_json(got, rx)) if args.json else _as_text(got)) + "\n")
            out.flush()
        now = time.monotonic()
        if now - last_line >= 1.0:
            rate = (rx.frames - frames_at_line) / (now - last_line)
            print(_live_line(rx, rate), file=sys.stderr, flush=True)
            last_line, frames_at_line = now, rx.frames
        if args.count is not None and isinstance(m, Frame) and rx.frames >= args.count:
            break
    return 0


def _live_line(rx: Receiver, rate: float) -> str:
    s = rx.seq
    recent = rx.send_latency_us.recent
    lat = f"capture->send {sum(recent) / len(recent) / 1000:.1f} ms" if recent else "capture->send -"
    if rx.same_clock and rx.recv_latency_us.recent:
        r = rx.recv_latency_us.recent
        lat += f", capture->receive {sum(r) / len(r) / 1000:.1f} ms"
    rejected = sum(rx.rejected.values())
    return (f"{rate:5.1f} frames/s  loss {100 * s.loss_fraction:.2f}% ({s.lost} lost, {s.reordered} reordered, "
            f"{s.duplicates} dup)  dropped by the daemon {rx.frame_gaps}  {lat}  rejected {rejected}  "
            f"state {rx.state or '-'}")


def _as_json(got: Received, rx: Receiver) -> dict:
    """The message as the wire's JSON spells it (docs/protocol.md §3), plus what the receiver adds
    (`t_recv_ns`, `late`, `rx_session`); a FRAME's objects under `limbs` and `singles` by name. A
    binary FRAME carries how many faces a pose used, not their ids: `n_faces` in place of `faces`."""
    m = got.message
    extra = {"t_recv_ns": got.t_recv_ns, "late": got.late,  # the session the receiver files it under:
             "rx_session": None if got.session is None else f"{got.session:08x}"}
    if not isinstance(m, Frame):
        d = {k: v for k, v in dataclasses.asdict(m).items() if k not in ("authenticated", "major", "minor")}
        if isinstance(m, Hello):
            d.update(proto_major=m.major, proto_minor=m.minor, session=m.session)
        return {"class": type(m).__name__.upper(), "v": 1, **d, **extra}
    n_limbs = len(rx.hello.limbs) if rx.hello is not None and m.names == rx.hello.names else len(m.objects)
    objects = list(m.by_name().items())
    d = {"class": "FRAME", "v": 1, "msg_seq": m.msg_seq, "seq": m.seq, "t_capture_ns": m.t_capture_ns,
         "exposure_us": m.exposure_us, "gain": m.gain, "reference": _tracked_json(m.reference, reference=True),
         "limbs": {name: _tracked_json(t) for name, t in objects[:n_limbs]}}
    if objects[n_limbs:]:
        d["singles"] = {name: _tracked_json(t) for name, t in objects[n_limbs:]}
    d["latency_us"] = m.send_latency_us
    if m.proc_latency_us:
        d["proc_us"] = m.proc_latency_us
    return {**d, **extra}


def _tracked_json(t: Tracked, reference: bool = False) -> dict:
    if not t.valid:
        return {"valid": False}
    if reference:
        d: dict = {"valid": True}
        if t.reproj_px is not None:
            d["reproj_px"] = t.reproj_px
        d["held"] = t.held
        if t.age_ms is not None:
            d["age_ms"] = t.age_ms
        return d
    d = {"valid": True, "pos_mm": list(t.pos_mm) if t.pos_mm is not None else None, "n_faces": t.n_faces}
    for key in ("reproj_px", "sigma_mm", "speed_mm_s"):
        if getattr(t, key) is not None:
            d[key] = getattr(t, key)
    if t.speed_mm_s is not None or t.too_fast:
        d["too_fast"] = t.too_fast
    if t.clamped:
        d["clamped"] = True
    return d


def _as_text(got: Received) -> str:
    m = got.message
    if isinstance(m, Frame):
        parts = [f"FRAME {m.seq} msg {m.msg_seq} {m.send_latency_us / 1000:.1f} ms"
                 + (" LATE" if got.late else "") + f" ref {_reference_text(m.reference)}"]
        parts += [f"{name} {_object_text(t)}" for name, t in m.by_name().items()]
        return " | ".join(parts)
    if isinstance(m, Hello):
        return (f"HELLO {m.daemon} proto {m.major}.{m.minor} session {m.session:08x} digest {m.digest} "
                f"fps {m.fps:g} limbs {','.join(m.limbs)} singles {','.join(m.singles) or '-'}")
    if isinstance(m, Status):
        return f"STATUS {m.state} {m.detail}"
    if isinstance(m, Heartbeat):
        return f"HEARTBEAT state {m.state} frames {m.frames}"
    return repr(m)


def _reference_text(ref: Tracked) -> str:
    if not ref.valid:
        return "--"
    if ref.held:
        return "held" + (f" {ref.age_ms:.0f} ms" if ref.age_ms is not None else "")
    return "ok"


def _object_text(t: Tracked) -> str:
    """`x y z` mm, then what 1.1 senders add: `±sigma`, speed, FAST when blurred by motion."""
    if not t.valid or t.pos_mm is None:
        return "--"
    text = " ".join(f"{c:.1f}" for c in t.pos_mm)
    if t.sigma_mm is not None:
        text += f" ±{t.sigma_mm:.1f}"
    if t.speed_mm_s is not None:
        text += f" {t.speed_mm_s:.0f} mm/s"
    return text + (" FAST" if t.too_fast else "")
