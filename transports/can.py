"""CAN FD through python-can: one packet per frame, at most 64 bytes, no ISO-TP.

``can://INTERFACE/CHANNEL[?id=N&bitrate=B]``, for example ``can://socketcan/vcan0``,
``can://virtual/bus1`` or ``can://udp_multicast/239.74.163.2?hop_limit=H``. ``hop_limit`` is
accepted only by ``udp_multicast``; any other option is an error.

CAN FD carries 0-8, 12, 16, 20, 24, 32, 48 or 64 data bytes, so a packet is padded to the next
valid size. Its true length rides in the low 7 bits of the 29-bit arbitration id
(``id = (base << 7) | length``, base from ``?id=``, default 0x100), which costs no payload and
lets a receiver ignore other senders' ids.

python-can's ``CanError`` is translated at the boundary: a failed send raises
:class:`~transports.errors.TransportSendError` (``TransportTimeout`` when the bus does not take
the frame in ``SEND_TIMEOUT`` seconds), a failed receive
:class:`~transports.errors.TransportRecvError`. A frame the interface cannot decode (on
``udp_multicast``, any datagram on the group that is not msgpack: python-can raises
``CanOperationError`` for it inside ``recv``) is dropped and counted as malformed
(``undecodable``), like a frame with a foreign id; receiving carries on.
"""

from __future__ import annotations

from typing import Any

from .base import ParsedUrl, Transport
from .errors import (
    MalformedFrame,
    TransportInitError,
    TransportRecvError,
    TransportSendError,
    TransportTimeout,
    TransportUnavailable,
    UrlError,
)

try:
    import can as pycan
except ImportError:  # pragma: no cover - python-can is a declared dependency
    pycan = None  # type: ignore[assignment]

FD_SIZES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
MAX_FD = 64
_LEN_BITS = 7
#: seconds a send waits for the bus to take a frame
SEND_TIMEOUT = 1.0
OPTIONS = ("id", "bitrate")
#: options only some python-can interfaces take
INTERFACE_OPTIONS = {"udp_multicast": ("hop_limit",)}


def fd_size(n: int) -> int:
    """The smallest valid CAN FD payload size holding ``n`` bytes."""
    for s in FD_SIZES:
        if s >= n:
            return s
    raise ValueError(f"{n} bytes do not fit one CAN FD frame")


def _is_undecodable(err: Exception) -> bool:
    """A receive error caused by the bytes of one frame, not by the bus or the OS.

    python-can's ``udp_multicast`` bus decodes each datagram with msgpack inside ``recv`` and
    wraps any failure in ``CanOperationError("could not unpack received message")``, with the
    decoder's exception (never an ``OSError``) as the cause: one stray datagram on the group.
    A socket or interface failure has an ``OSError`` cause, or none.
    """
    cause = err.__cause__
    return cause is not None and not isinstance(cause, OSError)


class CanTransport(Transport):
    max_packet_size = MAX_FD

    def __init__(self, url: ParsedUrl, mode: str, **_: Any) -> None:
        super().__init__(url.raw)
        if pycan is None:
            raise TransportUnavailable("can transport needs python-can: pip install python-can")
        interface = url.host
        channel = url.path.lstrip("/")
        if not interface or not channel:
            raise UrlError(
                f"{url.raw}: expected can://INTERFACE/CHANNEL, e.g. can://socketcan/vcan0"
            )
        url.check_options(OPTIONS + INTERFACE_OPTIONS.get(interface, ()))
        self.base_id = url.get_int("id", 0x100)
        if not 0 <= self.base_id < (1 << (29 - _LEN_BITS)):
            raise UrlError(f"{url.raw}: id must be below {1 << (29 - _LEN_BITS)}")
        kwargs: dict[str, Any] = {"interface": interface, "channel": channel, "fd": True}
        if interface == "udp_multicast":
            kwargs["hop_limit"] = url.get_int("hop_limit", 1)
        if interface == "socketcan":
            kwargs["can_filters"] = [
                {
                    "can_id": self.base_id << _LEN_BITS,
                    "can_mask": ((1 << 29) - 1) ^ ((1 << _LEN_BITS) - 1),
                    "extended": True,
                }
            ]
        if "bitrate" in url.query:
            kwargs["bitrate"] = url.get_int("bitrate", 500_000)
        try:
            self.bus = pycan.Bus(**kwargs)
        except (pycan.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
            raise TransportInitError(f"{url.raw}: cannot open CAN bus ({e})") from e

    def _send(self, packet: bytes) -> None:
        size = fd_size(len(packet))
        msg = pycan.Message(
            arbitration_id=(self.base_id << _LEN_BITS) | len(packet),
            is_extended_id=True,
            is_fd=True,
            bitrate_switch=True,
            data=packet + bytes(size - len(packet)),
            check=True,
        )
        try:
            self.bus.send(msg, timeout=SEND_TIMEOUT)
        except pycan.CanTimeoutError as e:
            raise TransportTimeout(
                f"{self.url}: the bus did not take the frame in {SEND_TIMEOUT:g} s"
            ) from e
        except (pycan.CanError, OSError) as e:
            raise TransportSendError(f"{self.url}: CAN send failed ({e})") from e

    def _recv(self, timeout: float | None) -> bytes | None:
        try:
            msg = self.bus.recv(timeout)
        except pycan.CanOperationError as e:
            if _is_undecodable(e):
                raise MalformedFrame("undecodable") from e
            raise TransportRecvError(f"{self.url}: CAN receive failed ({e})") from e
        except (pycan.CanError, OSError) as e:
            raise TransportRecvError(f"{self.url}: CAN receive failed ({e})") from e
        if msg is None:
            return None
        if not msg.is_extended_id or (msg.arbitration_id >> _LEN_BITS) != self.base_id:
            raise MalformedFrame("foreign-id")
        n = msg.arbitration_id & ((1 << _LEN_BITS) - 1)
        data = bytes(msg.data)
        if n > len(data) or n > MAX_FD:
            raise MalformedFrame("length")
        return data[:n]

    def _close(self) -> None:
        self.bus.shutdown()
