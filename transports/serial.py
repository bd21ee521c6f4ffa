"""Serial links (radio modems, UARTs, PTYs) through pyserial, COBS-framed.

URL forms: ``serial://DEVICE?baud=115200`` (``serial:///dev/ttyUSB0?baud=57600``), or any
pyserial URL such as ``loop://`` and ``socket://HOST:PORT``, with the same options:

``baud=N``        line rate (default 115200); the writer paces itself to ``baud / 10`` bytes/s
``mtu=N``         largest packet (default 250)
``reconnect=0|1`` reopen the port when it fails (default 1 when receiving from ``serial://``
                  or ``socket://``, 0 when sending and for ``loop://``)
``give_up_s=S``   with ``reconnect=1``, how long the link may stay down before the transport
                  gives up (default ``RECONNECT_GIVE_UP_S``, 60 s)

No other option is accepted, and pyserial's own URL options are not passed through.

Reconnecting: a read that fails (a PTY whose other side closed: EIO; a USB radio unplugged; a
TCP peer that hung up) closes the port and reopens the same path or address in a background
thread, waiting ``RECONNECT_FIRST_DELAY_S`` before the first attempt and doubling the wait up
to ``RECONNECT_MAX_DELAY_S``. Meanwhile ``recv(timeout)`` returns ``None`` within its timeout,
as on a quiet line, so a render loop keeps its rhythm; ``send`` raises
:class:`~transports.errors.TransportSendError` (the packet is lost, like any on a lossy link).
A path that comes back (udev's ``/dev/serial/by-id`` link, a restarted TCP server) is picked
up; bytes of a frame cut by the failure are dropped. ``stats`` counts ``disconnects``,
``reconnect_attempts`` and ``reconnects``. After ``give_up_s`` without success every ``recv``
raises :class:`~transports.errors.TransportRecvError` ("gave up reconnecting"), and the
receiver ends its take cleanly.

A frame on the wire is ``0x00 COBS(packet + CRC-32) 0x00``. The reader splits the byte stream at
zeros; a frame that fails COBS decoding, is too short or fails its CRC is dropped and counted,
and reading resumes at the next delimiter, so noise can never swallow the frame after it.
The writer paces itself with a token bucket at ``baud / 10`` bytes per second (8N1), so it
never queues more than the line carries: a PTY or USB adapter would otherwise accept bytes far
faster than the radio behind it sends them.

A write the port refuses (a PTY whose other side is gone, an unplugged adapter) raises
:class:`~transports.errors.TransportSendError`, one that does not drain within the write
timeout :class:`~transports.errors.TransportTimeout`; without ``reconnect`` a failing read
raises :class:`~transports.errors.TransportRecvError` at once.

Reads take what is waiting, up to ``READ_CHUNK`` bytes, in one call, and only new bytes are
searched for delimiters, so junk on the line costs linear time; a run longer than
``MAX_FRAME_BYTES`` without a delimiter is dropped as one ``overlong`` frame.
"""

from __future__ import annotations

import functools
import os
import select
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

from . import cobs
from .base import RECV, ParsedUrl, Transport
from .errors import (
    MalformedFrame,
    TransportError,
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
OPTIONS = ("baud", "mtu", "reconnect", "give_up_s")
#: most bytes taken from the port in one read (whatever is waiting, up to this)
READ_CHUNK = 1 << 16
#: longest frame kept while waiting for its delimiter: 64 KiB is far above any MTU's frame
#: (COBS adds a byte per 254); a longer run is junk and is dropped, not buffered
MAX_FRAME_BYTES = 1 << 16
#: wait before the first reopen of a failed port (a replugged USB adapter takes ~0.1-1 s)
RECONNECT_FIRST_DELAY_S = 0.1
#: longest wait between reopen attempts: the wait doubles up to this, so a link that comes
#: back is found within 2 s while a dead one costs one attempt every 2 s
RECONNECT_MAX_DELAY_S = 2.0
#: how long a link may stay down before the transport gives up and recv raises
RECONNECT_GIVE_UP_S = 60.0
_CRC_LEN = 4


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
        """What is waiting, up to READ_CHUNK bytes, in one call (pyserial's read with timeout 0
        returns what the port holds, without waiting); waits at most ``timeout`` for data."""
        fd = self._fileno()
        self.ser.timeout = 0
        if fd is not None:
            ready, _, _ = select.select([fd], [], [], timeout)
            if not ready:
                return b""
            return bytes(self.ser.read(READ_CHUNK))  # EOF or EIO raise SerialException
        # no descriptor to wait on (loop://): block for one byte, then take the rest
        self.ser.timeout = timeout
        try:
            first = bytes(self.ser.read(1))
        finally:
            self.ser.timeout = 0
        return first + bytes(self.ser.read(READ_CHUNK)) if first else b""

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
            data = os.read(self.fd, READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as e:  # EIO: the other side of the PTY is closed
            raise TransportRecvError(f"fd {self.fd}: read failed ({e.strerror})") from e
        if not data:  # end of file: a pipe or socket whose writer is gone
            raise TransportRecvError(f"fd {self.fd}: read failed (end of file)")
        return data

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
    """COBS-framed packets over a pyserial port or a raw descriptor; see the module docstring
    for the URL options, reconnecting included."""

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
        self._open_port: Callable[[], Port] | None = None
        if port is None:
            assert url is not None
            if url.scheme == "serial":
                target = (url.host + url.path) if url.host else url.path
                if not target:
                    raise UrlError(f"{raw}: expected serial://DEVICE, e.g. serial:///dev/ttyUSB0")
            else:  # a pyserial URL: hand it over without our query options
                target = raw.split("?", 1)[0]
            self._open_port = functools.partial(PySerialPort, target, self.baud)
            port = self._open_port()
        #: the open port; None while the link is down and being reopened
        self.port: Port | None = port
        default = int(mode == RECV and url is not None and url.scheme in ("serial", "socket"))
        flag = url.get_int("reconnect", default) if url is not None else 0
        if flag not in (0, 1):
            raise UrlError(f"{raw}: reconnect must be 0 or 1")
        if flag and self._open_port is None:
            raise UrlError(f"{raw}: reconnect needs a port opened from a URL")
        #: reopen the port when it fails (see the module docstring)
        self.reconnect = bool(flag)
        #: seconds the link may stay down before recv raises TransportRecvError
        self.give_up_s = url.get_float("give_up_s", RECONNECT_GIVE_UP_S) if url is not None else 0.0
        if not 0 < self.give_up_s < float("inf") and url is not None:
            raise UrlError(f"{raw}: give_up_s must be a positive number of seconds")
        self._bucket = TokenBucket(self.rate_hint, burst=max(256.0, self.rate_hint / 50))
        self._buf = bytearray()
        self._overlong = False
        # frames split off the byte stream, not yet returned; None marks an overlong one
        self._pending: deque[bytes | None] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._up = threading.Event()
        self._up.set()
        self._reopener: threading.Thread | None = None
        self._gave_up: str | None = None

    # -- sending ----------------------------------------------------------------------------
    def _send(self, packet: bytes) -> None:
        data = frame(packet)
        self._bucket.wait(len(data))
        self._write(data)

    def write_raw(self, data: bytes) -> None:
        """Put bytes on the line unframed (tests inject noise with it)."""
        self._write(data)

    def _write(self, data: bytes) -> None:
        port = self.port
        if port is None:
            raise TransportSendError(self._down_message())
        try:
            port.write(data)
        except TransportTimeout:
            raise
        except TransportSendError:
            if self.reconnect:
                self._link_failed(port)
            raise

    # -- receiving --------------------------------------------------------------------------
    def _recv(self, timeout: float | None) -> bytes | None:
        if self._pending:
            return self._take()
        port = self.port
        if port is None:  # down: wait for the reopener, never longer than the caller allows
            if self._gave_up is not None:
                raise TransportRecvError(self._gave_up)
            self._up.wait(timeout)
            if self._gave_up is not None:
                raise TransportRecvError(self._gave_up)
            return None
        try:
            chunk = port.read_available(timeout)
        except TransportRecvError:
            if not self.reconnect:
                raise
            self._link_failed(port)
            return None
        if chunk:
            self._split(chunk)
        if self._pending:
            return self._take()
        return None

    def _split(self, chunk: bytes) -> None:
        """Queue the frames ``chunk`` completes; only the new bytes are searched."""
        parts = chunk.split(b"\x00")
        self._extend(parts[0])
        if len(parts) == 1:
            return  # no delimiter yet: the frame goes on
        self._end_frame()
        for part in parts[1:-1]:
            if len(part) > MAX_FRAME_BYTES:
                self._pending.append(None)
            elif part:
                self._pending.append(part)
        self._extend(parts[-1])

    def _extend(self, data: bytes) -> None:
        if self._overlong or not data:
            return
        if len(self._buf) + len(data) > MAX_FRAME_BYTES:
            self._buf.clear()
            self._overlong = True  # drop the rest of this run up to its delimiter
            return
        self._buf += data

    def _end_frame(self) -> None:
        if self._overlong:
            self._pending.append(None)
        elif self._buf:
            self._pending.append(bytes(self._buf))
        self._buf.clear()
        self._overlong = False

    def _take(self) -> bytes:
        raw = self._pending.popleft()
        if raw is None:
            raise MalformedFrame("overlong")
        return unframe(raw)

    # -- reconnecting -----------------------------------------------------------------------
    def _down_message(self) -> str:
        if self._gave_up is not None:
            return self._gave_up
        return f"{self.url}: the link is down, reconnecting"

    def _link_failed(self, port: Port) -> None:
        """Close the failed ``port`` and start reopening it in the background (once)."""
        with self._lock:
            if self.port is not port or self._closed:
                return
            self.port = None
            self._up.clear()
            self.stats.disconnects += 1
            self._buf.clear()
            self._overlong = False
            self._pending.clear()
            th = threading.Thread(target=self._reopen_loop, name=f"reopen {self.url}", daemon=True)
            self._reopener = th
        try:
            port.close()
        except Exception:
            pass  # the port already failed; closing it is best effort
        th.start()

    def _reopen_loop(self) -> None:
        assert self._open_port is not None
        down_since = time.monotonic()
        delay = RECONNECT_FIRST_DELAY_S
        last = "no attempt yet"
        while not self._stop.wait(delay):
            if time.monotonic() - down_since >= self.give_up_s:
                self._gave_up = (
                    f"{self.url}: gave up reconnecting after {self.give_up_s:g} s "
                    f"({self.stats.reconnect_attempts} attempts; last: {last})"
                )
                self._up.set()  # wake a waiting recv so it raises at once
                return
            self.stats.reconnect_attempts += 1
            try:
                port = self._open_port()
            except TransportError as e:
                last = str(e)
                delay = min(2 * delay, RECONNECT_MAX_DELAY_S)
                continue
            with self._lock:
                if not self._closed:
                    self.port = port
                    self.stats.reconnects += 1
                    self._up.set()
                    return
            port.close()  # the transport was closed while the reopen was under way
            return

    def _close(self) -> None:
        self._stop.set()
        self._up.set()
        with self._lock:
            port, self.port = self.port, None
        if port is not None:
            port.close()
