"""UDP sink: one message per datagram to a unicast host, the broadcast address or a multicast group.

The socket is non-blocking and a failed send only bumps a counter: the gesture computer being
off, a cable out or a full socket buffer must never slow the tracking loop.

What counts as delivered (`Delivery`, what health reports): UDP has no acknowledgement, so a
datagram the kernel accepted, on a unicast socket connected to the receiver, with no ICMP error
coming back. On loopback, or to a host that answers a closed port with ICMP "port unreachable"
(every stock Linux, Windows, macOS), a receiver that is not listening shows as ECONNREFUSED on
the next send; a host that is down shows as EHOSTUNREACH once ARP gives up (~3 s). A firewall
that drops datagrams silently cannot be seen from here: the receiver sees it (no messages,
`msg_seq` gaps). Broadcast and multicast outputs report only what the kernel accepted.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import socket
import time

from ..config import UdpOutput
from .base import Delivery, RateLimitedLog

log = logging.getLogger(__name__)

RETRY_S = 2.0  # how often to retry resolving/connecting after a failure


class UdpSink:
    required = True  # a link to the gesture computer: health is degraded while it delivers nothing

    def __init__(self, cfg: UdpOutput, clock=time.monotonic):
        self.cfg = cfg
        self.format = cfg.format
        self.clock = clock
        self.multicast = _is_multicast(cfg.host)
        kind = "multicast" if self.multicast else "broadcast" if cfg.broadcast else "unicast"
        self.description = f"udp {cfg.host}:{cfg.port} {cfg.format} ({kind})"
        self._log = RateLimitedLog(log)
        self.delivery = Delivery(clock)
        self.counters = {"sent": 0, "bytes": 0, "errors": 0, "refused": 0, "unreachable": 0, "would_block": 0,
                         "not_ready": 0}
        self._sock: socket.socket | None = None
        self._addr: tuple[str, int] | None = None
        self._retry_at = 0.0
        self._open()

    def _open(self) -> None:
        """Make and aim the socket; on failure, report and retry from `send` after RETRY_S."""
        cfg = self.cfg
        try:
            addr = socket.getaddrinfo(cfg.host, cfg.port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
            if self.multicast:
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, cfg.ttl)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                if cfg.interface:
                    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(cfg.interface))
            elif cfg.broadcast:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            else:
                # connected, so the kernel reports ICMP "port unreachable" as ECONNREFUSED
                try:
                    sock.connect(addr)
                except OSError:
                    sock.close()
                    raise
        except OSError as e:
            self.counters["errors"] += 1
            self._log.warning("open", f"{self.description}: cannot open: {e}; retrying every {RETRY_S:g} s")
            self.delivery.failed(f"cannot open: {e}")
            self._retry_at = self.clock() + RETRY_S
            return
        self._sock, self._addr = sock, addr
        self._log.recovered("open", f"{self.description}: open")

    def send(self, message: bytes) -> None:
        sock = self._sock
        if sock is None:
            if self.clock() < self._retry_at:
                self.counters["not_ready"] += 1
                self.delivery.failed(self.delivery.reason or "socket not open")
                return
            self._open()
            sock = self._sock
            if sock is None:
                self.counters["not_ready"] += 1
                return
        try:
            if self.multicast or self.cfg.broadcast:
                sock.sendto(message, self._addr)
            else:
                sock.send(message)
        except BlockingIOError:
            self.counters["would_block"] += 1
            self._log.warning("block", f"{self.description}: socket buffer full, message dropped")
            self.delivery.failed("socket buffer full (the network cannot take the rate)")
        except ConnectionRefusedError:
            self.counters["refused"] += 1
            self._log.warning("refused", f"{self.description}: receiver refused (nobody listening?)")
            self.delivery.failed(f"refused: nobody listens on {self.cfg.host} port {self.cfg.port} "
                                 "(ICMP port unreachable)")
        except OSError as e:
            key = "unreachable" if e.errno in (errno.ENETUNREACH, errno.EHOSTUNREACH, errno.ENETDOWN) else "errors"
            self.counters[key] += 1
            self._log.warning(key, f"{self.description}: send failed: {e}")
            self.delivery.failed(f"send failed: {e.strerror or e}")
        else:
            self.counters["sent"] += 1
            self.counters["bytes"] += len(message)
            self.delivery.ok()
            self._log.recovered("refused", f"{self.description}: receiver back", quiet_s=RETRY_S)

    def stats(self) -> dict:
        return dict(self.counters)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _is_multicast(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_multicast
    except ValueError:
        return False
