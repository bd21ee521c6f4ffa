"""Exceptions raised by :mod:`transports`; each also inherits the builtin a caller expects::

TransportError
 +-- UrlError (ValueError)                 the URL cannot be parsed or names no transport
 +-- TransportUnavailable (ImportError)    an optional library is missing
 +-- TransportInitError (OSError)          the port, socket or bus could not be opened
 +-- TransportClosed (ConnectionError)     used after close()
 +-- TransportTimeout (TimeoutError)       a blocking send could not complete in time
 +-- PacketTooLarge (ValueError)           a packet above max_packet_size (never truncated)
"""

from __future__ import annotations


class TransportError(Exception):
    """Base class of every transport error."""


class UrlError(TransportError, ValueError):
    pass


class TransportUnavailable(TransportError, ImportError):
    pass


class TransportInitError(TransportError, OSError):
    pass


class TransportClosed(TransportError, ConnectionError):
    pass


class TransportTimeout(TransportError, TimeoutError):
    pass


class PacketTooLarge(TransportError, ValueError):
    pass


class MalformedFrame(TransportError, ValueError):
    """Raised by a transport's ``_recv`` for a frame it must drop; ``reason`` is counted."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason
