"""The ``fec`` strategy: packet-level erasure coding over the interleaving window (zfec).

The honest baseline for the syndromes at the packet level: the DATA packets of one
interleaving block (``D_I`` frames, ``packets_per_frame`` each) are the systematic shares of a
Reed-Solomon erasure code (zfec, as used by Tahoe-LAFS), and ``P`` parity shares
(``fec_parity`` percent of them) go out as FEC packets spread over the block's send period,
so the delay is the interleaver's alone. A block whose shares are more than 256 is cut into
groups (share ``j`` in group ``j mod G``: consecutive packets fall in different groups, so a
burst is spread over them). As soon as a group holds ``k`` of its shares the receiver
rebuilds its missing DATA packets and pushes them through the decoder like received ones;
a group that never does keeps what arrived, and the rest is interpolated as usual.

Shares are the DATA payloads padded with zeros to the largest one; a share's place in the
block (its index ``j``) is its frame's send position times ``packets_per_frame`` plus its
part, both known to the receiver from the packet's key time and first key id.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, FragmentError
from ..wire import (
    FEC_HEAD,
    PACKET_OVERHEAD,
    FecShare,
    Packet,
    PacketHeader,
    PacketType,
    extend_frame,
    fec_last_frames,
)

if TYPE_CHECKING:
    from .config import StreamConfig

MAX_SHARES = 256  # zfec's m: shares of one group
#: shares (data and parity) of one block: bounds what the receiver keeps per block
#: (2,048 x a 1,200-byte share is 2.4 MB) and the work of decoding it
MAX_BLOCK_SHARES = 2048
MAX_PARITY_PERCENT = 400
#: blocks whose shares the receiver keeps at once: the one playing, the one arriving, and
#: one each side for stragglers, at least; more where the latency and the playout margin
#: hold more blocks in flight, as KEPT_BYTES allows (FecReceiver); a spoofed block time
#: evicts only the oldest
MAX_BLOCKS_KEPT = 4
#: what the kept blocks may hold at most, when more than MAX_BLOCKS_KEPT are in flight
#: (four of the largest blocks a config can have, 2,048 shares of 3,840 bytes, hold 31 MB)
KEPT_BYTES = 32 << 20


@dataclass(frozen=True)
class FecLayout:
    """Where each share of a block lives, for one stream config."""

    window: int
    packets_per_frame: int
    keys_per_packet: int
    n_keys: int
    fragment_size: int
    parity_percent: int

    @classmethod
    def of(cls, config: StreamConfig) -> FecLayout:
        return cls(
            config.schedule.window,
            config.packets_per_frame,
            config.keys_per_packet,
            config.n_keys,
            config.fragment_size,
            config.fec_parity,
        )

    def __post_init__(self) -> None:
        if not 1 <= self.parity_percent <= MAX_PARITY_PERCENT:
            raise ConfigError(
                f"fec_parity must be in [1, {MAX_PARITY_PERCENT}] percent, got "
                f"{self.parity_percent}"
            )
        if self.n_data + self.n_parity > MAX_BLOCK_SHARES:
            raise ConfigError(
                f"a fec block of {self.n_data} data and {self.n_parity} parity packets exceeds "
                f"{MAX_BLOCK_SHARES} shares: shorten the window or the parity"
            )

    @property
    def n_data(self) -> int:
        return self.window * self.packets_per_frame

    @property
    def n_parity(self) -> int:
        return -(-self.n_data * self.parity_percent // 100)

    @property
    def share_size(self) -> int:
        """The largest DATA payload: a frame's first packet."""
        return self.count(0) * self.fragment_size

    @property
    def parity_packet_size(self) -> int:
        return PACKET_OVERHEAD + FEC_HEAD.size + self.share_size

    @cached_property
    def groups(self) -> int:
        g = 1
        while -(-self.n_data // g) + -(-self.n_parity // g) > MAX_SHARES:
            g += 1
        return g

    def group_k(self, g: int) -> int:
        return len(range(g, self.n_data, self.groups))

    def group_m(self, g: int) -> int:
        return self.group_k(g) + len(range(g, self.n_parity, self.groups))

    def count(self, part: int) -> int:
        """Fragments in the DATA packet of a frame's ``part``."""
        return min(self.keys_per_packet, self.n_keys - part * self.keys_per_packet)

    def parity_at(self, pos: int) -> range:
        """Parity indices sent with the block's ``pos``-th frame: spread evenly."""
        p, w = self.n_parity, self.window
        return range(-(-pos * p // w), -(-(pos + 1) * p // w))

    def share_of(self, index: int) -> tuple[int, int]:
        """(group, zfec share number) of block share ``index`` (data first, then parity)."""
        g = self.groups
        if index < self.n_data:
            return index % g, index // g
        q = index - self.n_data
        return q % g, self.group_k(q % g) + q // g

    @cached_property
    def positions(self) -> NDArray[np.int64]:
        """The send position within the block of every share (data first, then parity)."""
        pos = np.empty(self.n_data + self.n_parity, dtype=np.int64)
        pos[: self.n_data] = np.arange(self.n_data) // self.packets_per_frame
        for p in range(self.window):
            pos[self.n_data + np.array(self.parity_at(p), dtype=np.int64)] = p
        return pos

    @cached_property
    def last_position(self) -> NDArray[np.int64]:
        """Per group, the send position of its last share."""
        g = np.array([self.share_of(j)[0] for j in range(len(self.positions))])
        return np.array([self.positions[g == i].max() for i in range(self.groups)])

    def pad(self, payload: bytes) -> bytes:
        return payload + bytes(self.share_size - len(payload))

    @cached_property
    def _codecs(self) -> list[tuple[object, object]]:
        import zfec

        return [
            (
                zfec.Encoder(self.group_k(g), self.group_m(g)),
                zfec.Decoder(self.group_k(g), self.group_m(g)),
            )
            for g in range(self.groups)
        ]

    def parity(self, data: list[bytes]) -> list[bytes]:
        """The block's ``n_parity`` parity shares from its ``n_data`` padded data shares."""
        g_n = self.groups
        out: list[bytes] = [b""] * self.n_parity
        for g in range(g_n):
            k, m = self.group_k(g), self.group_m(g)
            if m == k:
                continue
            enc = self._codecs[g][0]
            par = enc.encode(data[g::g_n], list(range(k, m)))  # type: ignore[attr-defined]
            for r, share in enumerate(par):
                out[r * g_n + g] = bytes(share)
        return out


class FecBlocks:
    """The receiver's shares of the last few blocks; rebuilds lost DATA payloads."""

    def __init__(self, layout: FecLayout, keep: int = MAX_BLOCKS_KEPT) -> None:
        self.layout = layout
        self.keep = keep
        self._blocks: dict[int, _Block] = {}
        self.groups_decoded = 0
        self.packets_rebuilt = 0

    def add(self, block_start: int, index: int, share: bytes) -> list[tuple[int, bytes]]:
        """Add share ``index`` of the block starting at frame ``block_start``; returns the
        (data share index, padded payload) of every DATA packet it lets the block rebuild:
        once the group's last share is due (a group is not decoded while its own data may
        still arrive), with at least ``k`` of its shares and some of its data missing."""
        lay = self.layout
        blk = self._blocks.get(block_start)
        if blk is None:
            blk = self._blocks[block_start] = _Block(lay)
            while len(self._blocks) > self.keep:
                del self._blocks[min(self._blocks)]
        return blk.add(index, share, self)

    def due(self, block_start: int) -> list[tuple[int, bytes]]:
        """What the block can rebuild now that its first frame is due (its last shares may
        have been lost, so :meth:`add` never saw a group complete)."""
        blk = self._blocks.get(block_start)
        if blk is None or blk.done.all():
            return []
        return [r for g in range(self.layout.groups) for r in blk.decode(g, self)]

    def forget_before(self, frame: int) -> None:
        """Drop blocks that end before ``frame`` (already played)."""
        w = self.layout.window
        for b in [b for b in self._blocks if b + w <= frame]:
            del self._blocks[b]


class _Block:
    def __init__(self, layout: FecLayout) -> None:
        n = layout.n_data + layout.n_parity
        self.shares: list[bytes | None] = [None] * n
        self.have = np.zeros(n, dtype=bool)
        self.done = np.zeros(layout.groups, dtype=bool)
        self.layout = layout

    def add(self, index: int, share: bytes, owner: FecBlocks) -> list[tuple[int, bytes]]:
        lay = self.layout
        if self.have[index]:
            return []
        g, _ = lay.share_of(index)
        self.have[index] = True
        self.shares[index] = share
        if lay.positions[index] < lay.last_position[g]:
            return []  # more of the group is still to come
        return self.decode(g, owner)

    def decode(self, g: int, owner: FecBlocks) -> list[tuple[int, bytes]]:
        lay = self.layout
        if self.done[g]:
            return []
        members = self._members(g)
        got = members[self.have[members]]
        k = lay.group_k(g)
        if len(got) < k:
            return []
        self.done[g] = True
        data = members[members < lay.n_data]
        missing = data[~self.have[data]]
        if not len(missing):
            return []
        use = got[:k]
        nums = [lay.share_of(int(i))[1] for i in use]
        dec = lay._codecs[g][1]
        primary = dec.decode([self.shares[int(i)] for i in use], nums)  # type: ignore[attr-defined]
        owner.groups_decoded += 1
        out = []
        for j in missing:
            payload = bytes(primary[lay.share_of(int(j))[1]])
            self.have[j] = True
            self.shares[int(j)] = payload
            out.append((int(j), payload))
        owner.packets_rebuilt += len(out)
        return out

    def _members(self, g: int) -> NDArray[np.int64]:
        lay = self.layout
        data = np.arange(g, lay.n_data, lay.groups, dtype=np.int64)
        par = lay.n_data + np.arange(g, lay.n_parity, lay.groups, dtype=np.int64)
        return np.concatenate([data, par])


class FecReceiver:
    """The decoder's side of ``fec``: files DATA and FEC packets as shares of their block
    and returns the DATA packets a group rebuilds, for the decoder to push."""

    def __init__(self, config: StreamConfig, margin_frames: int = 0) -> None:
        self.config = config
        self.layout = FecLayout.of(config)
        # blocks in flight: from the one playing to those whose frames play within the
        # latency and the receiver's playout margin (its own setting, not the link's); as
        # many kept as KEPT_BYTES holds, and no share taken further ahead than they cover,
        # so that none evicts a block still to play (the review's `live-fec` at a 0.5-s
        # margin rebuilt 8 of 150 frames when only the block count was capped)
        lay = self.layout
        w = lay.window
        want = config.latency_frames + max(0, margin_frames)
        block_bytes = (lay.n_data + lay.n_parity) * lay.share_size
        keep = min(-(-want // w) + 2, KEPT_BYTES // max(block_bytes, 1))
        keep = max(keep, MAX_BLOCKS_KEPT)
        self.ahead = min(want, (keep - 2) * w)
        self.blocks = FecBlocks(lay, keep)
        self.rejected = 0  # rebuilt packets that did not fit their place (a forged share)

    def check_parity(self, pkt: Packet) -> FecShare:
        """A FEC packet's share, checked as far as it can be without the stream's clock;
        raises :class:`FragmentError` for one that is malformed."""
        lay, c = self.layout, self.config
        share = FecShare.parse(pkt.payload, lay.share_size, lay.n_parity)
        if share.block_time >= c.key_time_modulus or share.block_time % lay.window:
            raise FragmentError("fec block time is not the start of a block")
        last = fec_last_frames(pkt.header)  # (the stream's last block: its frames)
        if last > lay.window:
            raise FragmentError(f"fec last block of {last} frames, over its {lay.window}")
        return share

    def end_mark(self, pkt: Packet, ref_frame: int) -> tuple[int, int] | None:
        """A checked FEC packet's mark of the stream's end (codec.wire): the first frame
        after the stream and the tick the sender's schedule sends its block's last packets
        at (a mark comes there or after: codec.stream.encoder), or ``None``."""
        last = fec_last_frames(pkt.header)
        if not last:
            return None
        share = self.check_parity(pkt)
        b0 = extend_frame(ref_frame, share.block_time, self.config.key_time_modulus)
        return b0 + last, self.last_tick(b0)

    def last_tick(self, b0: int) -> int:
        """The tick the sender's schedule sends block ``b0``'s last packets at."""
        sched = self.config.schedule
        return sched.tick_of(b0 + int(sched.perm[self.layout.window - 1]))

    def parity(
        self, pkt: Packet, ref_frame: int | None, next_out: int | None
    ) -> list[tuple[int, Packet]]:
        """A FEC packet; raises :class:`FragmentError` for one that is malformed or does not
        fit the playout window."""
        lay, c = self.layout, self.config
        share = self.check_parity(pkt)
        if ref_frame is None or next_out is None:
            raise FragmentError("fec packet before any data packet")
        w, modulus = lay.window, c.key_time_modulus
        b0 = extend_frame(ref_frame, share.block_time, modulus)
        # blocks in flight lie between the one playing and the latency (and the playout
        # margin) ahead: as many as are kept, so a share outside cannot evict a block
        # still needed (the margin left out, the default 100 ms refused nearly every share
        # of `live-fec`'s 2-frame blocks in `recv`: the sim has no margin)
        if not next_out - w < b0 <= next_out + self.ahead:
            raise FragmentError("fec block outside the playout window")
        self.blocks.forget_before(next_out)
        return self._rebuilt(b0, self.blocks.add(b0, lay.n_data + share.index, share.data), pkt)

    def due(self, t: int, session: int, generation: int) -> list[tuple[int, Packet]]:
        """Frame ``t`` is about to play: what its block can rebuild."""
        b0 = t - t % self.layout.window
        head = PacketHeader(PacketType.DATA, session, 0, generation, 0, 0)
        return self._rebuilt(b0, self.blocks.due(b0), Packet(head, b""))

    def data(self, t: int, first_key: int, pkt: Packet) -> list[tuple[int, Packet]]:
        """A DATA packet of frame ``t`` the decoder accepted."""
        lay = self.layout
        part, rest = divmod(first_key, lay.keys_per_packet)
        if rest or part >= lay.packets_per_frame or pkt.header.count != lay.count(part):
            return []  # not one of the encoder's packets: no share of any block
        w = lay.window
        b0 = t - t % w
        j = int(self.config.schedule.inv[t % w]) * lay.packets_per_frame + part
        return self._rebuilt(b0, self.blocks.add(b0, j, lay.pad(pkt.payload)), pkt)

    def _rebuilt(
        self, b0: int, shares: list[tuple[int, bytes]], pkt: Packet
    ) -> list[tuple[int, Packet]]:
        lay, c = self.layout, self.config
        out = []
        for j, payload in shares:
            pos, part = divmod(j, lay.packets_per_frame)
            t = b0 + int(c.schedule.perm[pos])
            n = lay.count(part)
            raw = payload[: n * lay.fragment_size]
            kt = t % c.key_time_modulus
            if raw[0] != part * lay.keys_per_packet or raw[1] | raw[2] << 8 != kt:
                self.rejected += 1
                continue
            head = PacketHeader(PacketType.DATA, pkt.session, 0, pkt.generation, n, 0)
            out.append((t, Packet(head, raw)))
        return out
