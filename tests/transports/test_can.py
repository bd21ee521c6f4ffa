from __future__ import annotations

import inspect
import os
import socket
from pathlib import Path

import can
import pytest
from can.interfaces.udp_multicast import UdpMulticastBus

from transports import TransportInitError, TransportRecvError, TransportSendError, open_transport
from transports.can import FD_SIZES, CanTransport, fd_size

#: the port python-can's udp_multicast bus uses when none is given (its ``port`` default)
UDP_MULTICAST_PORT = inspect.signature(UdpMulticastBus).parameters["port"].default


def test_fd_sizes() -> None:
    assert [fd_size(n) for n in (0, 8, 9, 13, 33, 49, 64)] == [0, 8, 12, 16, 48, 64, 64]
    with pytest.raises(ValueError):
        fd_size(65)
    assert FD_SIZES[-1] == 64


def _exchange(url_tx: str, url_rx: str, n: int = 300) -> None:
    with open_transport(url_rx, "recv") as rx, open_transport(url_tx, "send") as tx:
        sent = [bytes([i % 256]) * (1 + i % 64) for i in range(n)]
        got = []
        for p in sent:
            tx.send(p)
            q = rx.recv(1.0)
            assert q is not None
            got.append(q)
        assert got == sent  # exact lengths, despite the padding to valid FD sizes


def test_can_fd_over_python_can_virtual_bus() -> None:
    _exchange("can://virtual/mocap-test", "can://virtual/mocap-test")


def test_foreign_ids_are_ignored() -> None:
    with (
        open_transport("can://virtual/ids?id=5", "recv") as rx,
        open_transport("can://virtual/ids?id=6", "send") as other,
        open_transport("can://virtual/ids?id=5", "send") as tx,
    ):
        other.send(b"not for you")
        tx.send(b"for you")
        assert rx.recv(1.0) == b"for you"
        assert rx.stats.malformed["foreign-id"] == 1


def test_can_fd_over_udp_multicast_with_hop_limit_zero() -> None:
    pytest.importorskip("msgpack", reason="python-can[multicast] extra is not installed")
    url = "can://udp_multicast/239.74.163.2?hop_limit=0&id=77"
    try:
        _exchange(url, url, n=100)
    except OSError as e:
        pytest.skip(f"IPv4 multicast is not available here: {e}")


@pytest.mark.skipif(
    not Path("/sys/class/net/vcan0").exists(),
    reason="no vcan0 (modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0)",
)
def test_can_fd_over_socketcan_vcan0() -> None:
    if os.geteuid() != 0 and not os.access("/sys/class/net/vcan0", os.R_OK):
        pytest.skip("vcan0 is not accessible")
    _exchange("can://socketcan/vcan0", "can://socketcan/vcan0")


def test_a_send_the_bus_refuses_is_a_send_error() -> None:
    """python-can's CanOperationError (here: the bus was shut down under the transport) is
    translated to TransportSendError with the CanError as its cause."""
    with open_transport("can://virtual/refuses", "send") as tx:
        assert isinstance(tx, CanTransport)
        tx.bus.shutdown()
        with pytest.raises(TransportSendError, match="CAN send failed") as e:
            tx.send(b"x")
        assert not isinstance(e.value, TransportInitError)
        assert isinstance(e.value.__cause__, can.CanError)
        with pytest.raises(TransportRecvError, match="CAN receive failed"):
            tx.recv(0)


def test_a_non_msgpack_datagram_on_udp_multicast_is_counted_and_skipped() -> None:
    """python-can's udp_multicast bus raises CanOperationError("could not unpack received
    message") for any datagram that is not msgpack; that ended recv. It is now one malformed
    frame, and the packet after it arrives."""
    pytest.importorskip("msgpack", reason="python-can[multicast] extra is not installed")
    group = "239.74.163.3"
    url = f"can://udp_multicast/{group}?hop_limit=0&id=78"
    try:
        rx = open_transport(url, "recv")
    except OSError as e:
        pytest.skip(f"IPv4 multicast is not available here: {e}")
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)  # never leaves this host
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    try:
        with rx, open_transport(url, "send") as tx:
            for garbage in (b"\xc1 not msgpack", b"\x93\x01\x02\x03", bytes(200)):
                raw.sendto(garbage, (group, UDP_MULTICAST_PORT))
            tx.send(b"after the garbage")
            got = None
            for _ in range(20):
                got = rx.recv(0.5)
                if got is not None:
                    break
            assert got == b"after the garbage"
            assert rx.stats.malformed["undecodable"] == 3
    finally:
        raw.close()
