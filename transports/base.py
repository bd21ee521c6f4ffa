"""The transport base class, its statistics, the timeout helper and the URL registry.

URLs
----
``udp://HOST:PORT[?mtu=N]``              unicast; the sender's destination, the receiver's bind
``udp://GROUP:PORT?ttl=N``               multicast (224.0.0.0/4): one sender, many receivers
``serial://DEVICE?baud=115200``          a serial port, COBS-framed (``serial:///dev/ttyUSB0``)
``loop://``, ``socket://HOST:PORT``      any pyserial URL, COBS-framed the same way
``can://INTERFACE/CHANNEL[?id=N]``       python-can with CAN FD, one packet per 64-byte frame
``virtual://NAME?loss=SPEC&seed=N...``   an in-process link with the simulator's loss models

Each transport's module documents the query options it takes; any other option is a
:class:`~transports.errors.UrlError` that names it and lists the accepted ones, never ignored.

Each scheme maps to ``(module, class)`` and is imported only when used, so a missing
``pyserial`` or ``python-can`` breaks only the transport that needs it (python-can's
``can/interfaces`` registry works the same way).
"""

from __future__ import annotations

import abc
import importlib
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlsplit

from .errors import MalformedFrame, PacketTooLarge, TransportClosed, UrlError

TRANSPORTS: dict[str, tuple[str, str]] = {
    "udp": ("transports.udp", "UdpTransport"),
    "serial": ("transports.serial", "SerialTransport"),
    "loop": ("transports.serial", "SerialTransport"),
    "socket": ("transports.serial", "SerialTransport"),
    "can": ("transports.can", "CanTransport"),
    "virtual": ("transports.virtual", "VirtualTransport"),
}

SEND = "send"
RECV = "recv"


@dataclass
class TransportStats:
    """Counters every transport keeps."""

    packets_sent: int = 0
    bytes_sent: int = 0
    packets_received: int = 0
    bytes_received: int = 0
    malformed: Counter[str] = field(default_factory=Counter)
    #: times the link failed and a transport that reconnects began reopening it
    disconnects: int = 0
    #: reopen attempts made, failed or not
    reconnect_attempts: int = 0
    #: reopen attempts that succeeded
    reconnects: int = 0

    @property
    def packets_malformed(self) -> int:
        return sum(self.malformed.values())

    def as_dict(self) -> dict[str, Any]:
        return {
            "packets_sent": self.packets_sent,
            "bytes_sent": self.bytes_sent,
            "packets_received": self.packets_received,
            "bytes_received": self.bytes_received,
            "packets_malformed": self.packets_malformed,
            "malformed_reasons": dict(self.malformed),
            "disconnects": self.disconnects,
            "reconnect_attempts": self.reconnect_attempts,
            "reconnects": self.reconnects,
        }


class Timeout:
    """Time left of a deadline on the monotonic clock (``None`` waits forever, 0 polls)."""

    def __init__(self, duration: float | None) -> None:
        self.duration = duration
        self._end = None if duration is None else time.monotonic() + max(0.0, duration)

    @property
    def is_infinite(self) -> bool:
        return self._end is None

    def left(self) -> float | None:
        if self._end is None:
            return None
        return max(0.0, self._end - time.monotonic())

    def expired(self) -> bool:
        return self._end is not None and time.monotonic() >= self._end


class Transport(abc.ABC):
    """Sends and receives whole packets of bytes.

    Subclasses implement ``_send``, ``_recv`` and ``_close``. The public methods check sizes
    and state, count, and drop malformed frames (a ``_recv`` raising
    :class:`~transports.errors.MalformedFrame`) without ever returning half a packet.
    """

    #: largest packet this transport carries whole
    max_packet_size: int = 1200
    #: bytes per second the link can carry, when it is known (serial baud / 10)
    rate_hint: float | None = None

    def __init__(self, url: str) -> None:
        self.url = url
        self.stats = TransportStats()
        self._closed = False

    # -- public API -------------------------------------------------------------------------
    def send(self, packet: bytes) -> None:
        """Send one packet. Raises :class:`PacketTooLarge` rather than truncating it."""
        if self._closed:
            raise TransportClosed(f"{self.url}: send after close")
        if len(packet) > self.max_packet_size:
            raise PacketTooLarge(
                f"{self.url}: packet of {len(packet)} bytes exceeds max_packet_size "
                f"{self.max_packet_size}"
            )
        self._send(bytes(packet))
        self.stats.packets_sent += 1
        self.stats.bytes_sent += len(packet)

    def recv(self, timeout: float | None = None) -> bytes | None:
        """The next packet, or ``None`` when ``timeout`` seconds pass without one."""
        if self._closed:
            raise TransportClosed(f"{self.url}: recv after close")
        t = Timeout(timeout)
        while True:
            try:
                data = self._recv(t.left())
            except MalformedFrame as e:
                self.stats.malformed[e.reason] += 1
                if t.expired():
                    return None
                continue
            if data is None:
                if t.expired():
                    return None
                continue
            self.stats.packets_received += 1
            self.stats.bytes_received += len(data)
            return data

    def close(self) -> None:
        """Release the port, socket or bus. Safe to call more than once."""
        if not self._closed:
            self._closed = True
            self._close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    # -- hooks ------------------------------------------------------------------------------
    @abc.abstractmethod
    def _send(self, packet: bytes) -> None: ...

    @abc.abstractmethod
    def _recv(self, timeout: float | None) -> bytes | None:
        """One packet, ``None`` on timeout, or raise ``MalformedFrame(reason)``."""

    @abc.abstractmethod
    def _close(self) -> None: ...


@dataclass(frozen=True)
class ParsedUrl:
    scheme: str
    host: str
    port: int | None
    path: str
    query: dict[str, str]
    raw: str

    def check_options(self, accepted: Iterable[str]) -> None:
        """Raise :class:`UrlError` naming every query option not in ``accepted``.

        A misspelt or unsupported option must never be ignored silently: the link would run
        with a default the user did not ask for.
        """
        allowed = set(accepted)
        unknown = sorted(set(self.query) - allowed)
        if not unknown:
            return
        names = ", ".join(repr(k) for k in unknown)
        expected = ", ".join(sorted(allowed)) if allowed else "none"
        plural = "s" if len(unknown) > 1 else ""
        raise UrlError(f"{self.raw}: unknown option{plural} {names}; accepted: {expected}")

    def get_float(self, key: str, default: float) -> float:
        v = self.query.get(key)
        if v is None:
            return default
        try:
            return float(v)
        except ValueError as e:
            raise UrlError(f"{self.raw}: {key}={v!r} is not a number") from e

    def get_int(self, key: str, default: int) -> int:
        v = self.query.get(key)
        if v is None:
            return default
        try:
            return int(v, 0)
        except ValueError as e:
            raise UrlError(f"{self.raw}: {key}={v!r} is not an integer") from e


def parse_url(url: str) -> ParsedUrl:
    if "://" not in url:
        raise UrlError(
            f"bad link URL {url!r}: expected SCHEME://..., one of {', '.join(sorted(TRANSPORTS))}"
        )
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in TRANSPORTS:
        raise UrlError(
            f"bad link URL {url!r}: unknown scheme {scheme!r}; expected one of "
            f"{', '.join(sorted(TRANSPORTS))}"
        )
    query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
    if scheme == "virtual":  # a channel name, not a host: any characters
        return ParsedUrl(scheme, parts.netloc, None, parts.path, query, url)
    try:
        port = parts.port
    except ValueError as e:
        raise UrlError(f"bad link URL {url!r}: the port must be a number in 0-65535") from e
    return ParsedUrl(scheme, parts.hostname or "", port, parts.path, query, url)


def open_transport(url: str, mode: str = RECV, **kwargs: Any) -> Transport:
    """Open the transport a URL names. ``mode`` is ``"send"`` or ``"recv"`` (UDP binds to
    receive and connects to send; the other transports do both either way)."""
    if mode not in (SEND, RECV):
        raise ValueError(f"mode must be 'send' or 'recv', got {mode!r}")
    parsed = parse_url(url)
    module, cls_name = TRANSPORTS[parsed.scheme]
    cls = getattr(importlib.import_module(module), cls_name)
    transport: Transport = cls(parsed, mode, **kwargs)
    return transport


__all__ = [
    "RECV",
    "SEND",
    "TRANSPORTS",
    "MalformedFrame",
    "PacketTooLarge",
    "ParsedUrl",
    "Timeout",
    "Transport",
    "TransportStats",
    "open_transport",
    "parse_url",
]
