from __future__ import annotations

import pytest

from transports import PacketTooLarge, TransportClosed, UrlError, open_transport
from transports.base import Timeout


@pytest.mark.parametrize(
    "url, needle",
    [
        ("nowhere", "expected SCHEME://"),
        ("ftp://x", "unknown scheme 'ftp'"),
        ("udp://127.0.0.1", "expected udp://HOST:PORT"),
        ("udp://127.0.0.1:99999", "port must be a number"),
        ("udp://127.0.0.1:5000?mtu=x", "mtu='x' is not an integer"),
        ("virtual://a?loss=ge:1.7,3", "loss must be in [0, 1)"),
        ("virtual://a?loss=gauss:3", "bad loss spec"),
        ("can://virtual", "expected can://INTERFACE/CHANNEL"),
        ("serial://?baud=9600", "expected serial://DEVICE"),
    ],
)
def test_bad_urls_say_what_is_wrong(url: str, needle: str) -> None:
    with pytest.raises(UrlError) as e:
        open_transport(url, "recv")
    assert needle in str(e.value)


def test_close_is_idempotent_and_context_managed() -> None:
    with open_transport("virtual://ctx") as t:
        assert not t.closed
    assert t.closed
    t.close()
    with pytest.raises(TransportClosed):
        t.send(b"x")
    with pytest.raises(TransportClosed):
        t.recv(0)


@pytest.mark.parametrize("url", ["virtual://big?mtu=100", "can://virtual/big", "loop://?mtu=100"])
def test_oversized_packets_are_refused_not_truncated(url: str) -> None:
    with open_transport(url) as t:
        with pytest.raises(PacketTooLarge, match=f"exceeds max_packet_size {t.max_packet_size}"):
            t.send(bytes(t.max_packet_size + 1))
        assert t.stats.packets_sent == 0


def test_timeout_helper() -> None:
    assert Timeout(None).is_infinite and Timeout(None).left() is None
    t = Timeout(0)
    assert t.expired() and t.left() == 0
