from __future__ import annotations

import pytest

from transports import (
    PacketTooLarge,
    TransportClosed,
    TransportError,
    TransportInitError,
    TransportRecvError,
    TransportSendError,
    TransportTimeout,
    TransportUnavailable,
    UrlError,
    open_transport,
)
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


@pytest.mark.parametrize(
    "url, message",
    [
        (
            "udp://127.0.0.1:5000?mtu=1400&reorder_ms=5",
            "unknown option 'reorder_ms'; accepted: mtu, ttl",
        ),
        (
            "serial:///dev/null?baud=9600&parity=E",
            "unknown option 'parity'; accepted: baud, give_up_s, mtu, reconnect",
        ),
        (
            "loop://?timeout=1",
            "unknown option 'timeout'; accepted: baud, give_up_s, mtu, reconnect",
        ),
        (
            "socket://127.0.0.1:9?logging=debug",
            "unknown option 'logging'; accepted: baud, give_up_s, mtu, reconnect",
        ),
        ("can://virtual/opt?hop_limit=0", "unknown option 'hop_limit'; accepted: bitrate, id"),
        (
            "can://udp_multicast/239.74.163.2?ttl=0",
            "unknown option 'ttl'; accepted: bitrate, hop_limit, id",
        ),
        (
            "virtual://opt?reorder_ms=5",
            "unknown option 'reorder_ms'; accepted: corrupt, delay_ms, duplicate, jitter_ms, "
            "loss, mtu, reorder, seed",
        ),
        ("virtual://opt?b=1&a=2", "unknown options 'a', 'b'; accepted: "),
    ],
)
def test_unknown_url_options_are_an_error_that_names_them(url: str, message: str) -> None:
    """A misspelt option is never ignored: the link would quietly run on a default."""
    with pytest.raises(UrlError) as e:
        open_transport(url, "send")
    assert str(e.value).startswith(f"{url}: {message}")
    assert "\n" not in str(e.value)


def test_the_exception_tree() -> None:
    """Each error is a TransportError and the builtin a caller would catch."""
    builtin = {
        UrlError: ValueError,
        PacketTooLarge: ValueError,
        TransportUnavailable: ImportError,
        TransportInitError: OSError,
        TransportSendError: OSError,
        TransportRecvError: OSError,
        TransportTimeout: TimeoutError,
        TransportClosed: ConnectionError,
    }
    for cls, base in builtin.items():
        assert issubclass(cls, TransportError) and issubclass(cls, base), cls
    assert issubclass(TransportTimeout, TransportSendError)
    assert not issubclass(TransportSendError, TransportInitError)


def test_a_bad_number_keeps_its_cause() -> None:
    with pytest.raises(UrlError, match=r"mtu='x' is not an integer") as e:
        open_transport("virtual://num?mtu=x")
    assert isinstance(e.value.__cause__, ValueError)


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
