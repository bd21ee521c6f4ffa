"""UDP: one datagram per packet, unicast or multicast.

``udp://HOST:PORT`` is the destination when sending and the bind address when receiving
(``udp://0.0.0.0:9000`` listens on every interface). IPv6 works the same way with the address
in brackets: ``udp://[::1]:9000``, ``udp://[::]:9000``; a host name is looked up, IPv4 first
when it has both. A HOST in 224.0.0.0/4 or ff00::/8 is a multicast group: the sender sets the
TTL (IPv6: hop limit) from ``?ttl=N`` (default 1; 0 keeps datagrams on this machine) and the
receivers join the group on the default interface. IPv6 groups of interface- or link-local
scope (``ff01::/16``, ``ff02::/16``) need an interface named, which these URLs cannot do: use
a wider scope such as ``ff05::/16`` with ``ttl=0``. ``?mtu=N`` sets ``max_packet_size`` (default
1200, safe on any path without IP fragmentation; IPv6's minimum MTU of 1280 leaves room for
it). No other option is accepted.

A send the kernel refuses (the socket failed, say) raises
:class:`~transports.errors.TransportSendError`; a send buffer that stays full for
``SEND_TIMEOUT`` seconds raises :class:`~transports.errors.TransportTimeout`. An ICMP "port
unreachable" left by an earlier datagram is not an error: UDP carries on.
"""

from __future__ import annotations

import ipaddress
import select
import socket
import struct

from .base import RECV, ParsedUrl, Transport
from .errors import (
    TransportInitError,
    TransportRecvError,
    TransportSendError,
    TransportTimeout,
    UrlError,
)

DEFAULT_MTU = 1200
#: seconds a send waits for room in a full kernel send buffer before it gives up
SEND_TIMEOUT = 1.0
OPTIONS = ("mtu", "ttl")
_RECV_BUFFER = 65535


def _resolve(url: ParsedUrl) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """The URL's host as an address: a literal as written (``[::1]`` is IPv6), a name looked
    up with IPv4 preferred, so ``localhost`` means 127.0.0.1 as it always did."""
    try:
        return ipaddress.ip_address(url.host.split("%", 1)[0])
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as e:
        raise UrlError(f"{url.raw}: cannot resolve host {url.host!r} ({e})") from e
    infos.sort(key=lambda info: info[0] != socket.AF_INET)
    if not infos:
        raise UrlError(f"{url.raw}: cannot resolve host {url.host!r} (no address)")
    return ipaddress.ip_address(str(infos[0][4][0]).split("%", 1)[0])


class UdpTransport(Transport):
    def __init__(self, url: ParsedUrl, mode: str) -> None:
        super().__init__(url.raw)
        if not url.host or url.port is None:
            raise UrlError(f"{url.raw}: expected udp://HOST:PORT")
        url.check_options(OPTIONS)
        self.max_packet_size = url.get_int("mtu", DEFAULT_MTU)
        if not 1 <= self.max_packet_size <= 65507:
            raise UrlError(f"{url.raw}: mtu must be in 1-65507")
        addr = _resolve(url)
        self.family = socket.AF_INET6 if addr.version == 6 else socket.AF_INET
        self.multicast = addr.is_multicast
        if self.multicast and addr.version == 6 and (int(addr) >> 112) & 0xF in (1, 2):
            raise UrlError(
                f"{url.raw}: an interface- or link-local IPv6 group needs an interface, which "
                "a udp:// URL cannot name; expected a wider scope such as ff05::/16"
            )
        self.address = (str(addr), url.port)
        self.mode = mode
        ttl = url.get_int("ttl", 1)
        if not 0 <= ttl <= 255:
            raise UrlError(f"{url.raw}: ttl must be in 0-255")
        failed = f"{url.raw}: cannot open UDP socket"
        try:
            self.sock = socket.socket(self.family, socket.SOCK_DGRAM)
        except OSError as e:
            raise TransportInitError(f"{failed} ({e.strerror})") from e
        try:
            if mode == RECV:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                if self.multicast:
                    if hasattr(socket, "SO_REUSEPORT"):
                        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
                    self.sock.bind(("", url.port))
                    if addr.version == 6:
                        mreq6 = addr.packed + struct.pack("@I", 0)  # the default interface
                        self.sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, mreq6)
                    else:
                        mreq = struct.pack("4s4s", addr.packed, socket.inet_aton("0.0.0.0"))
                        self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
                else:
                    self.sock.bind(self.address)
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            else:
                if self.multicast and addr.version == 6:
                    self.sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, ttl)
                    self.sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
                elif self.multicast:
                    self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
                    self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                self.sock.connect(self.address)
        except OSError as e:
            self.sock.close()
            raise TransportInitError(f"{failed} ({e.strerror})") from e
        self.sock.setblocking(False)

    def _send(self, packet: bytes) -> None:
        if self._send_once(packet):
            return
        # the kernel's send buffer is full: wait for room rather than drop silently
        _, room, _ = select.select([], [self.sock], [], SEND_TIMEOUT)
        if not room or not self._send_once(packet):
            raise TransportTimeout(f"{self.url}: send buffer still full after {SEND_TIMEOUT:g} s")

    def _send_once(self, packet: bytes) -> bool:
        """Hand one datagram to the kernel; False when its send buffer is full."""
        try:
            self.sock.send(packet)
        except BlockingIOError:
            return False
        except ConnectionRefusedError:
            pass  # an ICMP "port unreachable" from an earlier datagram; UDP carries on
        except OSError as e:
            raise TransportSendError(f"{self.url}: send failed ({e.strerror or e})") from e
        return True

    def _recv(self, timeout: float | None) -> bytes | None:
        data = self._recv_once()
        if data is not None:
            return data
        ready, _, _ = select.select([self.sock], [], [], timeout)
        return self._recv_once() if ready else None

    def _recv_once(self) -> bytes | None:
        """One waiting datagram, or None when there is none."""
        try:
            return self.sock.recv(_RECV_BUFFER)
        except (BlockingIOError, ConnectionRefusedError):
            return None
        except OSError as e:
            raise TransportRecvError(f"{self.url}: receive failed ({e.strerror or e})") from e

    def _close(self) -> None:
        self.sock.close()
