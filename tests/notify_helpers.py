"""A NOTIFY_SOCKET as systemd listens on it, for the notify tests with and without systemd-python."""

import socket
import struct
import threading
import time

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux


class NotifySocket:
    """What systemd listens on: each datagram with the kernel's arrival time (not the reader's)."""

    def __init__(self, path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data, anc, _, _ = self.sock.recvmsg(4096, 64)
            except socket.timeout:
                continue
            t = time.time()
            for level, kind, value in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("ll", value[:16])
                    t = sec + nsec / 1e9
            fields = dict(line.split("=", 1) for line in data.decode().splitlines() if "=" in line)
            self.messages.append((t, fields))

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.sock.close()

    def times(self, key):
        return [t for t, m in self.messages if key in m]

    def values(self, key):
        return [m[key] for _, m in self.messages if key in m]
