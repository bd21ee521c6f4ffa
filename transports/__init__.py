"""Transports move opaque packets of bytes and know nothing about motion.

Open one by URL with :func:`open_transport`; see :mod:`transports.base` for the URL schemes.
"""

from .base import TRANSPORTS, Transport, TransportStats, open_transport
from .errors import (
    PacketTooLarge,
    TransportClosed,
    TransportError,
    TransportInitError,
    TransportTimeout,
    TransportUnavailable,
    UrlError,
)

__all__ = [
    "TRANSPORTS",
    "PacketTooLarge",
    "Transport",
    "TransportClosed",
    "TransportError",
    "TransportInitError",
    "TransportStats",
    "TransportTimeout",
    "TransportUnavailable",
    "UrlError",
    "open_transport",
]
