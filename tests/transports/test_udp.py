from __future__ import annotations

import socket

import pytest

from transports import TransportInitError, TransportRecvError, TransportSendError, open_transport
from transports.udp import UdpTransport


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unicast_loopback_delivers_every_packet_in_order() -> None:
    port = _free_port()
    with (
        open_transport(f"udp://127.0.0.1:{port}", "recv") as rx,
        open_transport(f"udp://127.0.0.1:{port}", "send") as tx,
    ):
        sent = [i.to_bytes(4, "big") * (1 + i % 300) for i in range(2000)]
        got = []
        for p in sent:
            tx.send(p)
            while (q := rx.recv(0)) is not None:
                got.append(q)
        while len(got) < len(sent) and (q := rx.recv(1.0)) is not None:
            got.append(q)
        assert got == sent
        assert rx.stats.packets_received == 2000 and tx.stats.bytes_sent == sum(map(len, sent))


def test_multicast_on_loopback_with_ttl_zero() -> None:
    port = _free_port()
    group = "239.255.77.77"
    try:
        rx1 = open_transport(f"udp://{group}:{port}", "recv")
        rx2 = open_transport(f"udp://{group}:{port}", "recv")
    except OSError as e:
        pytest.skip(f"this machine cannot join IPv4 multicast groups: {e}")
    with rx1, rx2, open_transport(f"udp://{group}:{port}?ttl=0", "send") as tx:
        for i in range(50):
            tx.send(b"frame %d" % i)
        for rx in (rx1, rx2):
            got = [rx.recv(1.0) for _ in range(50)]
            assert got == [b"frame %d" % i for i in range(50)]


def test_recv_times_out() -> None:
    with open_transport(f"udp://127.0.0.1:{_free_port()}", "recv") as rx:
        assert rx.recv(0.05) is None


def test_a_send_the_kernel_refuses_is_a_send_error() -> None:
    """The socket fails under an open transport (its descriptor is closed): the send raises
    TransportSendError with the OSError as its cause, not an init error."""
    with open_transport(f"udp://127.0.0.1:{_free_port()}", "send") as tx:
        assert isinstance(tx, UdpTransport)
        tx.send(b"fine")
        tx.sock.close()
        with pytest.raises(TransportSendError, match=r"send failed \(Bad file descriptor\)") as e:
            tx.send(b"refused")
        assert not isinstance(e.value, TransportInitError)
        assert isinstance(e.value.__cause__, OSError)
        assert tx.stats.packets_sent == 1


def test_a_receive_the_kernel_refuses_is_a_recv_error() -> None:
    with open_transport(f"udp://127.0.0.1:{_free_port()}", "recv") as rx:
        assert isinstance(rx, UdpTransport)
        rx.sock.close()
        with pytest.raises(TransportRecvError, match="receive failed") as e:
            rx.recv(0)
        assert isinstance(e.value.__cause__, OSError)


def test_a_port_in_use_is_an_init_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        with pytest.raises(TransportInitError, match="cannot open UDP socket") as e:
            open_transport(f"udp://127.0.0.1:{port}", "recv")
        assert isinstance(e.value.__cause__, OSError)
