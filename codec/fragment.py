"""The wire: packet header, fixed-size fragments, config segments. Every length is checked
before anything is read, and a packet that fails a check is rejected whole.

Packet (all integers little-endian)::

    0     1  version (bits 4-7, 1) | absent-redundancy mask (bits 2-3) | type (bits 0-1:
             1 DATA, 2 CONFIG). Mask bit i set: the fragments carry no redundancy for
             offset i (frame t + D_L was never captured: the stream ended first)
    1     4  session id (random per sender start)
    5     2  sequence number (the receiver extends it to 64 bits, RFC 3550 A.1)
    7     1  config generation
    8     1  DATA: number of fragments | CONFIG: segment index
    9     n  payload
    9+n   4  CRC-32 of bytes 0 .. 8+n

DATA payload: ``count`` fragments of the config's fixed fragment size::

    0  1  key id (index into the config's key layout)
    1  2  key time (frame index mod 65536; the receiver extends it)
    3  v  the key's three values (float32 or packed Gray-coded fixed point)
    .. r  per redundancy offset: the syndrome of the same key at frame t + D_L
          (ceil(m / 8) bytes) or, for the duplicate strategy, a copy of its values

CONFIG payload: config hash (4), segment count (1), then the segment's bytes.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from .errors import FragmentError

VERSION = 1
TYPE_DATA = 1
TYPE_CONFIG = 2
HEADER = struct.Struct("<BIHBB")
HEADER_SIZE = HEADER.size  # 9
CRC_SIZE = 4
OVERHEAD = HEADER_SIZE + CRC_SIZE
CONFIG_SEGMENT_HEAD = struct.Struct("<IB")


@dataclass(frozen=True)
class Packet:
    """A parsed packet; ``payload`` is the bytes between header and CRC."""

    kind: int
    absent: int
    session: int
    seq: int
    generation: int
    count: int
    payload: bytes


def build_packet(
    kind: int, session: int, seq: int, generation: int, count: int, payload: bytes, absent: int = 0
) -> bytes:
    head = HEADER.pack(
        (VERSION << 4) | ((absent & 3) << 2) | kind,
        session & 0xFFFFFFFF,
        seq & 0xFFFF,
        generation & 0xFF,
        count & 0xFF,
    )
    body = head + payload
    return body + zlib.crc32(body).to_bytes(CRC_SIZE, "little")


def parse_packet(data: bytes) -> Packet:
    """Parse and check a packet. Raises :class:`FragmentError` with a stable message."""
    if len(data) < OVERHEAD:
        raise FragmentError(f"packet length {len(data)} is less than {OVERHEAD} bytes")
    body, crc = data[:-CRC_SIZE], data[-CRC_SIZE:]
    if zlib.crc32(body).to_bytes(CRC_SIZE, "little") != crc:
        raise FragmentError("packet CRC mismatch")
    vt, session, seq, gen, count = HEADER.unpack_from(body)
    if vt >> 4 != VERSION:
        raise FragmentError(f"packet version {vt >> 4} is not supported (expected {VERSION})")
    kind = vt & 0x03
    if kind not in (TYPE_DATA, TYPE_CONFIG):
        raise FragmentError(f"unknown packet type {kind}")
    absent = (vt >> 2) & 0x03
    if kind == TYPE_CONFIG and absent:
        raise FragmentError("config packet with redundancy flags")
    return Packet(kind, absent, session, seq, gen, count, bytes(body[HEADER_SIZE:]))


def split_fragments(packet: Packet, fragment_size: int) -> list[bytes]:
    """The fragments of a DATA packet, checking that the payload holds exactly ``count``."""
    if packet.count == 0:
        raise FragmentError("data packet holds no fragments")
    want = packet.count * fragment_size
    if len(packet.payload) != want:
        raise FragmentError(
            f"data packet payload is {len(packet.payload)} bytes, expected {want} "
            f"({packet.count} fragments of {fragment_size})"
        )
    p = packet.payload
    return [p[i : i + fragment_size] for i in range(0, want, fragment_size)]


def config_segments(blob: bytes, config_hash: int, max_payload: int) -> list[bytes]:
    """Cut a serialised config into CONFIG payloads of at most ``max_payload`` bytes."""
    room = max_payload - CONFIG_SEGMENT_HEAD.size
    if room < 1:
        raise FragmentError(f"packets of {max_payload + OVERHEAD} bytes cannot carry a config")
    chunks = [blob[i : i + room] for i in range(0, len(blob), room)]
    if len(chunks) > 255:
        raise FragmentError(f"config needs {len(chunks)} segments; at most 255 fit")
    return [CONFIG_SEGMENT_HEAD.pack(config_hash, len(chunks)) + c for c in chunks]


def parse_config_segment(packet: Packet) -> tuple[int, int, int, bytes]:
    """``(config hash, segment index, segment count, bytes)`` of a CONFIG packet."""
    if len(packet.payload) < CONFIG_SEGMENT_HEAD.size + 1:
        raise FragmentError("config segment is truncated")
    h, n = CONFIG_SEGMENT_HEAD.unpack_from(packet.payload)
    if n == 0 or packet.count >= n:
        raise FragmentError(f"config segment {packet.count} of {n} is out of range")
    return h, packet.count, n, packet.payload[CONFIG_SEGMENT_HEAD.size :]


class ConfigAssembler:
    """Collects CONFIG segments until one config is complete (per session)."""

    def __init__(self) -> None:
        self._parts: dict[tuple[int, int], dict[int, bytes]] = {}

    def add(self, packet: Packet) -> tuple[int, bytes] | None:
        """Returns ``(config hash, blob)`` when the packet completes a config."""
        h, i, n, data = parse_config_segment(packet)
        key = (packet.session, h)
        parts = self._parts.setdefault(key, {})
        parts[i] = data
        if len(parts) == n:
            del self._parts[key]
            return h, b"".join(parts[k] for k in range(n))
        if len(self._parts) > 16:  # bounded: forget the oldest partial configs
            self._parts.pop(next(iter(self._parts)))
        return None


def extend_seq(last: int | None, seq16: int) -> int:
    """Extend a 16-bit sequence number to 64 bits relative to the last extended value."""
    if last is None:
        return seq16
    base = last & ~0xFFFF
    cand = base | seq16
    if cand - last > 0x8000:
        cand -= 0x10000
    elif last - cand > 0x8000:
        cand += 0x10000
    return cand


def extend_frame(ref: int, t16: int) -> int:
    """Extend a 16-bit key time to the frame index nearest to ``ref``."""
    return extend_seq(ref, t16)
