"""Serial framing over a real pseudo-terminal pair and over pyserial's loop://."""

from __future__ import annotations

import os
import random
import socket
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from transports import (
    Transport,
    TransportInitError,
    TransportRecvError,
    TransportSendError,
    TransportTimeout,
    UrlError,
    open_transport,
)
from transports.errors import MalformedFrame
from transports.serial import FdPort, PySerialPort, SerialTransport, frame, unframe


def test_frame_round_trip_and_rejections() -> None:
    rng = random.Random(0)
    for n in (1, 2, 253, 254, 255, 600):
        p = bytes(rng.randrange(256) for _ in range(n))
        f = frame(p)
        assert f[0] == 0 and f[-1] == 0 and b"\x00" not in f[1:-1]
        assert unframe(f[1:-1]) == p
    flipped = bytearray(frame(b"hello world")[1:-1])
    flipped[3] ^= 0x10
    with pytest.raises(MalformedFrame):
        unframe(bytes(flipped))
    with pytest.raises(MalformedFrame, match="short"):
        unframe(frame(b"")[1:-1])


def _pty() -> tuple[int, int, str]:
    """A raw pseudo-terminal: master fd, slave fd and the slave's device name."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    master, slave, name = _pty()
    yield master, name
    os.close(slave)


def _drain(
    rx: SerialTransport, got: list[bytes], limit: int | None, timeout: float
) -> threading.Thread:
    """A thread that appends received packets to ``got`` until ``limit`` or a quiet spell."""

    def reader() -> None:
        while limit is None or len(got) < limit:
            p = rx.recv(timeout)
            if p is None:
                return
            got.append(p)

    th = threading.Thread(target=reader)
    th.start()
    return th


def _packets(n: int, seed: int) -> list[bytes]:
    rng = random.Random(seed)
    return [rng.randbytes(rng.randrange(1, 200)) for _ in range(n)]


def test_ten_thousand_packets_over_a_pty(pty_pair: tuple[int, str]) -> None:
    master, name = pty_pair
    sent = _packets(10_000, 1)
    # pyserial opens the slave by name; the reader holds the master end
    tx = open_transport(f"serial://{name}?baud=8000000", "send")
    rx = SerialTransport(None, port=FdPort(master), baud=8_000_000)
    got: list[bytes] = []
    th = _drain(rx, got, limit=len(sent), timeout=5.0)
    for p in sent:
        tx.send(p)
    th.join(60)
    tx.close()
    rx.close()
    assert got == sent
    assert rx.stats.packets_malformed == 0


def _noisy_stream(tx: SerialTransport, sent: list[bytes], rng: random.Random) -> set[int]:
    """Send packets with garbage between frames and bit flips inside some; returns the
    indices of packets that went out intact."""
    intact = set()
    for i, p in enumerate(sent):
        if rng.random() < 0.2:
            tx.write_raw(rng.randbytes(rng.randrange(1, 40)))  # garbage between frames
        f = bytearray(frame(p))
        if rng.random() < 0.2:
            k = rng.randrange(len(f) - 1)
            f[k] ^= 1 << rng.randrange(8)  # a bit flip inside the frame
        else:
            intact.add(i)
        tx.write_raw(bytes(f))
    return intact


def test_noise_between_and_inside_frames_over_a_pty(pty_pair: tuple[int, str]) -> None:
    master, name = pty_pair
    sent = [b"pkt-%05d-" % i + bytes(range(i % 50)) for i in range(3000)]
    tx = open_transport(f"serial://{name}?baud=8000000", "send")
    assert isinstance(tx, SerialTransport)
    rx = SerialTransport(None, port=FdPort(master))
    got: list[bytes] = []
    th = _drain(rx, got, limit=None, timeout=1.0)
    intact = _noisy_stream(tx, sent, random.Random(7))
    tx.write_raw(b"\x00")
    th.join(60)
    tx.close()
    rx.close()
    want = [sent[i] for i in sorted(intact)]
    # every intact packet arrives, in order; nothing else does (CRC-32 rejects the flips)
    assert [g for g in got if g in set(want)] == want
    assert set(got) <= set(sent)
    assert len(got) == len(want)
    assert rx.stats.packets_malformed > 0


def test_loop_url_with_noise() -> None:
    tx = open_transport("loop://?baud=10000000")
    assert isinstance(tx, SerialTransport)
    sent = _packets(2000, 3)
    rng = random.Random(4)
    got: list[bytes] = []
    intact: set[int] = set()
    for start in range(0, len(sent), 20):  # loop:// buffers 4 KiB: drain as we go
        chunk = sent[start : start + 20]
        intact |= {start + i for i in _noisy_stream(tx, chunk, rng)}
        tx.write_raw(b"\x00")
        while (p := tx.recv(0.05)) is not None:
            got.append(p)
    tx.close()
    assert got == [sent[i] for i in sorted(intact)]


def test_a_write_on_a_pty_whose_other_side_is_gone_is_a_send_error() -> None:
    master, slave, name = _pty()
    tx = open_transport(f"serial://{name}?baud=8000000", "send")
    tx.send(b"while the line is up")
    os.close(master)
    os.close(slave)
    try:
        with pytest.raises(TransportSendError, match=f"{name}: serial write failed") as e:
            tx.send(b"after the other side closed")
        assert not isinstance(e.value, (TransportInitError, TransportTimeout))
        assert isinstance(e.value.__cause__, OSError)  # pyserial's SerialException
        assert tx.stats.packets_sent == 1
        with pytest.raises(TransportRecvError, match=f"{name}: serial read failed"):
            tx.recv(0.1)
    finally:
        tx.close()


def test_a_line_that_does_not_drain_is_a_send_timeout() -> None:
    """Nobody reads the PTY's other side, so its buffer fills and the write times out."""
    master, slave, name = _pty()
    tx = open_transport(f"serial://{name}?baud=8000000", "send")
    assert isinstance(tx, SerialTransport) and isinstance(tx.port, PySerialPort)
    tx.port.ser.write_timeout = 0.2  # the 5 s default, shortened for the test
    try:
        with pytest.raises(TransportTimeout, match=r"timed out after 0\.2 s") as e:
            for _ in range(100_000):  # a PTY buffers some kilobytes; 20 MB is far beyond
                tx.send(bytes(200))
        assert isinstance(e.value, TransportSendError)
    finally:
        tx.close()
        os.close(master)
        os.close(slave)


def test_a_missing_device_is_an_init_error(tmp_path: Path) -> None:
    with pytest.raises(TransportInitError, match="cannot open serial port") as e:
        open_transport(f"serial://{tmp_path}/ttyNONE", "send")
    assert e.value.__cause__ is not None


# -- socket:// reads, reconnects and give-ups (real PTYs and real TCP on loopback) ------------


class _TcpLine:
    """A TCP server on loopback playing the far end of a ``socket://`` link: each ``serve``
    accepts one connection, waits for the reader's hello byte (pyserial discards what arrives
    while it opens), writes ``data`` and, when asked, hangs up."""

    def __init__(self) -> None:
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.conns: list[socket.socket] = []

    def serve(self, data: bytes, hang_up: bool) -> threading.Thread:
        def run() -> None:
            c, _ = self.srv.accept()
            self.conns.append(c)
            c.settimeout(10)
            c.recv(1)
            c.sendall(data)
            if hang_up:
                c.close()

        th = threading.Thread(target=run, daemon=True)
        th.start()
        return th

    def close(self) -> None:
        for c in self.conns:
            c.close()
        self.srv.close()


@pytest.fixture
def tcp_line() -> Iterator[_TcpLine]:
    line = _TcpLine()
    yield line
    line.close()


def _recv_timed(rx: Transport, timeout: float) -> bytes | None:
    """``rx.recv(timeout)``, checking that it returns within its timeout (+ scheduling slack)."""
    t0 = time.monotonic()
    p = rx.recv(timeout)
    assert time.monotonic() - t0 < timeout + 0.15, "recv overran its timeout"
    return p


@pytest.mark.parametrize("junk_kind", ["random", "no-zeros"])
def test_a_megabyte_of_junk_on_socket_url_is_read_in_one_pass(
    junk_kind: str, tcp_line: _TcpLine
) -> None:
    """pyserial's socket:// was read one byte per call and the frame buffer copied each time:
    1 MB of junk before a packet took 10.8 s (random bytes) and 52 s (no zero bytes)."""
    junk = random.Random(0).randbytes(1 << 20)
    if junk_kind == "no-zeros":
        junk = junk.replace(b"\x00", b"\x01")
    tcp_line.serve(junk + frame(b"the packet after the junk"), hang_up=False)
    with open_transport(f"socket://127.0.0.1:{tcp_line.port}", "recv") as rx:
        assert isinstance(rx, SerialTransport)
        rx.write_raw(b"\x00")
        t0 = time.monotonic()
        got = None
        while got is None and time.monotonic() - t0 < 60:
            got = rx.recv(1.0)
        elapsed = time.monotonic() - t0
        assert got == b"the packet after the junk"
        assert elapsed < 2.0, f"1 MB of junk took {elapsed:.1f} s"
        assert rx.stats.packets_malformed >= 1


def test_a_tcp_disconnect_on_socket_url_is_reconnected_with_backoff(tcp_line: _TcpLine) -> None:
    """The far end hangs up after one packet and comes back: recv keeps returning within its
    timeout while the transport reopens in the background, then the next packet arrives."""
    tcp_line.serve(frame(b"before the hang-up"), hang_up=True)
    with open_transport(f"socket://127.0.0.1:{tcp_line.port}", "recv") as rx:
        assert isinstance(rx, SerialTransport) and rx.reconnect  # on by default for recv
        rx.write_raw(b"\x00")
        assert _recv_timed(rx, 5.0) == b"before the hang-up"
        assert _recv_timed(rx, 0.2) is None  # the hang-up is noticed, not raised
        assert rx.stats.disconnects == 1
        second = tcp_line.serve(frame(b"after the reconnect"), hang_up=False)
        got = None
        t0 = time.monotonic()
        while got is None and time.monotonic() - t0 < 10:
            if rx.stats.reconnects == 1 and rx.port is not None:
                rx.write_raw(b"\x00")  # the hello for the new connection
            got = _recv_timed(rx, 0.1)
        second.join(5)
        assert got == b"after the reconnect"
        assert rx.stats.reconnects == 1 and rx.stats.reconnect_attempts >= 1
        assert rx.stats.as_dict()["reconnects"] == 1


def test_without_reconnect_a_tcp_disconnect_is_a_recv_error(tcp_line: _TcpLine) -> None:
    tcp_line.serve(frame(b"only packet"), hang_up=True)
    with open_transport(f"socket://127.0.0.1:{tcp_line.port}?reconnect=0", "recv") as rx:
        assert isinstance(rx, SerialTransport) and not rx.reconnect
        rx.write_raw(b"\x00")
        assert rx.recv(5.0) == b"only packet"
        with pytest.raises(TransportRecvError, match="serial read failed"):
            for _ in range(50):
                rx.recv(0.1)


def _pty_behind_symlink(link: Path) -> tuple[int, int]:
    """A raw PTY whose slave ``link`` points at, as udev's /dev/serial/by-id names point at
    whichever ttyUSB a radio got: returns the master and slave fds."""
    master, slave, name = _pty()
    tmp = link.with_suffix(".new")
    tmp.symlink_to(name)
    tmp.replace(link)
    return master, slave


def test_a_pty_closed_under_a_reader_is_reopened_when_the_device_comes_back(
    tmp_path: Path,
) -> None:
    """Closing the PTY's other end makes the reader's reads fail (EIO): an unplugged USB radio.
    The transport reopens the same path with backoff; a new device behind it is picked up."""
    link = tmp_path / "radio"
    master, slave = _pty_behind_symlink(link)
    rx = open_transport(f"serial://{link}?baud=8000000", "recv")
    assert isinstance(rx, SerialTransport)
    try:
        os.write(master, frame(b"while plugged in"))
        assert _recv_timed(rx, 5.0) == b"while plugged in"
        os.close(master)  # unplugged: the device node goes away
        os.close(slave)
        for _ in range(5):  # the render loop keeps its rhythm while the link is down
            assert _recv_timed(rx, 0.1) is None
        assert rx.stats.disconnects == 1 and rx.stats.reconnects == 0
        assert rx.stats.reconnect_attempts >= 1
        master, slave = _pty_behind_symlink(link)  # plugged in again
        t0 = time.monotonic()
        while rx.stats.reconnects == 0 and time.monotonic() - t0 < 10:
            assert _recv_timed(rx, 0.1) is None
        assert rx.stats.reconnects == 1
        os.write(master, frame(b"after replugging"))
        assert _recv_timed(rx, 5.0) == b"after replugging"
    finally:
        rx.close()
        os.close(master)
        os.close(slave)


def test_a_serial_link_that_stays_down_gives_up_with_a_recv_error(tmp_path: Path) -> None:
    link = tmp_path / "radio"
    master, slave = _pty_behind_symlink(link)
    rx = open_transport(f"serial://{link}?give_up_s=0.6", "recv")
    try:
        os.close(master)
        os.close(slave)
        t0 = time.monotonic()
        with pytest.raises(TransportRecvError, match=r"gave up reconnecting after 0\.6 s"):
            while time.monotonic() - t0 < 10:
                _recv_timed(rx, 0.1)
        assert 0.6 <= time.monotonic() - t0 < 3.0
        assert rx.stats.reconnects == 0 and rx.stats.reconnect_attempts >= 2
        with pytest.raises(TransportRecvError, match="gave up"):  # and stays given up
            rx.recv(0)
    finally:
        rx.close()


def test_a_pty_master_whose_slave_closed_is_a_recv_error() -> None:
    """FdPort swallowed EIO and returned nothing, so recv spun until its timeout forever."""
    master, slave, _ = _pty()
    rx = SerialTransport(None, port=FdPort(master))
    try:
        os.close(slave)
        with pytest.raises(TransportRecvError, match="read failed"):
            rx.recv(0.5)
    finally:
        rx.close()


@pytest.mark.parametrize(
    "query, needle",
    [
        ("reconnect=2", "reconnect must be 0 or 1"),
        ("give_up_s=0", "give_up_s must be a positive number"),
    ],
)
def test_bad_reconnect_options_are_url_errors(query: str, needle: str) -> None:
    with pytest.raises(UrlError, match=needle):
        open_transport(f"loop://?{query}", "recv")
