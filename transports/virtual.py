"""An in-process link that loses, delays, reorders, duplicates and corrupts packets.

``virtual://NAME?loss=SPEC&seed=N&delay_ms=D&jitter_ms=J&reorder=P&duplicate=P&corrupt=P&mtu=M``

Any number of endpoints can attach to one NAME; a packet sent by one endpoint reaches every
other endpoint (not itself), after passing the link model of :mod:`sim.channel`, applied once
per sent packet so every receiver sees the same loss pattern. SPEC is the simulator's loss
spec (``ge:0.74,35``, ``bernoulli:0.1``, ``trace:FILE``, ``none``). A packet held back by
``reorder`` arrives the link model's fixed 20 ms late. Any option not in the URL above is an
error. Channels are kept in a module-level table under a lock, like python-can's virtual bus.
"""

from __future__ import annotations

import heapq
import threading
import time
from typing import Any

from sim.channel import ChannelSpecError, Impairments, LinkModel, parse_loss

from .base import ParsedUrl, Transport
from .errors import UrlError

#: options that configure the channel's link model (the last configured endpoint wins;
#: ``seed`` alone does not reconfigure it)
LINK_OPTIONS = ("loss", "delay_ms", "jitter_ms", "reorder", "duplicate", "corrupt")
OPTIONS = (*LINK_OPTIONS, "seed", "mtu")

_lock = threading.Lock()


class _Channel:
    def __init__(self, link: LinkModel) -> None:
        self.link = link
        self.endpoints: list[VirtualTransport] = []


_channels: dict[str, _Channel] = {}


def open_channels() -> list[str]:
    """Names of channels that still have endpoints (tests check for leaks)."""
    with _lock:
        return [n for n, c in _channels.items() if c.endpoints]


class VirtualTransport(Transport):
    def __init__(self, url: ParsedUrl, mode: str, **_: Any) -> None:
        super().__init__(url.raw)
        self.name = url.host + url.path
        if not self.name:
            raise UrlError(f"{url.raw}: expected virtual://NAME")
        url.check_options(OPTIONS)
        self.max_packet_size = url.get_int("mtu", 1200)
        if self.max_packet_size <= 0:
            raise UrlError(f"{url.raw}: mtu must be positive")
        try:
            seed = url.get_int("seed", 0)
            loss = parse_loss(url.query.get("loss", "none"), seed)
            imp = Impairments(
                delay_ms=url.get_float("delay_ms", 0.0),
                jitter_ms=url.get_float("jitter_ms", 0.0),
                reorder=url.get_float("reorder", 0.0),
                duplicate=url.get_float("duplicate", 0.0),
                corrupt=url.get_float("corrupt", 0.0),
            )
        except ChannelSpecError as e:
            raise UrlError(f"{url.raw}: {e}") from e
        configured = any(k in url.query for k in LINK_OPTIONS)
        self._queue: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._cond = threading.Condition()
        with _lock:
            ch = _channels.get(self.name)
            if ch is None or not ch.endpoints:
                ch = _Channel(LinkModel(loss, imp, seed))
                _channels[self.name] = ch
            elif configured:
                ch.link = LinkModel(loss, imp, seed)  # the last configured endpoint wins
            ch.endpoints.append(self)
            self._channel = ch

    @property
    def link(self) -> LinkModel:
        return self._channel.link

    def _deliver(self, t: float, data: bytes) -> None:
        with self._cond:
            self._seq += 1
            heapq.heappush(self._queue, (t, self._seq, data))
            self._cond.notify()

    def _send(self, packet: bytes) -> None:
        now = time.monotonic()
        with _lock:
            out = self._channel.link.apply(packet, now)
            peers = [e for e in self._channel.endpoints if e is not self]
        for t, data in out:
            for peer in peers:
                peer._deliver(t, data)

    def _recv(self, timeout: float | None) -> bytes | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                now = time.monotonic()
                if self._queue and self._queue[0][0] <= now:
                    return heapq.heappop(self._queue)[2]
                wait = None if deadline is None else deadline - now
                if self._queue:
                    due = self._queue[0][0] - now
                    wait = due if wait is None else min(wait, due)
                if wait is not None and wait <= 0:
                    return None
                self._cond.wait(wait)

    def _close(self) -> None:
        # (None: its __init__ refused the URL, and __del__ may run at any allocation, even
        # one made while _lock is held: a refused endpoint must not take the lock)
        ch = getattr(self, "_channel", None)
        if ch is None:
            return
        with _lock:
            if self in ch.endpoints:
                ch.endpoints.remove(self)
