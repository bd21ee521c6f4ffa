"""Every on-the-wire structure, each a small frozen value with ``parse`` and ``pack``.

This is the only module that touches packet bytes. Every ``parse`` checks every length
before it reads a field and raises :class:`~codec.errors.FragmentError` (or
:class:`~codec.errors.AuthError` for tags) with a stable message; a structure that fails a
check is rejected whole, never half-used (aiortc's ``RtpPacket`` is the model).

Packet (all integers little-endian)::

    0     1  version (bits 4-7, 2) | type (bits 0-3: 1 DATA, 2 CONFIG, 3 FEC, 4 LEAD_IN)
    1     1  absent-redundancy mask: bit i set, the fragments carry no redundancy for
             offset i, and its slot is left out of every fragment (DATA: frame t + D_L
             was never captured, the stream ended first; LEAD_IN: D_L < j, below); DATA
             and LEAD_IN only
    2     4  session id (random per sender start)
    6     2  sequence number (the receiver extends it to 64 bits, RFC 3550 A.1)
    8     1  config generation
    9     1  DATA: number of fragments | CONFIG: segment index
    10    n  payload
    10+n  4  CRC-32 of bytes 0 .. 9+n

Version 1 (a two-bit mask in bits 2-3 of byte 0, so at most two offsets) is refused with
``packet version 1 is not supported (expected 2)``: a v1 sender's fragments cannot be
laid out the same way anyway, since a v2 config may carry up to eight offsets.

With a pre-shared key (``--key``) the packet above is followed by a signed trailer
(:class:`SignedPacket`); without one nothing follows the CRC::

    14+n  6  counter: the sender's packet count, 48 bits, one per signed packet (the full
             number: the receiver's replay window never extends the 16-bit sequence)
    20+n  6  timestamp: the sender's wall clock when it signed, ms since the Unix epoch,
             48 bits (until the year 10889)
    26+n  8  HMAC-SHA256(key, bytes 0 .. 25+n) truncated: packet, counter and timestamp

DATA payload: ``count`` fragments of the config's fixed :class:`FragmentLayout`::

    0  1  key id (index into the config's key layout)
    1  2  key time (frame index mod the largest multiple of D_I under 65536; extended by
          the receiver)
    3  v  the key's three values (float32 or packed Gray-coded fixed point)
    .. r  per redundancy offset not flagged absent: the syndrome of the same key at frame
          t + D_L (ceil(m / 8) bytes) or, for the duplicate strategy, a copy of its values

LEAD_IN payload (:class:`LeadIn`): the redundancy of frames that no frame carries, since
frame D_L - j's carrier, frame -j, lies before the stream. A sender puts them out in the
ticks its lead leaves idle before the first block, on the schedule's own send times for
frame -j (1 <= j <= the config's largest offset), so a session's first frames are as well
protected as the rest, at the bytes the stream's end leaves out (its absent slots)::

    0  2  j: the packet stands for frame -j
    2  1  first key id; the packet holds keys first .. first + count - 1
    3  .. per key, per redundancy offset not flagged absent (the offsets below j are):
          the syndrome or copy of the key at frame D_L - j

With trailing offsets (D_L < 0: frame t carries the redundancy of frame t - |D_L|, sent after
its data) no frame before the stream is needed, but the last frames' redundancy rides with
frames after its end: the same payload then stands for frame t >= the stream's length (bytes
0-1: its key time, as a DATA packet's) and carries the redundancy of frames t + D_L (a lead-out).

FEC payload (:class:`FecShare`, the ``fec`` strategy; the header's count and mask bytes
hold a 16-bit number, :func:`fec_last_frames`: 0, but in the stream's last block the number
of its frames the sender captured, 1..D_I, after which the stream ends): one parity share
of an interleaving block's data packets (zfec, :mod:`codec.stream.fec`)::

    0  2  key time of the block's first frame (a multiple of D_I)
    2  2  parity index within the block
    4  s  the share (the config's share size: its largest DATA payload)

CONFIG payload (:class:`ConfigSegment`): config hash (4), segment count (1), then the
segment's bytes; the segments joined are a :class:`ConfigBlob`::

    0  4  magic b"MCFG"
    4  1  blob version (2: a config carries up to eight offsets and its syndrome code)
    5  4  n, length of the body
    9  n  zlib-compressed JSON of the stream config
  9+n  4  CRC-32 of bytes 0 .. 8+n
"""

from __future__ import annotations

import enum
import struct
import zlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from .errors import AuthError, FragmentError

VERSION = 2


class PacketType(enum.IntEnum):
    DATA = 1
    CONFIG = 2
    FEC = 3  # a parity share of the fec strategy
    LEAD_IN = 4  # redundancy of a session's first frames, ahead of them (the Fragments docs)


HEADER = struct.Struct("<BBIHBB")  # version|type, absent mask, session, seq, generation, count
CRC = struct.Struct("<I")
PACKET_OVERHEAD = HEADER.size + CRC.size  # 14: what every packet costs beside its payload
MAX_COUNT = 0xFF  # the count / segment index byte
MAX_REDUNDANCY_OFFSETS = 8  # the absent mask is one byte
TAG_SIZE = 8  # truncated HMAC-SHA256: 64 bits, as MAVLink v2's signature (48) and SRTP's (80)
# The signed trailer's counter and timestamp: 48 bits each, MAVLink v2's timestamp width;
# a counter at 10^5 packets/s lasts 89 years, a ms timestamp 8,800 years.
COUNTER_SIZE = 6
STAMP_SIZE = 6
MAX_COUNTER = (1 << (8 * COUNTER_SIZE)) - 1
MAX_STAMP_MS = (1 << (8 * STAMP_SIZE)) - 1
SIGNED_OVERHEAD = COUNTER_SIZE + STAMP_SIZE + TAG_SIZE  # 20: what a key adds to a packet

KEY_HEAD = struct.Struct("<BH")  # key id, key time mod 2^16
MAX_KEYS = 0x100  # key ids are one byte

SEGMENT_HEAD = struct.Struct("<IB")  # config hash, segment count
BLOB_MAGIC = b"MCFG"
BLOB_VERSION = 2
BLOB_HEAD = struct.Struct("<4sBI")  # magic, version, body length
BLOB_OVERHEAD = BLOB_HEAD.size + CRC.size  # 13
# A config's JSON is a few kB for a 31-joint skeleton and ~40 kB for a 250-joint one; 1 MiB
# bounds what one blob may inflate to (a zip bomb of 255 segments would otherwise cost GBs).
MAX_CONFIG_JSON = 1 << 20


def _crc(data: bytes) -> bytes:
    return CRC.pack(zlib.crc32(data))


# -- packets ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PacketHeader:
    """The 10 bytes in front of every packet's payload."""

    kind: PacketType
    session: int
    seq: int  # 16 bits on the wire
    generation: int = 0
    count: int = 0  # DATA, LEAD_IN: fragments; CONFIG: segment index
    absent: int = 0  # DATA, LEAD_IN: offsets whose redundancy the fragments do not carry

    @classmethod
    def parse(cls, data: bytes) -> PacketHeader:
        """The header at the start of ``data`` (a packet with or without its CRC)."""
        # the version first: a v1 header is a byte shorter, and must read as a v1 header
        if len(data) and data[0] >> 4 != VERSION:
            raise FragmentError(
                f"packet version {data[0] >> 4} is not supported (expected {VERSION})"
            )
        if len(data) < HEADER.size:
            raise FragmentError(f"packet length {len(data)} is less than {HEADER.size} bytes")
        vt, absent, session, seq, gen, count = HEADER.unpack_from(data)
        try:
            kind = PacketType(vt & 0x0F)
        except ValueError as err:
            raise FragmentError(f"unknown packet type {vt & 0x0F}") from err
        if kind == PacketType.CONFIG and absent:
            raise FragmentError("config packet with redundancy flags")
        return cls(kind, session, seq, gen, count, absent)

    def pack(self) -> bytes:
        return HEADER.pack(
            (VERSION << 4) | int(self.kind),
            self.absent & 0xFF,
            self.session & 0xFFFFFFFF,
            self.seq & 0xFFFF,
            self.generation & 0xFF,
            self.count & MAX_COUNT,
        )


@dataclass(frozen=True)
class Packet:
    """A whole packet: header, payload and (implicitly) its CRC."""

    header: PacketHeader
    payload: bytes

    @classmethod
    def parse(cls, data: bytes) -> Packet:
        """Check length, CRC, version and type; the payload is the bytes between header and
        CRC."""
        if len(data) < PACKET_OVERHEAD:
            raise FragmentError(f"packet length {len(data)} is less than {PACKET_OVERHEAD} bytes")
        body = data[: -CRC.size]
        if _crc(body) != data[-CRC.size :]:
            raise FragmentError("packet CRC mismatch")
        return cls(PacketHeader.parse(body), bytes(body[HEADER.size :]))

    def pack(self) -> bytes:
        body = self.header.pack() + self.payload
        return body + _crc(body)

    __bytes__ = pack

    # the header's fields, read through: receivers ask these of every packet
    @property
    def kind(self) -> PacketType:
        return self.header.kind

    @property
    def session(self) -> int:
        return self.header.session

    @property
    def seq(self) -> int:
        return self.header.seq

    @property
    def generation(self) -> int:
        return self.header.generation


# -- fragments ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class FragmentLayout:
    """The fixed size of one key's fragment, given by the stream config.

    ``n_keys`` bounds the key ids; ``value_bytes`` holds a key's three values;
    ``redundancy_bytes`` is one offset's slot (a syndrome or a copy). A slot flagged absent
    in the packet header is left out.
    """

    n_keys: int
    value_bytes: int
    n_offsets: int = 0
    redundancy_bytes: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.n_keys <= MAX_KEYS:
            raise FragmentError(f"a stream carries 1 to {MAX_KEYS} keys, got {self.n_keys}")
        if not 0 <= self.n_offsets <= MAX_REDUNDANCY_OFFSETS:
            raise FragmentError(
                f"fragments carry 0 to {MAX_REDUNDANCY_OFFSETS} redundancy slots, "
                f"got {self.n_offsets}"
            )
        if self.value_bytes < 1 or self.redundancy_bytes < 0:
            raise FragmentError("fragment field sizes must be positive")

    def check_absent(self, absent: int) -> list[int]:
        """:meth:`present`, for a mask read off the wire: one that flags an offset the
        stream does not have is refused."""
        if absent >> self.n_offsets:
            raise FragmentError(
                f"absent mask {absent:#04x} flags offsets the stream does not have "
                f"({self.n_offsets})"
            )
        return self.present(absent)

    def present(self, absent: int = 0) -> list[int]:
        """The offsets whose slots a fragment holds under the header's ``absent`` mask."""
        return [i for i in range(self.n_offsets) if not absent >> i & 1]

    def size_for(self, absent: int = 0) -> int:
        """One fragment's bytes under the header's ``absent`` mask."""
        return KEY_HEAD.size + self.value_bytes + len(self.present(absent)) * self.redundancy_bytes

    @cached_property
    def size(self) -> int:
        """A fragment with every slot (a DATA packet before the stream's end)."""
        return self.size_for(0)

    def per_packet(self, max_packet_size: int) -> int:
        """How many fragments fit in a packet of ``max_packet_size`` bytes."""
        return min(MAX_COUNT, (max_packet_size - PACKET_OVERHEAD) // self.size)


@dataclass(frozen=True, eq=False)
class Fragments:
    """The fragments of one DATA packet, as arrays (one numpy view per packet rather than an
    object per key: the receive path parses every packet of every frame).

    All fragments of a packet belong to one frame, so they share ``key_time``. Slots of
    offsets flagged ``absent`` are not on the wire; here they read as zeros.
    """

    key_ids: NDArray[np.int64]  # (n,)
    key_time: int  # frame index mod 2^16
    values: NDArray[np.uint8]  # (n, value_bytes)
    redundancy: NDArray[np.uint8]  # (n_offsets, n, redundancy_bytes)
    absent: int = 0  # the header's mask: the offsets whose slots are left out

    @classmethod
    def parse(
        cls, payload: bytes, count: int, layout: FragmentLayout, absent: int = 0
    ) -> Fragments:
        """``count`` fragments of ``layout`` from a packet's payload, whose header flags the
        slots in ``absent`` as left out."""
        if count == 0:
            raise FragmentError("data packet holds no fragments")
        present = layout.check_absent(absent)
        vb, rb = layout.value_bytes, layout.redundancy_bytes
        size = KEY_HEAD.size + vb + len(present) * rb
        want = count * size
        if len(payload) != want:
            raise FragmentError(
                f"data packet payload is {len(payload)} bytes, expected {want} "
                f"({count} fragments of {size})"
            )
        raw = np.frombuffer(payload, dtype=np.uint8).reshape(count, size)
        # (few numpy calls, each over the packet's bytes: the receiver parses every packet,
        # ~10 a frame for `live`'s 256-byte packets)
        ids = raw[:, 0]
        id_list = ids.tolist()
        if max(id_list) >= layout.n_keys:
            raise FragmentError(f"key id out of range (the stream has {layout.n_keys} keys)")
        if count > 1 and len(set(id_list)) < count:
            raise FragmentError("repeated key id in one data packet")
        if count > 1 and raw[:, 1:3].tobytes() != raw[0, 1:3].tobytes() * count:
            raise FragmentError("mixed key times in one data packet")
        t16 = int(raw[0, 1]) | int(raw[0, 2]) << 8
        lo = KEY_HEAD.size + vb
        n_off = layout.n_offsets
        if len(present) == n_off:  # every slot on the wire: one copy, offset-major
            red = raw[:, lo : lo + n_off * rb].reshape(count, n_off, rb).transpose(1, 0, 2).copy()
        else:
            red = np.zeros((n_off, count, rb), dtype=np.uint8)
            for i in present:
                red[i] = raw[:, lo : lo + rb]
                lo += rb
        values = raw[:, KEY_HEAD.size : KEY_HEAD.size + vb]
        return cls(ids.astype(np.int64), t16, values, red, absent)

    def pack(self) -> bytes:
        n = len(self.key_ids)
        head = np.empty((n, KEY_HEAD.size), dtype=np.uint8)
        head[:, 0] = self.key_ids
        head[:, 1] = self.key_time & 0xFF
        head[:, 2] = (self.key_time >> 8) & 0xFF
        slots = [r for i, r in enumerate(self.redundancy) if not self.absent >> i & 1]
        parts = [head, self.values, *slots]
        return np.concatenate(parts, axis=1).tobytes()

    __bytes__ = pack


LEAD_HEAD = struct.Struct("<HB")  # j (the frame -j), first key id


@dataclass(frozen=True, eq=False)
class LeadIn:
    """One LEAD_IN packet's payload: the redundancy that frame ``-j`` (before the stream)
    carries for keys ``first .. first + n - 1`` of frames ``D_L - j``. Its fields read as
    :class:`Fragments`' do (``key_ids``, ``redundancy``; ``key_time`` is ``j``)."""

    key_time: int  # j
    first: int
    redundancy: NDArray[np.uint8]  # (n_offsets, n, redundancy_bytes); absent slots zeros
    absent: int = 0

    @property
    def key_ids(self) -> NDArray[np.int64]:
        return np.arange(self.first, self.first + self.redundancy.shape[1], dtype=np.int64)

    @classmethod
    def parse(cls, payload: bytes, count: int, layout: FragmentLayout, absent: int) -> LeadIn:
        """A LEAD_IN payload of ``count`` keys of ``layout`` under the header's mask."""
        if count == 0:
            raise FragmentError("lead-in packet holds no keys")
        present = layout.check_absent(absent)
        rb = layout.redundancy_bytes
        want = LEAD_HEAD.size + count * len(present) * rb
        if len(payload) != want:
            raise FragmentError(
                f"lead-in packet payload is {len(payload)} bytes, expected {want} "
                f"({count} keys of {len(present)} slots)"
            )
        j, first = LEAD_HEAD.unpack_from(payload)
        if first + count > layout.n_keys:
            raise FragmentError(f"key id out of range (the stream has {layout.n_keys} keys)")
        raw = np.frombuffer(payload, dtype=np.uint8, offset=LEAD_HEAD.size)
        raw = raw.reshape(count, len(present) * rb)
        red = np.zeros((layout.n_offsets, count, rb), dtype=np.uint8)
        for n, i in enumerate(present):
            red[i] = raw[:, n * rb : (n + 1) * rb]
        return cls(j, first, red, absent)

    def pack(self) -> bytes:
        n = self.redundancy.shape[1]
        slots = [r for i, r in enumerate(self.redundancy) if not self.absent >> i & 1]
        body = np.concatenate(slots, axis=1) if slots else np.zeros((n, 0), np.uint8)
        return LEAD_HEAD.pack(self.key_time & 0xFFFF, self.first & 0xFF) + body.tobytes()

    __bytes__ = pack


# -- parity shares (the fec strategy) ---------------------------------------------------
def fec_last_frames(header: PacketHeader) -> int:
    """A FEC packet's mark of the stream's last block: its frames, or 0 (count, then the
    mask byte as the high byte: a block of a 300-frame window can end a stream)."""
    return header.count | header.absent << 8


def fec_mark(frames: int) -> tuple[int, int]:
    """(count, mask) of a FEC packet's header that mark the last block of ``frames``."""
    if not 0 <= frames <= 0xFFFF:
        raise FragmentError(f"a fec block of {frames} frames cannot be marked")
    return frames & MAX_COUNT, frames >> 8


FEC_HEAD = struct.Struct("<HH")  # block key time, parity index


@dataclass(frozen=True)
class FecShare:
    """One FEC packet's payload: parity share ``index`` of the block whose first frame has
    key time ``block_time``. Sizes come from the stream config (:mod:`codec.stream.fec`)."""

    block_time: int  # key time of the block's first frame
    index: int
    data: bytes

    @classmethod
    def parse(cls, payload: bytes, share_size: int, n_parity: int) -> FecShare:
        want = FEC_HEAD.size + share_size
        if len(payload) != want:
            raise FragmentError(f"fec packet payload is {len(payload)} bytes, expected {want}")
        block_time, index = FEC_HEAD.unpack_from(payload)
        if index >= n_parity:
            raise FragmentError(
                f"fec parity index {index} is out of range (a block has {n_parity})"
            )
        return cls(block_time, index, bytes(payload[FEC_HEAD.size :]))

    def pack(self) -> bytes:
        return FEC_HEAD.pack(self.block_time & 0xFFFF, self.index & 0xFFFF) + self.data

    __bytes__ = pack


# -- config ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ConfigSegment:
    """One CONFIG packet's payload: a slice of a :class:`ConfigBlob`."""

    config_hash: int
    index: int  # carried in the packet header's count byte
    count: int
    data: bytes

    @classmethod
    def parse(cls, packet: Packet) -> ConfigSegment:
        p = packet.payload
        if len(p) < SEGMENT_HEAD.size + 1:
            raise FragmentError("config segment is truncated")
        h, n = SEGMENT_HEAD.unpack_from(p)
        index = packet.header.count
        if n == 0 or index >= n:
            raise FragmentError(f"config segment {index} of {n} is out of range")
        return cls(h, index, n, p[SEGMENT_HEAD.size :])

    def pack(self) -> bytes:
        """The CONFIG payload (the index goes in the packet header)."""
        return SEGMENT_HEAD.pack(self.config_hash, self.count) + self.data

    __bytes__ = pack

    @staticmethod
    def split(blob: bytes, config_hash: int, max_packet_size: int) -> list[ConfigSegment]:
        """Cut a serialised config into segments that fit packets of ``max_packet_size``."""
        room = max_packet_size - PACKET_OVERHEAD - SEGMENT_HEAD.size
        if room < 1:
            raise FragmentError(f"packets of {max_packet_size} bytes cannot carry a config")
        chunks = [blob[i : i + room] for i in range(0, len(blob), room)]
        if len(chunks) > MAX_COUNT:
            raise FragmentError(f"config needs {len(chunks)} segments; at most {MAX_COUNT} fit")
        return [ConfigSegment(config_hash, i, len(chunks), c) for i, c in enumerate(chunks)]


@dataclass(frozen=True)
class ConfigBlob:
    """A serialised stream config: versioned, compressed JSON with a CRC."""

    json: bytes  # the uncompressed JSON text

    @classmethod
    def parse(cls, data: bytes) -> ConfigBlob:
        if len(data) < BLOB_OVERHEAD:
            raise FragmentError(f"config blob of {len(data)} bytes is truncated")
        magic, version, n = BLOB_HEAD.unpack_from(data)
        if magic != BLOB_MAGIC:
            raise FragmentError("config blob has a bad magic number")
        if _crc(data[: -CRC.size]) != data[-CRC.size :]:
            raise FragmentError("config blob CRC mismatch")
        if version != BLOB_VERSION:
            raise FragmentError(f"config blob version {version} is not supported")
        if BLOB_OVERHEAD + n != len(data):
            raise FragmentError("config blob length field disagrees with its size")
        inflate = zlib.decompressobj()
        try:
            text = inflate.decompress(data[BLOB_HEAD.size : BLOB_HEAD.size + n], MAX_CONFIG_JSON)
        except zlib.error as err:
            raise FragmentError(f"config blob does not decompress: {err}") from err
        if inflate.unconsumed_tail or not inflate.eof:
            raise FragmentError(
                f"config blob inflates past {MAX_CONFIG_JSON} bytes or is incomplete"
            )
        return cls(text)

    def pack(self) -> bytes:
        body = zlib.compress(self.json, 9)
        blob = BLOB_HEAD.pack(BLOB_MAGIC, BLOB_VERSION, len(body)) + body
        return blob + _crc(blob)

    __bytes__ = pack


# -- authentication -------------------------------------------------------------------------
@dataclass(frozen=True)
class SignedPacket:
    """A packet with its signed trailer: counter, timestamp and truncated HMAC tag
    (computing and checking the tag and the counter is :mod:`codec.auth`'s job; this only
    splits and joins the bytes)."""

    packet: bytes  # the plain packet, header ... CRC
    counter: int  # 48 bits
    sent_ms: int  # 48 bits
    tag: bytes

    def __post_init__(self) -> None:
        if not 0 <= self.counter <= MAX_COUNTER:
            raise AuthError(f"signed packet counter {self.counter} is out of 48-bit range")
        if not 0 <= self.sent_ms <= MAX_STAMP_MS:
            raise AuthError(f"signed packet timestamp {self.sent_ms} is out of 48-bit range")
        if len(self.tag) != TAG_SIZE:
            raise AuthError(f"a tag is {TAG_SIZE} bytes, got {len(self.tag)}")

    @classmethod
    def parse(cls, data: bytes) -> SignedPacket:
        need = PACKET_OVERHEAD + SIGNED_OVERHEAD
        if len(data) < need:
            raise AuthError(
                f"packet too short to carry a tag: {len(data)} bytes, a signed packet has "
                f"at least {need}"
            )
        at = len(data) - SIGNED_OVERHEAD
        counter = int.from_bytes(data[at : at + COUNTER_SIZE], "little")
        at += COUNTER_SIZE
        sent_ms = int.from_bytes(data[at : at + STAMP_SIZE], "little")
        return cls(bytes(data[:-SIGNED_OVERHEAD]), counter, sent_ms, bytes(data[-TAG_SIZE:]))

    @property
    def body(self) -> bytes:
        """What the tag covers: the packet, the counter and the timestamp."""
        return (
            self.packet
            + self.counter.to_bytes(COUNTER_SIZE, "little")
            + self.sent_ms.to_bytes(STAMP_SIZE, "little")
        )

    def pack(self) -> bytes:
        return self.body + self.tag

    __bytes__ = pack


# -- sequence arithmetic --------------------------------------------------------------------
KEY_TIME_SPAN = 1 << 16  # the key time field's range, and the sequence number's


def extend_seq(last: int | None, seq16: int) -> int:
    """Extend a 16-bit sequence number to 64 bits relative to the last extended value
    (RFC 3550 A.1)."""
    return seq16 if last is None else extend_frame(last, seq16)


def key_time_modulus(window: int) -> int:
    """Key times count frames modulo the largest multiple of the interleaving window that
    fits the 16-bit field, so a receiver that knows a key time only modulo that (a late
    join, a clock set again) still knows each frame's place in its block, and so its send
    time (the schedule repeats every window)."""
    w = max(1, window)
    return (KEY_TIME_SPAN // w) * w


def extend_frame(ref: int, key_time: int, modulus: int = KEY_TIME_SPAN) -> int:
    """Extend a key time (frame index mod ``modulus``) to the frame index nearest ``ref``."""
    cand = ref - (ref % modulus) + key_time
    if cand - ref > modulus // 2:
        cand -= modulus
    elif ref - cand > modulus // 2:
        cand += modulus
    return cand
