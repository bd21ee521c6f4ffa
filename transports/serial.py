"""Serial links (radio modems, UARTs, PTYs) through pyserial, COBS-framed.

URL forms: ``serial://DEVICE?baud=115200`` (``serial:///dev/ttyUSB0?baud=57600``), or any
pyserial URL such as ``loop://`` and ``socket://HOST:PORT``, with the same ``?baud=`` and
``?mtu=`` options (default 115200 and 250). No other option is accepted, and pyserial's own URL
options are not passed through.

A frame on the wire is ``0x00 COBS(packet + CRC-32) 0x00``. The reader splits the byte stream at
zeros; a frame that fails COBS decoding, is too short or fails its CRC is dropped and counted,
and reading resumes at the next delimiter, so noise can never swallow the frame after it.
The writer paces itself with a token bucket at ``baud / 10`` bytes per second (8N1), so it
never queues more than the line carries: a PTY or USB adapter would otherwise accept bytes far
faster than the radio behind it sends them.

A write the port refuses (a PTY whose other side is gone, an unplugged adapter) raises
:class:`~transports.errors.TransportSendError`, one that does not drain within the write
timeout :class:`~transports.errors.TransportTimeout`; a failing read raises
:class:`~transports.errors.TransportRecvError`.
"""

from __future__ import annotations

import os
import select
import time
import zlib
from typing import Any, Protocol

from . import cobs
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
    import serial as pyserial
except ImportError:  # pragma: no cover - pyserial is a declared dependency
    pyserial = None

DEFAULT_BAUD = 115200
DEFAULT_MTU = 250
#: seconds a write may block on a line that does not drain
WRITE_TIMEOUT = 5.0
OPTIONS = ("baud", "mtu")
_CRC_LEN = 4
_MAX_BUFFER = 1 << 16


class Port(Protocol):
    """The byte-stream side a serial transport needs (pyserial's Serial fits)."""

    def write(self, data: bytes) -> int | None: ...

    def read_available(self, timeout: float | None) -> bytes: ...

    def close(self) -> None: ...


class PySerialPort:
    """A pyserial port, opened from a device path or a pyserial URL."""

    def __init__(self, target: str, baud: int) -> None:
        if pyserial is None:
            raise TransportUnavailable("serial transport needs pyserial: pip install pyserial")
        try:
            self.ser = pyserial.serial_for_url(
                target, baudrate=baud, timeout=0, write_timeout=WRITE_TIMEOUT
            )
        except (pyserial.SerialException, ValueError, OSError) as e:
            raise TransportInitError(f"cannot open serial port {target!r}: {e}") from e
        self.target = target

    def write(self, data: bytes) -> int | None:
        try:
            n: int | None = self.ser.write(data)
        except pyserial.SerialTimeoutException as e:
            raise TransportTimeout(
                f"{self.target}: serial write timed out after {self.ser.write_timeout:g} s: "
                "the line is not draining"
            ) from e
        except (pyserial.SerialException, OSError) as e:
            raise TransportSendError(f"{self.target}: serial write failed ({e})") from e
        return n

    def read_available(self, timeout: float | None) -> bytes:
        try:
            return self._read_available(timeout)
        except (pyserial.SerialException, OSError) as e:
            raise TransportRecvError(f"{self.target}: serial read failed ({e})") from e

    def _read_available(self, timeout: float | None) -> bytes:
        waiting = self.ser.in_waiting
        if waiting:
            return bytes(self.ser.read(waiting))
        fd = self._fileno()
        if fd is not None:
            select.select([fd], [], [], timeout)
        else:
            self.ser.timeout = 0.01 if timeout is None else min(timeout, 0.01)
            data = bytes(self.ser.read(1))
            self.ser.timeout = 0
            return data + bytes(self.ser.read(self.ser.in_waiting))
        return bytes(self.ser.read(self.ser.in_waiting or 1))

    def _fileno(self) -> int | None:
        try:
            fd = self.ser.fileno()
        except Exception:
            return None
        return int(fd)

    def close(self) -> None:
        self.ser.close()


class FdPort:
    """A raw file descriptor (a PTY master, say) already put in raw mode by the caller."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                select.select([], [self.fd], [], 1.0)
                continue
            except OSError as e:
                raise TransportSendError(f"fd {self.fd}: write failed ({e.strerror})") from e
            view = view[n:]
        return len(data)

    def read_available(self, timeout: float | None) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return b""
        try:
            return os.read(self.fd, _MAX_BUFFER)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return b""  # EIO: the other side of the PTY is closed

    def close(self) -> None:
        os.close(self.fd)


class TokenBucket:
    """Paces writes to ``rate`` bytes per second, allowing a small burst."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate = rate
        self.burst = burst
        self.tokens = burst
        self.t = time.monotonic()

    def wait(self, n: int) -> None:
        while True:
            now = time.monotonic()
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
            self.t = now
            if self.tokens >= n or self.tokens >= self.burst:
                self.tokens -= n
                return
            time.sleep(min(0.05, (n - self.tokens) / self.rate))


def frame(packet: bytes) -> bytes:
    """The bytes a packet becomes on the wire: ``0x00 COBS(packet + CRC-32) 0x00``.

    The leading delimiter ends whatever noise came before, so garbage on the line can never
    glue onto the front of a good frame; the trailing one lets the reader deliver at once.
    """
    crc = zlib.crc32(packet).to_bytes(_CRC_LEN, "little")
    return b"\x00" + cobs.encode(packet + crc) + b"\x00"


def unframe(raw: bytes) -> bytes:
    """A packet from one delimited frame, or :class:`MalformedFrame` with the reason."""
    try:
        data = cobs.decode(raw)
    except cobs.CobsError as e:
        raise MalformedFrame("cobs") from e
    if len(data) < _CRC_LEN + 1:
        raise MalformedFrame("short")
    body, crc = data[:-_CRC_LEN], data[-_CRC_LEN:]
    if zlib.crc32(body).to_bytes(_CRC_LEN, "little") != crc:
        raise MalformedFrame("crc")
    return body


class SerialTransport(Transport):
    def __init__(
        self,
        url: ParsedUrl | None,
        mode: str = "recv",
        port: Port | None = None,
        baud: int | None = None,
        **_: Any,
    ) -> None:
        raw = url.raw if url is not None else "serial:fd"
        super().__init__(raw)
        if url is not None:
            url.check_options(OPTIONS)
        q_baud = url.get_int("baud", DEFAULT_BAUD) if url is not None else DEFAULT_BAUD
        self.baud = baud or q_baud
        if self.baud <= 0:
            raise UrlError(f"{raw}: baud must be positive")
        self.max_packet_size = url.get_int("mtu", DEFAULT_MTU) if url is not None else DEFAULT_MTU
        if self.max_packet_size <= 0:
            raise UrlError(f"{raw}: mtu must be positive")
        self.rate_hint = self.baud / 10.0
        if port is None:
            assert url is not None
            if url.scheme == "serial":
                target = (url.host + url.path) if url.host else url.path
                if not target:
                    raise UrlError(f"{raw}: expected serial://DEVICE, e.g. serial:///dev/ttyUSB0")
            else:  # a pyserial URL: hand it over without our query options
                target = raw.split("?", 1)[0]
            port = PySerialPort(target, self.baud)
        self.port = port
        self._bucket = TokenBucket(self.rate_hint, burst=max(256.0, self.rate_hint / 50))
        self._buf = bytearray()
        self._pending: list[bytes] = []

    def _send(self, packet: bytes) -> None:
        data = frame(packet)
        self._bucket.wait(len(data))
        self.port.write(data)

    def write_raw(self, data: bytes) -> None:
        """Put bytes on the line unframed (tests inject noise with it)."""
        self.port.write(data)

    def _recv(self, timeout: float | None) -> bytes | None:
        if self._pending:
            return self._take()
        chunk = self.port.read_available(timeout)
        if chunk:
            self._buf += chunk
            *frames, rest = bytes(self._buf).split(b"\x00")
            self._buf = bytearray(rest[-_MAX_BUFFER:])
            self._pending = [f for f in frames if f]
        if self._pending:
            return self._take()
        return None

    def _take(self) -> bytes:
        return unframe(self._pending.pop(0))

    def _close(self) -> None:
        self.port.close()
