"""Exceptions raised by :mod:`transports`; each also inherits the builtin a caller expects::

    TransportError
     +-- UrlError (ValueError)                the URL cannot be parsed, names no transport,
     |                                        or has an unknown or out-of-range option
     +-- TransportUnavailable (ImportError)   an optional library is missing
     +-- TransportInitError (OSError)         the port, socket or bus could not be opened
     +-- TransportSendError (OSError)         the OS or driver failed to send a packet
     |    +-- TransportTimeout (TimeoutError) a blocking send could not complete in time
     +-- TransportRecvError (OSError)         the OS or driver failed while receiving
     +-- TransportClosed (ConnectionError)    send or recv after close()
     +-- PacketTooLarge (ValueError)          a packet above max_packet_size, refused before
     |                                        anything is sent (never truncated)
     +-- MalformedFrame (ValueError)          a frame ``_recv`` drops; ``Transport.recv``
                                              counts it and never lets it out

A foreign error (``OSError`` from a socket, pyserial's ``SerialException``, python-can's
``CanError``) is translated at the boundary with ``raise ... from err``, so the cause stays on
the traceback while the message stays one line.
"""

from __future__ import annotations


class TransportError(Exception):
    """Base class of every transport error."""


class UrlError(TransportError, ValueError):
    """A link URL that cannot work: bad syntax, unknown scheme, unknown or bad option."""


class TransportUnavailable(TransportError, ImportError):
    """The library a transport needs (pyserial, python-can) is not installed."""


class TransportInitError(TransportError, OSError):
    """The port, socket or bus could not be opened."""


class TransportSendError(TransportError, OSError):
    """An open transport failed to send a packet (the OS or the driver refused it)."""


class TransportTimeout(TransportSendError, TimeoutError):
    """A blocking send could not complete in time (the line or buffer is not draining)."""


class TransportRecvError(TransportError, OSError):
    """An open transport failed while receiving (the device went away, say)."""


class TransportClosed(TransportError, ConnectionError):
    """``send`` or ``recv`` after ``close()``."""


class PacketTooLarge(TransportError, ValueError):
    """A packet above ``max_packet_size``; refused whole, never truncated."""


class MalformedFrame(TransportError, ValueError):
    """Raised by a transport's ``_recv`` for a frame it must drop; ``reason`` is counted."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason
