"""Every wire structure: round trip, truncation at every length, every header bit flipped."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from codec.errors import AuthError, FragmentError
from codec.stream import StreamEncoder, preset
from codec.wire import (
    BLOB_OVERHEAD,
    MAX_CONFIG_JSON,
    PACKET_OVERHEAD,
    ConfigBlob,
    ConfigSegment,
    FragmentLayout,
    Fragments,
    Packet,
    PacketHeader,
    PacketType,
    SignedPacket,
    extend_frame,
    extend_seq,
)
from sim.synth import builtin_skeleton

LAYOUT = FragmentLayout(n_keys=31, value_bytes=6, n_offsets=2, redundancy_bytes=6)


def _fragments(n: int = 4, t: int = 0x1234) -> Fragments:
    rng = np.random.default_rng(n)
    return Fragments(
        np.arange(n, dtype=np.int64) * 7 % LAYOUT.n_keys,
        t,
        rng.integers(0, 256, (n, LAYOUT.value_bytes), dtype=np.uint8),
        rng.integers(0, 256, (LAYOUT.n_offsets, n, LAYOUT.redundancy_bytes), dtype=np.uint8),
    )


def _packet() -> bytes:
    head = PacketHeader(PacketType.DATA, 0x12345678, 7, 3, 4, absent=2)
    return Packet(head, _fragments().pack()).pack()


def test_packet_round_trip() -> None:
    data = _packet()
    pkt = Packet.parse(data)
    assert pkt.header == PacketHeader(PacketType.DATA, 0x12345678, 7, 3, 4, absent=2)
    assert (pkt.kind, pkt.session, pkt.seq, pkt.generation) == (PacketType.DATA, 0x12345678, 7, 3)
    assert bytes(pkt) == data and len(data) == PACKET_OVERHEAD + 4 * LAYOUT.size


def test_packet_truncated_at_every_length_and_every_bit_flipped() -> None:
    data = _packet()
    for n in range(len(data)):
        with pytest.raises(FragmentError):
            Packet.parse(data[:n])
    for i in range(len(data)):
        for bit in range(8):
            b = bytearray(data)
            b[i] ^= 1 << bit
            with pytest.raises(FragmentError):
                Packet.parse(bytes(b))


def test_header_rejects_other_versions_types_and_flags() -> None:
    good = PacketHeader(PacketType.CONFIG, 1, 2).pack()
    assert PacketHeader.parse(good).kind == PacketType.CONFIG
    for head, message in (
        (bytes([0x12]) + good[1:], "version 1 is not supported"),
        (bytes([0x32]) + good[1:], "version 3 is not supported"),
        (bytes([0x20]) + good[1:], "unknown packet type 0"),
        (bytes([0x2F]) + good[1:], "unknown packet type 15"),
        (good[:1] + b"\x01" + good[2:], "config packet with redundancy flags"),
    ):
        with pytest.raises(FragmentError, match=message):
            PacketHeader.parse(head)
    for n in range(len(good)):
        with pytest.raises(FragmentError, match=f"less than {len(good)} bytes"):
            PacketHeader.parse(good[:n])


def test_every_absent_mask_round_trips() -> None:
    """The mask is a byte: each of the eight offsets' flags, and all of them, survive."""
    for absent in (*(1 << i for i in range(8)), 0xFF):
        head = PacketHeader(PacketType.DATA, 9, 1, 0, 4, absent=absent)
        pkt = Packet.parse(Packet(head, _fragments().pack()).pack())
        assert pkt.header.absent == absent


def test_version_1_packet_refused_whole() -> None:
    """A packet in the old layout (9-byte header, the mask in byte 0's bits 2-3), with a
    valid CRC and at every truncation, is refused by its version, never misread."""
    body = (
        bytes([0x10 | (2 << 2) | 1])
        + (0x12345678).to_bytes(4, "little")
        + (7).to_bytes(2, "little")
        + bytes([3, 4])
        + _fragments().pack()
    )
    data = body + zlib.crc32(body).to_bytes(4, "little")
    with pytest.raises(FragmentError, match=r"packet version 1 is not supported \(expected 2\)"):
        Packet.parse(data)
    for n in range(1, 10):
        with pytest.raises(FragmentError, match="packet version 1 is not supported"):
            PacketHeader.parse(data[:n])


def test_fragments_round_trip_and_every_wrong_length() -> None:
    frags = _fragments(5)
    payload = frags.pack()
    back = Fragments.parse(payload, 5, LAYOUT)
    assert back.key_time == frags.key_time
    assert np.array_equal(back.key_ids, frags.key_ids)
    assert np.array_equal(back.values, frags.values)
    assert np.array_equal(back.redundancy, frags.redundancy)
    assert back.pack() == payload
    for n in range(len(payload)):
        with pytest.raises(FragmentError, match="data packet payload is"):
            Fragments.parse(payload[:n], 5, LAYOUT)
    with pytest.raises(FragmentError, match="no fragments"):
        Fragments.parse(b"", 0, LAYOUT)
    with pytest.raises(FragmentError, match="expected 105"):
        Fragments.parse(payload + b"\0", 5, LAYOUT)


def test_fragments_reject_foreign_or_repeated_key_ids_and_mixed_times() -> None:
    raw = bytearray(_fragments(3).pack())
    bad_id = bytearray(raw)
    bad_id[LAYOUT.size] = LAYOUT.n_keys  # second fragment's key id, one past the last
    with pytest.raises(FragmentError, match="key id out of range"):
        Fragments.parse(bytes(bad_id), 3, LAYOUT)
    mixed = bytearray(raw)
    mixed[2 * LAYOUT.size + 1] ^= 1  # third fragment's key time
    with pytest.raises(FragmentError, match="mixed key times"):
        Fragments.parse(bytes(mixed), 3, LAYOUT)
    twice = bytearray(raw)
    twice[2 * LAYOUT.size] = twice[0]  # third fragment's key id: the first's
    with pytest.raises(FragmentError, match="repeated key id"):
        Fragments.parse(bytes(twice), 3, LAYOUT)


def test_fragments_parse_as_the_plain_reading_of_their_bytes() -> None:
    """Random packets (counts, absent masks, layouts, a key time's high byte differing in
    one fragment): what ``Fragments.parse`` returns is what a plain reading of the bytes
    gives (fragment by fragment, absent slots as zeros), or the same refusal."""
    rng = np.random.default_rng(12)
    for case in range(400):
        lay = FragmentLayout(
            n_keys=int(rng.integers(1, 256)),
            value_bytes=int(rng.integers(1, 13)),
            n_offsets=int(rng.integers(0, 5)),
            redundancy_bytes=int(rng.integers(1, 13)),
        )
        absent = int(rng.integers(0, 1 << lay.n_offsets))
        present = lay.present(absent)
        size = lay.size_for(absent)
        count = int(rng.integers(1, min(lay.n_keys, 40) + 1))
        ids = rng.choice(lay.n_keys, count, replace=False)
        if case % 5 == 1 and count > 1:
            ids[-1] = ids[0]
        t = int(rng.integers(0, 1 << 16))
        body = rng.integers(0, 256, (count, size), dtype=np.uint8)
        body[:, 0], body[:, 1], body[:, 2] = ids, t & 0xFF, t >> 8
        if case % 7 == 3 and count > 1:
            body[-1, 2] ^= 0x40
        repeated = len(set(ids.tolist())) < count
        mixed = bool((body[:, 1:3] != body[0, 1:3]).any())
        if repeated or mixed:
            with pytest.raises(FragmentError, match="repeated key id" if repeated else "mixed"):
                Fragments.parse(body.tobytes(), count, lay, absent)
            continue
        f = Fragments.parse(body.tobytes(), count, lay, absent)
        assert f.key_ids.dtype == np.int64 and f.key_ids.tolist() == ids.tolist()
        assert f.key_time == t and f.absent == absent
        assert np.array_equal(f.values, body[:, 3 : 3 + lay.value_bytes])
        want = np.zeros((lay.n_offsets, count, lay.redundancy_bytes), dtype=np.uint8)
        lo = 3 + lay.value_bytes
        for i in present:
            want[i] = body[:, lo : lo + lay.redundancy_bytes]
            lo += lay.redundancy_bytes
        assert f.redundancy.flags.c_contiguous and np.array_equal(f.redundancy, want)
        assert f.pack() == body.tobytes()


def test_layout_sizes_and_limits() -> None:
    assert LAYOUT.size == 3 + 6 + 2 * 6
    assert LAYOUT.size_for(0b01) == 3 + 6 + 6  # an absent slot is left out
    assert LAYOUT.per_packet(64) == (64 - PACKET_OVERHEAD) // LAYOUT.size
    assert FragmentLayout(1, 1).per_packet(10_000) == 255  # the count is one byte
    for bad in ({"n_keys": 0}, {"n_keys": 257}, {"n_offsets": 9}, {"value_bytes": 0}):
        with pytest.raises(FragmentError):
            FragmentLayout(**{"n_keys": 4, "value_bytes": 6, **bad})


def test_config_segments_round_trip_through_packets() -> None:
    cfg = preset("default", builtin_skeleton(), max_packet_size=64)
    blob = cfg.to_bytes()
    segs = ConfigSegment.split(blob, cfg.config_hash, 64)
    assert len(segs) > 1 and all(s.count == len(segs) for s in segs)
    packets = [
        Packet(PacketHeader(PacketType.CONFIG, 5, i, 0, s.index), s.pack()).pack()
        for i, s in enumerate(segs)
    ]
    assert all(len(p) <= 64 for p in packets)
    back = [ConfigSegment.parse(Packet.parse(p)) for p in packets]
    assert back == segs
    assert b"".join(s.data for s in back) == blob
    # the encoder's carousel is exactly this
    enc = StreamEncoder(cfg, session_id=5)
    got = [ConfigSegment.parse(Packet.parse(p)) for p in enc.config_packets()]
    assert got == segs


def test_config_segment_checks() -> None:
    seg = ConfigSegment(0xDEADBEEF, 2, 3, b"abc").pack()
    for n in range(6):
        with pytest.raises(FragmentError, match="truncated"):
            ConfigSegment.parse(Packet(PacketHeader(PacketType.CONFIG, 1, 0, 0, 2), seg[:n]))
    for index, count in ((3, 3), (0, 0)):
        payload = ConfigSegment(1, 0, count, b"x").pack()
        with pytest.raises(FragmentError, match="out of range"):
            ConfigSegment.parse(Packet(PacketHeader(PacketType.CONFIG, 1, 0, 0, index), payload))
    with pytest.raises(FragmentError, match="cannot carry a config"):
        ConfigSegment.split(b"x" * 10, 1, PACKET_OVERHEAD + 5)
    with pytest.raises(FragmentError, match="at most 255"):
        ConfigSegment.split(b"x" * 256, 1, PACKET_OVERHEAD + 6)


def test_config_blob_round_trip_truncation_and_flips() -> None:
    data = ConfigBlob(b'{"a": 1}').pack()
    assert ConfigBlob.parse(data).json == b'{"a": 1}'
    for n in range(len(data)):
        with pytest.raises(FragmentError):
            ConfigBlob.parse(data[:n])
    for i in range(len(data)):
        b = bytearray(data)
        b[i] ^= 0x40
        with pytest.raises(FragmentError):
            ConfigBlob.parse(bytes(b))
    assert len(data) == BLOB_OVERHEAD + len(zlib.compress(b'{"a": 1}', 9))  # head, body, CRC


def test_config_blob_inflation_is_bounded() -> None:
    bomb = ConfigBlob(b" " * (MAX_CONFIG_JSON + 1)).pack()
    assert len(bomb) < 2000  # a kilobyte on the wire ...
    with pytest.raises(FragmentError, match="inflates past"):
        ConfigBlob.parse(bomb)  # ... is refused, not inflated to a megabyte and more
    assert len(ConfigBlob.parse(ConfigBlob(b" " * MAX_CONFIG_JSON).pack()).json) == MAX_CONFIG_JSON


def test_signed_packet_split() -> None:
    data = _packet() + b"T" * 8
    sp = SignedPacket.parse(data)
    assert sp.body == _packet() and sp.tag == b"T" * 8 and bytes(sp) == data
    for n in range(9 + 8):
        with pytest.raises(AuthError, match="too short"):
            SignedPacket.parse(data[:n])


def test_sequence_extension_across_the_wrap() -> None:
    assert extend_seq(None, 5) == 5
    assert extend_seq(0xFFFE, 1) == 0x10001
    assert extend_seq(0x10001, 0xFFFF) == 0xFFFF
    assert extend_seq(0x30000 + 100, 50) == 0x30000 + 50
    assert extend_frame(70_000, 70_010 & 0xFFFF) == 70_010
    assert extend_frame(65_530, 3) == 65_539
