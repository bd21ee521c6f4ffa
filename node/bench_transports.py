"""``bench transports``: packets per second through each transport, sender and receiver in
one process (a reader thread drains while the main thread sends)."""

from __future__ import annotations

import os
import socket
import threading
import time
import tty
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager

from transports import Transport, open_transport
from transports.serial import FdPort, SerialTransport

Pair = tuple[Transport, Transport]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def _udp() -> Iterator[Pair]:
    port = _free_udp_port()
    with (
        open_transport(f"udp://127.0.0.1:{port}", "recv") as rx,
        open_transport(f"udp://127.0.0.1:{port}?mtu=1400", "send") as tx,
    ):
        yield tx, rx


@contextmanager
def _pty() -> Iterator[Pair]:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    # a baud far above the data rate, so this measures the framing cost, not the pacing
    tx = open_transport(f"serial://{os.ttyname(slave)}?baud=1000000000&mtu=1400", "send")
    rx = SerialTransport(None, port=FdPort(master))
    try:
        yield tx, rx
    finally:
        tx.close()
        rx.close()
        os.close(slave)


@contextmanager
def _can() -> Iterator[Pair]:
    with (
        open_transport("can://virtual/bench", "recv") as rx,
        open_transport("can://virtual/bench", "send") as tx,
    ):
        yield tx, rx


@contextmanager
def _virtual() -> Iterator[Pair]:
    with open_transport("virtual://bench?mtu=1400") as tx, open_transport("virtual://bench") as rx:
        yield tx, rx


CASES: dict[str, Callable[[], AbstractContextManager[Pair]]] = {
    "udp": _udp,
    "serial": _pty,
    "can": _can,
    "virtual": _virtual,
}


def measure(name: str, size: int, n: int) -> dict[str, object]:
    with CASES[name]() as (tx, rx):
        got = 0
        done = threading.Event()

        def reader() -> None:
            nonlocal got
            while got < n:
                if rx.recv(2.0) is None:
                    break
                got += 1
            done.set()

        th = threading.Thread(target=reader, daemon=True)
        th.start()
        payload = bytes(range(256)) * (size // 256 + 1)
        payload = payload[:size]
        t0 = time.perf_counter()
        for _ in range(n):
            tx.send(payload)
        done.wait(30)
        dt = time.perf_counter() - t0
    return {
        "name": f"{name}-{size}",
        "transport": name,
        "bytes": size,
        "packets": n,
        "received": got,
        "packets_per_s": got / dt,
        "us_per_packet": dt / max(got, 1) * 1e6,
    }


def run_transport_bench(n: int = 5000) -> dict[str, object]:
    out = []
    for name in CASES:
        for size in (64, 1200):
            if name == "can" and size > 64:
                continue
            out.append(measure(name, size, n))
    return {"transports": out}
