"""Serial framing over a real pseudo-terminal pair and over pyserial's loop://."""

from __future__ import annotations

import os
import random
import threading
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from transports import (
    TransportInitError,
    TransportRecvError,
    TransportSendError,
    TransportTimeout,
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
