"""Optional packet authentication: a truncated HMAC-SHA256 tag with a pre-shared key, and a
sliding anti-replay window keyed by (session id, extended sequence number).

A signed packet is the plain packet (header ... CRC) followed by the first 8 bytes of
``HMAC-SHA256(key, packet)``. The receiver checks the tag before anything else, then the
window: a sequence number already seen, or more than 64 behind the newest of its session, is
a replay. Config packets are signed like data packets, so a forged config cannot open a take.
"""

from __future__ import annotations

import hmac
from pathlib import Path

from .errors import AuthError, ConfigError
from .wire import TAG_SIZE, PacketHeader, SignedPacket, extend_seq

__all__ = ["AuthError", "Signer", "Verifier", "load_key"]

# Anti-replay window in packets (RFC 4303's default is 32 or 64): reordering deeper than this
# many packets of one session is taken for a replay.
WINDOW = 64
# Shorter keys than 128 bits are guessable; HMAC-SHA256 gains nothing past 64 bytes.
MIN_KEY = 16
# Sessions whose windows are kept; a sender restart opens a new one.
MAX_SESSIONS = 16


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


def _tag(key: bytes, packet: bytes) -> bytes:
    return hmac.digest(key, packet, "sha256")[:TAG_SIZE]


class Signer:
    def __init__(self, key: bytes) -> None:
        self._key = key

    def sign(self, packet: bytes) -> bytes:
        return SignedPacket(packet, _tag(self._key, packet)).pack()


class Verifier:
    """Checks tags and replays; keeps a bounded window per session."""

    def __init__(self, key: bytes, max_sessions: int = MAX_SESSIONS) -> None:
        self._key = key
        self._state: dict[int, tuple[int, int]] = {}  # session -> (highest seq, seen bitmap)
        self.max_sessions = max_sessions
        self.forged = 0
        self.replayed = 0

    def verify(self, data: bytes) -> bytes:
        """The plain packet, or :class:`AuthError`. Only a packet that passes both checks
        moves the window, so forgeries cannot push it forward."""
        try:
            signed = SignedPacket.parse(data)
        except AuthError:
            self.forged += 1
            raise
        body = signed.body
        if not hmac.compare_digest(self._tag(body), signed.tag):
            self.forged += 1
            raise AuthError("bad authentication tag")
        try:
            head = PacketHeader.parse(body)
        except ValueError as err:  # signed with our key, yet malformed: not for this window
            raise AuthError(f"signed packet with a bad header: {err}") from err
        session, seq16 = head.session, head.seq
        last, seen = self._state.get(session, (None, 0))
        seq = extend_seq(last, seq16)
        if last is None:
            self._remember(session, seq, 1)
            return body
        if seq > last:
            shift = seq - last
            seen = ((seen << shift) | 1) & ((1 << WINDOW) - 1) if shift < WINDOW else 1
            self._remember(session, seq, seen)
            return body
        age = last - seq
        if age >= WINDOW or (seen >> age) & 1:
            self.replayed += 1
            raise AuthError("replayed packet")
        self._remember(session, last, seen | (1 << age))
        return body

    def _tag(self, body: bytes) -> bytes:
        return _tag(self._key, body)

    def _remember(self, session: int, seq: int, seen: int) -> None:
        self._state[session] = (seq, seen)
        if len(self._state) > self.max_sessions:
            self._state.pop(next(iter(self._state)))
