from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from transports import (
    TransportInitError,
    TransportRecvError,
    TransportSendError,
    UrlError,
    open_transport,
)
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


def _free_port6() -> int:
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.bind(("::1", 0))
        return int(s.getsockname()[1])


needs_ipv6 = pytest.mark.skipif(not socket.has_ipv6, reason="Python was built without IPv6")


@needs_ipv6
def test_ipv6_unicast_loopback() -> None:
    """``udp://[::1]:PORT`` was a UrlError ("cannot resolve host '::1'")."""
    try:
        port = _free_port6()
    except OSError as e:
        pytest.skip(f"no IPv6 loopback here: {e}")
    with (
        open_transport(f"udp://[::1]:{port}", "recv") as rx,
        open_transport(f"udp://[::1]:{port}?mtu=1400", "send") as tx,
    ):
        assert isinstance(rx, UdpTransport) and rx.family == socket.AF_INET6
        sent = [bytes([i]) * (1 + 7 * i) for i in range(200)]
        for p in sent:
            tx.send(p)
        assert [rx.recv(1.0) for _ in sent] == sent


@needs_ipv6
def test_ipv6_multicast_with_hop_limit_zero() -> None:
    """A site-local group (ff05::/16) with ttl=0, a hop limit of 0: nothing leaves the host.
    Interface- and link-local groups, which need an interface named, are a clear UrlError."""
    port = _free_port()
    for local in ("ff01::114", "ff02::114"):
        with pytest.raises(UrlError, match="needs an interface"):
            open_transport(f"udp://[{local}]:{port}", "recv")
    group = "ff05::114"
    try:
        rx = open_transport(f"udp://[{group}]:{port}", "recv")
        tx = open_transport(f"udp://[{group}]:{port}?ttl=0", "send")
    except OSError as e:
        pytest.skip(f"this machine cannot join IPv6 multicast groups: {e}")
    with rx, tx:
        for i in range(20):
            tx.send(b"frame %d" % i)
        got = [rx.recv(1.0) for _ in range(20)]
        if got[0] is None:
            pytest.skip("IPv6 multicast is not looped back on this machine")
        assert got == [b"frame %d" % i for i in range(20)]


def test_a_host_name_prefers_ipv4_and_a_bad_one_is_a_url_error() -> None:
    with open_transport(f"udp://localhost:{_free_port()}", "recv") as rx:
        assert isinstance(rx, UdpTransport) and rx.address[0] == "127.0.0.1"
    with pytest.raises(UrlError, match="cannot resolve host"):
        open_transport("udp://no-such-host.invalid:9000", "send")


@needs_ipv6
def test_recv_on_ipv6_loopback_from_the_command_line(tmp_path: Path) -> None:
    """``mocap-node recv --link udp://[::1]:PORT`` ended at once with "cannot resolve host"."""
    try:
        port = _free_port6()
    except OSError as e:
        pytest.skip(f"no IPv6 loopback here: {e}")
    stats, ready = tmp_path / "stats.json", tmp_path / "ready"
    args = ["recv", "--link", f"udp://[::1]:{port}", "--duration", "3", "--quiet"]
    rx = subprocess.Popen(
        [sys.executable, "-m", "node.cli", *args, "--stats-json", str(stats)]
        + ["--ready-file", str(ready)],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        t0 = time.monotonic()
        while not ready.exists() and rx.poll() is None and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        with open_transport(f"udp://[::1]:{port}", "send") as tx:
            for _ in range(20):
                tx.send(b"\x00not a mocap packet")
                time.sleep(0.02)
        _, err = rx.communicate(timeout=60)
    finally:
        rx.kill()
    assert rx.returncode == 0, err
    assert json.loads(stats.read_text())["packets_malformed"] >= 1
