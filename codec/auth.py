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

from .errors import CodecError, ConfigError
from .fragment import HEADER, extend_seq

TAG_SIZE = 8
WINDOW = 64
MIN_KEY = 16


class AuthError(CodecError, ValueError):
    """A packet without a valid tag, or a replay."""


def load_key(path: str | Path) -> bytes:
    """The pre-shared key: the file's bytes (at least 16)."""
    p = Path(path)
    try:
        key = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read key file ({e.strerror})") from None
    key = key.strip()
    if len(key) < MIN_KEY:
        raise ConfigError(f"{p}: a key needs at least {MIN_KEY} bytes, found {len(key)}")
    return key


class Signer:
    def __init__(self, key: bytes) -> None:
        self._key = key

    def sign(self, packet: bytes) -> bytes:
        return packet + hmac.digest(self._key, packet, "sha256")[:TAG_SIZE]


class Verifier:
    """Checks tags and replays; keeps a bounded window per session."""

    def __init__(self, key: bytes, max_sessions: int = 16) -> None:
        self._key = key
        self._state: dict[int, tuple[int, int]] = {}  # session -> (highest seq, seen bitmap)
        self.max_sessions = max_sessions
        self.forged = 0
        self.replayed = 0

    def verify(self, data: bytes) -> bytes:
        """The plain packet, or :class:`AuthError`. Only a packet that passes both checks
        moves the window, so forgeries cannot push it forward."""
        if len(data) < TAG_SIZE + HEADER.size:
            self.forged += 1
            raise AuthError("packet too short to carry a tag")
        body, tag = data[:-TAG_SIZE], data[-TAG_SIZE:]
        if not hmac.compare_digest(hmac.digest(self._key, body, "sha256")[:TAG_SIZE], tag):
            self.forged += 1
            raise AuthError("bad authentication tag")
        _, session, seq16, _, _ = HEADER.unpack_from(body)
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

    def _remember(self, session: int, seq: int, seen: int) -> None:
        self._state[session] = (seq, seen)
        if len(self._state) > self.max_sessions:
            self._state.pop(next(iter(self._state)))
