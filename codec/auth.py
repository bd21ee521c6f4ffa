"""Optional packet authentication with a pre-shared key: a signed trailer (48-bit counter,
48-bit sender timestamp, truncated HMAC-SHA256 tag; layout in :mod:`codec.wire`), a
freshness check on the timestamp and a sliding anti-replay window on the counter.

What the receiver accepts, in order (the first failed check rejects the packet and changes
nothing):

1. **Tag.** ``HMAC-SHA256(key, packet + counter + timestamp)``: without the key nothing can
   be forged, so every later check is on values only a key holder could have written.
2. **Freshness.** The timestamp must lie within ``[now - MAX_AGE_S, now + MAX_AHEAD_S]`` of
   the receiver's wall clock. A recording older than that is refused whatever state the
   receiver has lost (a restart, an evicted window): a session is only accepted while it can
   be proved fresh.
3. **Window.** Per session id, the newest counter accepted and a bitmap of the ``WINDOW``
   counters below it: a counter already seen, or more than ``WINDOW`` behind, is a replay.
   The counter is the sender's full 48-bit packet count, never extended from the 16-bit
   header sequence, so no replay can pass for a packet ahead. A jump ahead that is not
   plausible for the time the sender's own timestamps say has passed is refused and does not
   move the window.
4. **Sessions.** At most ``max_sessions`` windows are kept, least recently used first to go,
   and only a window all of whose packets are already stale (so step 2 refuses any replay
   of them) is ever dropped. A new session that finds every window live is refused.

Clock assumption: sender and receiver wall clocks (``time.time``, NTP/chrony-disciplined)
agree within ``CLOCK_SKEW_S``, and neither steps backwards by more than that (a slewing NTP
client never steps). With clocks further apart every keyed packet is refused as stale; they
are counted, never half-used. Both ends take the clock as an argument (``clock``), so tests
run on virtual time; only the default reads the wall clock.

``forged`` counts packets without a valid tag (garbage included); ``replayed`` counts signed
packets refused by steps 2-4 (``stale`` is the part refused by the clock check alone).
"""

from __future__ import annotations

import hmac
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import NoReturn

from .errors import AuthError, ConfigError
from .wire import (
    MAX_COUNTER,
    SIGNED_OVERHEAD,
    TAG_SIZE,
    PacketHeader,
    SignedPacket,
)

__all__ = [
    "SIGNED_OVERHEAD",
    "TAG_SIZE",
    "AuthError",
    "Clock",
    "Signer",
    "Verifier",
    "load_key",
]

Clock = Callable[[], float]  # wall-clock seconds since the Unix epoch, as time.time

# How far the sender's and the receiver's wall clocks may disagree: NTP keeps hosts on a LAN
# within milliseconds and across the internet within tens; 1 s also covers a host whose NTP
# is down for a few hours (a quartz clock drifts ~20 ppm, 1.7 s a day).
CLOCK_SKEW_S = 1.0
# Longest a genuine packet may take from signing to the receiver's check: link delay,
# reordering and the receiver's own socket backlog. A data packet later than the playout
# margin (default 100 ms, rarely above 500) is useless anyway; a config packet is not.
MAX_DELAY_S = 1.0
# The freshness check: older than this (by the receiver's clock) is refused as a replay ...
MAX_AGE_S = CLOCK_SKEW_S + MAX_DELAY_S
# ... and a timestamp this far ahead can only be a sender clock out of the assumption.
MAX_AHEAD_S = CLOCK_SKEW_S
# Anti-replay window in packets: it must cover every packet that can still pass the clock
# check, i.e. MAX_AGE_S of the densest stream, or deep reordering is taken for replays
# (a 64-packet window rejected half of a stream at 800 packets/s with 0-200 ms of jitter).
# 2^14 covers MAX_AGE_S (2 s) at up to 8,192 packets/s, 10x the densest preset measured
# (~830 packets/s: `interactive` at 30 fps in 60-byte packets); at 2 kB a session it is cheap.
WINDOW = 1 << 14
# A counter may run ahead of the newest accepted by WINDOW (a burst, a loss gap) plus this
# rate times the time the sender's timestamps say has passed; more is refused without moving
# the window. A Python sender encodes ~2*10^4 packets/s; 10^5 leaves room for any link.
MAX_PACKET_RATE = 100_000
# Shorter keys than 128 bits are guessable; HMAC-SHA256 gains nothing past 64 bytes.
MIN_KEY = 16
# Windows kept: only a key holder's fresh session opens one and it is dropped only once
# stale, so this bounds the sessions started by genuine senders within MAX_AGE_S (a sender
# restart opens one); 64 windows are 128 kB.
MAX_SESSIONS = 64

_MASK = (1 << WINDOW) - 1


def load_key(path: str | Path) -> bytes:
    """The pre-shared key: the file's bytes (at least 16)."""
    p = Path(path)
    try:
        key = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read key file ({e.strerror})") from e
    key = key.strip()
    if len(key) < MIN_KEY:
        raise ConfigError(f"{p}: a key needs at least {MIN_KEY} bytes, found {len(key)}")
    return key


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.digest(key, body, "sha256")[:TAG_SIZE]


def _ms(clock: Clock) -> int:
    return int(clock() * 1000)


class Signer:
    """Signs every packet of one sender start: counter 0, 1, 2, ... and the clock's time.

    One Signer per sender: its counter is what the receivers' windows run on, so two Signers
    must never sign packets of the same session id."""

    def __init__(self, key: bytes, clock: Clock = time.time) -> None:
        self._key = key
        self._clock = clock
        self._counter = 0

    def sign(self, packet: bytes) -> bytes:
        if self._counter > MAX_COUNTER:
            raise AuthError("signing counter exhausted: restart the sender")
        unsigned = SignedPacket(packet, self._counter, _ms(self._clock), bytes(TAG_SIZE))
        self._counter += 1
        return replace(unsigned, tag=_tag(self._key, unsigned.body)).pack()


class _Window:
    __slots__ = ("last_ms", "newest", "newest_ms", "seen")

    def __init__(self, counter: int, sent_ms: int) -> None:
        self.newest = counter  # the highest counter accepted
        self.newest_ms = sent_ms  # its timestamp
        self.last_ms = sent_ms  # the latest timestamp accepted: stale after it, all are
        self.seen = 1  # bit i: counter newest - i accepted


class Verifier:
    """Checks tags, freshness and replays; keeps a bounded window per session."""

    def __init__(
        self, key: bytes, max_sessions: int = MAX_SESSIONS, clock: Clock = time.time
    ) -> None:
        self._key = key
        self._clock = clock
        self._windows: OrderedDict[int, _Window] = OrderedDict()  # least recently used first
        self.max_sessions = max_sessions
        self.forged = 0
        self.replayed = 0
        self.stale = 0

    def verify(self, data: bytes) -> bytes:
        """The plain packet, or :class:`AuthError`. Only a packet that passes every check
        moves a window, so neither forgeries nor replays can push one forward."""
        try:
            signed = SignedPacket.parse(data)
        except AuthError:
            self.forged += 1
            raise
        if not hmac.compare_digest(_tag(self._key, signed.body), signed.tag):
            self.forged += 1
            raise AuthError("bad authentication tag")
        try:
            session = PacketHeader.parse(signed.packet).session
        except ValueError as err:  # signed with our key, yet malformed: not for a window
            raise AuthError(f"signed packet with a bad header: {err}") from err
        now_ms = _ms(self._clock)
        age_ms = now_ms - signed.sent_ms
        if age_ms > MAX_AGE_S * 1000:
            self.stale += 1
            self._refuse(
                f"stale packet: signed {age_ms / 1000:.3f} s ago, more than {MAX_AGE_S:g} s "
                "(a replay, or clocks out of sync)"
            )
        if -age_ms > MAX_AHEAD_S * 1000:
            self.stale += 1
            self._refuse(
                f"packet from the future: signed {-age_ms / 1000:.3f} s ahead of this clock, "
                f"more than {MAX_AHEAD_S:g} s (clocks out of sync)"
            )
        counter, sent_ms = signed.counter, signed.sent_ms
        w = self._windows.get(session)
        if w is None:
            self._open(session, now_ms, _Window(counter, sent_ms))
            return signed.packet
        if counter > w.newest:
            jump = counter - w.newest
            elapsed_s = max(0, sent_ms - w.newest_ms) / 1000
            if jump > WINDOW + MAX_PACKET_RATE * elapsed_s:
                self._refuse(f"implausible counter jump of {jump} in {elapsed_s:.3f} s")
            w.seen = ((w.seen << jump) | 1) & _MASK if jump < WINDOW else 1
            w.newest, w.newest_ms = counter, sent_ms
        else:
            age = w.newest - counter
            if age >= WINDOW or (w.seen >> age) & 1:
                self._refuse("replayed packet")
            w.seen |= 1 << age
        w.last_ms = max(w.last_ms, sent_ms)
        self._windows.move_to_end(session)
        return signed.packet

    def _refuse(self, why: str) -> NoReturn:
        self.replayed += 1
        raise AuthError(why)

    def _open(self, session: int, now_ms: int, w: _Window) -> None:
        """Keep a new session's window, dropping the least recently used stale one if the
        table is full; refuse the session if every window is still live."""
        if len(self._windows) >= self.max_sessions:
            stale = next(
                (s for s, o in self._windows.items() if now_ms - o.last_ms > MAX_AGE_S * 1000),
                None,
            )
            if stale is None:
                self._refuse(f"new session refused: {len(self._windows)} sessions are live")
            del self._windows[stale]
        self._windows[session] = w

    @property
    def sessions(self) -> int:
        """Windows kept."""
        return len(self._windows)
