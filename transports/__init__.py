"""Transports move opaque packets of bytes and know nothing about motion.

Open one by URL with :func:`open_transport`; see :mod:`transports.base` for the URL schemes and
:mod:`transports.errors` for the exception tree.
"""

from .base import TRANSPORTS, Transport, TransportStats, open_transport
from .errors import (
    MalformedFrame,
    PacketTooLarge,
    TransportClosed,
    TransportError,
    TransportInitError,
    TransportRecvError,
    TransportSendError,
    TransportTimeout,
    TransportUnavailable,
    UrlError,
)

__all__ = [
    "TRANSPORTS",
    "MalformedFrame",
    "PacketTooLarge",
    "Transport",
    "TransportClosed",
    "TransportError",
    "TransportInitError",
    "TransportRecvError",
    "TransportSendError",
    "TransportStats",
    "TransportTimeout",
    "TransportUnavailable",
    "UrlError",
    "open_transport",
]
