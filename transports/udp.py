"""UDP: one datagram per packet, unicast or multicast.

``udp://HOST:PORT`` is the destination when sending and the bind address when receiving
(``udp://0.0.0.0:9000`` listens on every interface). A HOST in 224.0.0.0/4 is a multicast
group: the sender sets ``IP_MULTICAST_TTL`` from ``?ttl=N`` (default 1; 0 keeps datagrams on
this machine) and the receivers join the group. ``?mtu=N`` sets ``max_packet_size``
(default 1200, safe on any path without IP fragmentation).
"""

from __future__ import annotations

import ipaddress
import select
import socket
import struct

from .base import RECV, ParsedUrl, Transport
from .errors import TransportInitError, UrlError

DEFAULT_MTU = 1200
_RECV_BUFFER = 65535


class UdpTransport(Transport):
    def __init__(self, url: ParsedUrl, mode: str) -> None:
        super().__init__(url.raw)
        if not url.host or url.port is None:
            raise UrlError(f"{url.raw}: expected udp://HOST:PORT")
        self.max_packet_size = url.get_int("mtu", DEFAULT_MTU)
        if not 1 <= self.max_packet_size <= 65507:
            raise UrlError(f"{url.raw}: mtu must be in 1-65507")
        try:
            addr = ipaddress.ip_address(socket.gethostbyname(url.host))
        except (OSError, ValueError) as e:
            raise UrlError(f"{url.raw}: cannot resolve host {url.host!r} ({e})") from None
        self.multicast = addr.is_multicast
        self.address = (str(addr), url.port)
        self.mode = mode
        ttl = url.get_int("ttl", 1)
        if not 0 <= ttl <= 255:
            raise UrlError(f"{url.raw}: ttl must be in 0-255")
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if mode == RECV:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                if self.multicast:
                    if hasattr(socket, "SO_REUSEPORT"):
                        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
                    self.sock.bind(("", url.port))
                    mreq = struct.pack("4s4s", addr.packed, socket.inet_aton("0.0.0.0"))
                    self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
                else:
                    self.sock.bind(self.address)
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            else:
                if self.multicast:
                    self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
                    self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                self.sock.connect(self.address)
        except OSError as e:
            self.sock.close()
            raise TransportInitError(f"{url.raw}: cannot open UDP socket ({e.strerror})") from None
        self.sock.setblocking(False)

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def _send(self, packet: bytes) -> None:
        try:
            self.sock.send(packet)
        except BlockingIOError:
            # the kernel's send buffer is full: wait for room rather than drop silently
            select.select([], [self.sock], [], 1.0)
            self.sock.send(packet)
        except ConnectionRefusedError:
            pass  # an ICMP "port unreachable" from an earlier datagram; UDP carries on

    def _recv(self, timeout: float | None) -> bytes | None:
        try:
            return self.sock.recv(_RECV_BUFFER)
        except BlockingIOError:
            pass
        except ConnectionRefusedError:
            return None
        ready, _, _ = select.select([self.sock], [], [], timeout)
        if not ready:
            return None
        try:
            return self.sock.recv(_RECV_BUFFER)
        except (BlockingIOError, ConnectionRefusedError):
            return None

    def _close(self) -> None:
        self.sock.close()
