"""The serial sink over a real pty pair made by socat: byte-exact frames, resync, reconnect, slow reader."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import serial

from movitd.client import Receiver, serial_messages
from movitd.protocol import Deframer, Frame, Hello, ProtocolError, Status, cobs_decode, decode
from movitd.stream import Streamer

from streaming_helpers import LIMBS, FakeClock, Recording, make_config, record, wait_for

pytestmark = pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed (apt install socat)")


class PtyPair:
    """`socat pty,link=A pty,link=B`: what the daemon writes to A comes out of B, like a null-modem cable."""

    def __init__(self, folder: Path):
        self.a, self.b = str(folder / "daemon-side"), str(folder / "robot-side")
        self.proc: subprocess.Popen | None = None

    def start(self) -> "PtyPair":
        self.proc = subprocess.Popen(
            ["socat", "-d", "-d", f"pty,raw,echo=0,link={self.a}", f"pty,raw,echo=0,link={self.b}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 5
        while not (os.path.exists(self.a) and os.path.exists(self.b)):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                err = self.proc.stderr.read().decode() if self.proc.poll() is not None else ""
                raise RuntimeError(f"socat did not create the pty pair: {err}")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(5)
        self.proc = None
        deadline = time.monotonic() + 2
        while os.path.lexists(self.a) and time.monotonic() < deadline:  # socat unlinks them on exit
            time.sleep(0.01)



@pytest.fixture
def pty(tmp_path):
    pair = PtyPair(tmp_path).start()
    yield pair
    pair.stop()


class Reader(threading.Thread):
    """The robot side: reads raw bytes from B into a buffer until stopped."""

    def __init__(self, device: str, paused: bool = False):
        super().__init__(daemon=True)
        self.port = serial.Serial(device, 115200, timeout=0.05)
        self.data = bytearray()
        self.go = threading.Event()
        self.halt = threading.Event()
        if not paused:
            self.go.set()
        self.start()

    def run(self) -> None:
        self.go.wait()
        while not self.halt.is_set():
            try:
                self.data += self.port.read(65536)
            except serial.SerialException:  # the other end went away (socat stopped)
                return

    def messages(self) -> int:
        """Complete COBS frames read so far (empty ones, a resync delimiter, not counted)."""
        return sum(1 for f in bytes(self.data).split(b"\x00")[:-1] if f)

    def wait_messages(self, n: int, timeout_s: float = 20.0) -> None:
        """Until n messages have come through: a loaded machine may be slow, never wrong."""
        self.go.set()
        assert wait_for(lambda: self.messages() >= n, timeout_s), f"{self.messages()} of {n} messages arrived"

    def stop(self) -> bytes:
        self.go.set()
        self.halt.set()
        self.join(2)
        self.port.close()
        return bytes(self.data)


def serial_streamer(port: str, queue: int = 8, recording: Recording | None = None,
                    write_timeout_s: float | None = None) -> Streamer:
    from movitd.sinks.serial import SerialSink

    cfg = make_config(f"[{{type: serial, port: {port}, baud: 115200, queue: {queue}}}]")
    sink = SerialSink(cfg.outputs[0], write_timeout_s=write_timeout_s)
    assert sink.wait_open(10), sink.stats()
    return Streamer(cfg, sinks=[sink] + ([recording] if recording else []))


def split(wire: bytes) -> list[bytes | None]:
    """COBS-decoded messages on the wire, None for a frame that does not decode."""
    out = []
    for f in Deframer().feed(wire):
        try:
            out.append(cobs_decode(f))
        except ProtocolError:
            out.append(None)
    return out


def test_frames_arrive_byte_exact_through_the_pty_pair(pty):
    reader = Reader(pty.b)
    rec = Recording()
    streamer = serial_streamer(pty.a, queue=256, recording=rec)
    streamer.start()
    for i in range(100):
        streamer.frame(record(i))
    reader.wait_messages(102)
    stats = streamer.stats()["sinks"]
    streamer.close()
    wire = reader.stop()
    assert wire[:1] == b"\x00"  # every serial session starts with one delimiter (docs/protocol.md §5)
    got = split(wire)
    assert got == rec.messages[:len(got)] and len(got) >= 102  # HELLO, STATUS starting, 100 FRAMEs (, stopped)
    assert stats[streamer.sinks[0].description]["dropped_queue"] == 0
    assert isinstance(decode(got[0]), Hello)
    assert [decode(m, names=LIMBS).seq for m in got[2:102]] == list(range(100))


def test_receiver_attached_mid_frame_resyncs_on_the_next_delimiter(pty):
    reader = Reader(pty.b)
    # the tail of a frame already on the line when the receiver starts listening
    rec = Recording()
    probe = serial_streamer(pty.a, recording=rec)
    probe.start()  # a serial line carries no FRAME before its session's HELLO
    probe.frame(record(999))
    reader.wait_messages(3)
    probe.close()
    reader.stop()
    frame = bytes(reader.data).split(b"\x00")[3]  # delimiter, HELLO, STATUS starting, then that FRAME
    tail = frame[36:] + b"\x00"  # from the middle of that frame's COBS bytes
    assert len(frame) > 60

    reader = Reader(pty.b)
    with serial.Serial(pty.a, 115200) as raw:
        raw.write(tail)  # the receiver sees 40-odd bytes of a frame it never saw start
    streamer = serial_streamer(pty.a, queue=64)
    streamer.start()
    for i in range(20):
        streamer.frame(record(i))
    reader.wait_messages(1 + 22)  # the partial frame, HELLO, STATUS starting, 20 FRAMEs
    streamer.close()
    wire = reader.stop()
    rx = Receiver()
    messages = [rx.feed(m) if m is not None else None for m in split(wire)]
    assert messages[0] is None  # the partial frame is rejected (CRC), nothing else is lost
    assert sum(rx.rejected.values()) == 1
    frames = [m.message for m in messages[1:] if m is not None and isinstance(m.message, Frame)]
    assert [f.seq for f in frames] == list(range(20)) and frames[0].names == LIMBS


def test_client_reads_the_pty_with_serial_messages(pty):
    clock = FakeClock()
    from movitd.sinks.serial import SerialSink

    cfg = make_config(f"[{{type: serial, port: {pty.a}, baud: 115200, queue: 64}}]")
    sink = SerialSink(cfg.outputs[0])
    assert sink.wait_open(10), sink.stats()
    streamer = Streamer(cfg, sinks=[sink], clock=clock)
    rx = Receiver()
    received = []

    def listen():
        for got in serial_messages(pty.b, receiver=rx, timeout_s=2.0, reopen=False):
            received.append(got.message)

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    streamer.start()
    def hello_heard() -> bool:
        # opening a port flushes what was waiting in it: repeat the HELLO until the listener has one
        clock.advance(5.0)
        streamer.tick()
        time.sleep(0.05)
        return rx.hello is not None

    assert wait_for(hello_heard)
    for i in range(30):
        streamer.frame(record(i))
    streamer.close()
    t.join(30)
    assert [m.seq for m in received if isinstance(m, Frame)] == list(range(30))
    assert rx.seq.lost == 0 and isinstance(received[-1], Status) and received[-1].state == "stopped"


def test_pty_closed_and_recreated_while_sending_reconnects(pty):
    reader = Reader(pty.b)
    streamer = serial_streamer(pty.a, queue=64)
    sink = streamer.sinks[0]
    streamer.start()
    for i in range(20):
        streamer.frame(record(i))
    reader.wait_messages(22)
    before = reader.stop()
    pty.stop()  # the USB adapter is pulled

    i = 20
    deadline = time.monotonic() + 20
    while sink.stats()["connected"] and time.monotonic() < deadline:
        streamer.frame(record(i))  # the daemon keeps going; the writer finds the port gone
        i += 1
        time.sleep(0.01)
    assert not sink.stats()["connected"]
    for _ in range(50):
        streamer.frame(record(i))  # dropped and counted, never raised
        i += 1
    assert wait_for(lambda: sink.stats()["errors"] >= 2)  # the EIO, then a failed reopen: it retries
    dropped = sink.stats()["dropped_disconnected"]
    assert dropped >= 50

    pty.start()  # plugged back in: same device name, new pty
    reader = Reader(pty.b)
    assert sink.wait_open(6), sink.stats()
    assert sink.wants_hello  # a new connection takes nothing before a HELLO
    streamer.frame(record(i))  # held back, counted
    streamer.tick()  # the loop's next turn sends it
    i += 1
    first_after = i
    for _ in range(20):
        streamer.frame(record(i))
        i += 1
    reader.wait_messages(21)
    stats = sink.stats()
    streamer.close()
    after = reader.stop()
    assert stats["reconnects"] == 1 and stats["errors"] >= 2  # the EIO, then at least one failed reopen
    seqs_before = [f.seq for f in (decode(m, names=LIMBS) for m in split(before) if m is not None)
                   if isinstance(f, Frame)]
    seqs_after = [f.seq for f in (decode(m, names=LIMBS) for m in split(after) if m is not None) if isinstance(f, Frame)]
    assert seqs_before == list(range(20))
    assert seqs_after == list(range(first_after, first_after + 20))
    first = decode(next(m for m in split(after) if m is not None), names=LIMBS)
    assert isinstance(first, Hello) and first.session == streamer.session
    assert stats["dropped_no_hello"] == 1


def test_slow_reader_costs_bounded_drops_and_never_stalls_the_sender(pty):
    reader = Reader(pty.b, paused=True)  # the robot side is open but not reading: the pty buffers fill
    # a long write timeout: a frame() that waited for the line would take 0.5 s, far beyond any
    # preemption a loaded machine inflicts on one call
    streamer = serial_streamer(pty.a, queue=8, write_timeout_s=0.5)
    sink = streamer.sinks[0]
    streamer.start()
    worst = 0.0
    i = 0
    deadline = time.monotonic() + 30
    while sink.stats()["write_timeouts"] < 3 and time.monotonic() < deadline:  # until the line has stalled
        t0 = time.perf_counter()
        streamer.frame(record(i))
        worst = max(worst, time.perf_counter() - t0)
        assert sink.stats()["queued"] <= 8
        i += 1
        time.sleep(0.0005)
    stats = sink.stats()
    reader.wait_messages(3)  # now it reads what got through
    wire = reader.stop()
    streamer.close()
    assert stats["write_timeouts"] >= 3, stats  # the line really stalled
    assert stats["dropped_queue"] > 0  # and the queue shed the oldest frames meanwhile
    assert worst < 0.25  # yet no frame() call waited for the line
    rx = Receiver()
    good = [g for g in (rx.feed(m) for m in split(wire) if m is not None) if g is not None]
    frames = [g.message.seq for g in good if isinstance(g.message, Frame)]
    assert frames and frames == sorted(frames)  # what arrives is intact (CRC-checked) and in order
    assert rx.seq.lost > 0  # and the receiver can tell how much it missed


def test_port_missing_at_start_is_reported_and_opened_when_it_appears(tmp_path, caplog):
    from movitd.sinks.serial import SerialSink

    pair = PtyPair(tmp_path)
    cfg = make_config(f"[{{type: serial, port: {pair.a}, baud: 115200}}]")
    sink = SerialSink(cfg.outputs[0])  # /dev/serial0 absent at boot: no exception
    streamer = Streamer(cfg, sinks=[sink])
    streamer.start()
    streamer.frame(record(0))
    assert wait_for(lambda: "cannot open" in caplog.text)  # counted, then logged, by the writer thread
    assert not sink.stats()["connected"] and sink.stats()["errors"] >= 1
    stats = sink.stats()  # HELLO, STATUS starting, FRAME: waiting for the first open, or dropped
    assert stats["dropped_disconnected"] + stats["queued"] + stats["dropped_queue"] == 3
    pair.start()
    try:
        reader = Reader(pair.b)
        assert sink.wait_open(20), sink.stats()
        assert sink.wants_hello  # what waited is seconds old: dropped, and the line starts with a new HELLO
        streamer.tick()
        streamer.frame(record(1))
        reader.wait_messages(2)
        streamer.close()
        got = [decode(m, names=LIMBS) for m in split(reader.stop()) if m is not None]
        assert isinstance(got[0], Hello)
        assert [m.seq for m in got if isinstance(m, Frame)] == [1]
    finally:
        pair.stop()


def test_one_receiver_fed_by_udp_and_the_serial_line_takes_every_frame_once_across_a_reload(pty, tmp_path):
    """The reviewer's set-up, live: a real Daemon (movitd/service.py) streaming to UDP and to the
    pty, reloaded as SIGHUP does; one Receiver takes both copies in the order they arrive. The serial
    copies of the old session's last messages come after the new session's HELLO on UDP."""
    import queue
    import socket

    from movitd.notify import Notifier
    from movitd.service import Daemon, Setup

    from streaming_helpers import bound_udp

    udp = bound_udp()
    udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    udp.settimeout(0.1)
    cfg = tmp_path / "movitd.yaml"
    cfg.write_text("camera: {backend: synthetic, mode: [640, 480], fps: 30, synthetic: {seed: 2, background: clean}}\n"
                   "markers: {reference: {id: 0, size_mm: 60}}\n"
                   f"outputs: [{{type: udp, host: 127.0.0.1, port: {udp.getsockname()[1]}, format: binary}},\n"
                   f"          {{type: serial, port: {pty.a}, baud: 115200}}]\n"
                   "status: {interval_s: 5}\n")
    arrivals: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    done = threading.Event()

    def read_udp():
        while not done.is_set():
            try:
                arrivals.put(("udp", udp.recv(65535)))
            except socket.timeout:
                pass

    def read_serial():
        port, deframer = serial.Serial(pty.b, 115200, timeout=0.05), Deframer()
        while not done.is_set():
            for frame in deframer.feed(port.read(4096)):
                arrivals.put(("serial", cobs_decode(frame)))
        port.close()

    readers = [threading.Thread(target=f, daemon=True) for f in (read_udp, read_serial)]
    for t in readers:
        t.start()
    daemon = Daemon(Setup.load(cfg), Notifier(None, None))
    runner = threading.Thread(target=daemon.run, daemon=True)
    runner.start()
    rx = Receiver()
    copies: dict[str, list] = {"udp": [], "serial": []}
    delivered = []
    sessions: list[int] = []  # in the order UDP announced them
    new_start = None  # msg_seq of the second session's HELLO
    frames_in_session = stopped = 0
    try:
        while stopped < 2:  # both copies of the second session's last STATUS
            source, data = arrivals.get(timeout=30)
            m = decode(data)
            copies[source].append(m)
            got = rx.feed(data)
            if got is not None:
                delivered.append(got)
            if source != "udp":
                stopped += isinstance(m, Status) and m.state == "stopped" and new_start is not None \
                    and m.msg_seq > new_start
                continue
            if isinstance(m, Hello) and m.session not in sessions:
                sessions.append(m.session)
                frames_in_session = 0
                new_start = m.msg_seq if len(sessions) == 2 else None
            elif isinstance(m, Frame):
                frames_in_session += 1
                if frames_in_session == 20:
                    (daemon.reload if len(sessions) == 1 else daemon.stop)()
            elif isinstance(m, Status) and m.state == "stopped" and new_start is not None:
                stopped += 1
    finally:
        daemon.stop()
        runner.join(30)
        done.set()
        for t in readers:
            t.join(5)
        udp.close()
    assert len(sessions) == 2
    sent = {m.msg_seq: m for source in copies for m in copies[source]}
    assert sorted(sent) == list(range(len(sent))), "one count for the process, across the reload"
    frames = sorted(g.message.msg_seq for g in delivered if isinstance(g.message, Frame))
    assert frames == sorted(n for n, m in sent.items() if isinstance(m, Frame)), "every FRAME once"
    assert rx.seq.restarts == 0 and rx.sessions == 2 and dict(rx.rejected) == {}
    assert {g.session for g in delivered} == set(sessions) and rx.hello.session == sessions[1]
    assert all(g.session == sessions[0] for g in delivered if g.message.msg_seq < new_start)
    assert any(m.msg_seq < new_start for m in copies["serial"]), "the serial line carried the old session too"
