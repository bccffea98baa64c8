"""A NOTIFY_SOCKET as systemd listens on it, for the notify tests with and without systemd-python."""

import socket
import struct
import time

from streaming_helpers import DatagramListener

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux


class NotifySocket(DatagramListener):
    """What systemd listens on: each datagram with the kernel's arrival time (not the reader's)."""

    def __init__(self, path):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        sock.bind(str(path))
        self.messages: list[tuple[float, dict[str, str]]] = []
        super().__init__(sock)

    def receive(self):
        data, anc, _, _ = self.sock.recvmsg(4096, 64)
        t = time.time()
        for level, kind, value in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = struct.unpack("ll", value[:16])
                t = sec + nsec / 1e9
        fields = dict(line.split("=", 1) for line in data.decode().splitlines() if "=" in line)
        self.messages.append((t, fields))

    def times(self, key):
        return [t for t, m in self.messages if key in m]

    def values(self, key):
        return [m[key] for _, m in self.messages if key in m]
