"""The capture side: frames in, packets out."""

from __future__ import annotations

import secrets
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from .._quantize_kernels import _pack_values, _unpack_values
from ..errors import ConfigError
from ..wire import (
    ConfigSegment,
    FecShare,
    Fragments,
    LeadIn,
    Packet,
    PacketHeader,
    PacketType,
    fec_mark,
)
from .config import StreamConfig
from .fec import FecLayout

FloatArray = NDArray[np.float64]


def pack_values(
    config: StreamConfig, keys: FloatArray
) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Key values ``(K, 3)`` -> (wire bytes ``(K, value_bytes)``, data bits ``(K, k)``).

    TRANSLATION keys use ``config.quantizer``; ROTATION keys ``config.angle_quantizer``.
    One kernel call (``tests/naive.py`` holds the numpy version, ``pack_values``).
    """
    v = np.ascontiguousarray(keys, dtype=np.float64)
    if v.shape != (config.n_keys, 3):
        raise ConfigError(f"a frame has {config.n_keys} keys of 3 values, got shape {v.shape}")
    raw = np.empty((v.shape[0], config.value_bytes), dtype=np.uint8)
    bits = np.empty((v.shape[0], config.key_bits), dtype=np.uint8)
    _pack_values(v, config.layout.is_rotation(), _quant_table(config), raw, bits)
    return raw, bits


def unpack_values(
    config: StreamConfig, key_ids: NDArray[np.int64], raw: NDArray[np.uint8]
) -> FloatArray:
    """Inverse of :func:`pack_values` for fragments of keys ``key_ids`` (in range: the
    fragment parser checks them); raw ``(N, value_bytes)``."""
    r = np.ascontiguousarray(raw, dtype=np.uint8)
    if r.ndim != 2 or r.shape[1] < config.value_bytes or len(key_ids) != len(r):
        raise ConfigError(f"raw values of shape {r.shape} do not fit {len(key_ids)} keys")
    out = np.empty((len(key_ids), 3))
    rot = np.ascontiguousarray(config.layout.is_rotation()[key_ids])
    _unpack_values(r, rot, _quant_table(config), out)
    return out


@lru_cache(maxsize=64)
def _quant_table(config: StreamConfig) -> NDArray[np.float64]:
    """The pack kernels' view of the two quantisers (rows translation, rotation):
    is_float32, bits, lo, hi, step."""
    rows = [
        (float(q.kind == "float32"), float(q.bits), q.lo, q.hi, q.step)
        for q in (config.quantizer, config.angle_quantizer)
    ]
    out = np.array(rows, dtype=np.float64)
    out.setflags(write=False)
    return out


class StreamEncoder:
    """Turns frames into packets, one frame period at a time.

    Call :meth:`push` once per captured frame (its key values, ``(K, 3)``); it returns the
    packets due at that frame period, which belong to an earlier frame whenever interleaving
    or redundancy offsets delay the stream. :meth:`flush` drains the rest at the end.

    ``lead_in``: the redundancy of the first frames, which no frame carries (frame t's
    rides with frame t - D_L), goes out in LEAD_IN packets of the frames -1 .. -D_L before
    the stream, in the ticks the lead leaves idle (codec.wire); off, those frames have
    less protection than the rest (what the stream did before them).
    """

    def __init__(
        self,
        config: StreamConfig,
        session_id: int | None = None,
        generation: int = 0,
        lead_in: bool = True,
    ) -> None:
        self.config = config
        self.session_id = secrets.randbits(32) if session_id is None else session_id & 0xFFFFFFFF
        self.generation = generation & 0xFF
        self.seq = 0
        self.n_pushed = 0
        self._ended = False  # flush_ticks was called: no frame comes after n_pushed
        # frames with a position outside the fixed-point quantiser's range: sent clipped to
        # its edge, so their bones look broken to the receiver (a walk leaves the default
        # +-16.384 m after 12 s at 1.3 m/s); the send node warns
        self.frames_clipped = 0
        self.first_clipped: int | None = None
        q = config.quantizer
        self._range = (q.lo, q.hi) if q.kind == "fixed" else None
        self._translation = ~config.layout.is_rotation()
        self._tick = 0
        k = config.n_keys
        # a frame waits up to 2 D_I + D_L ticks between capture and send; with trailing
        # offsets its redundancy waits in the slot of the frame |D_L| later that carries it
        span = 2 * config.window + config.lead + config.trail + 2
        self._ring = 1 << int(np.ceil(np.log2(span)))
        self._values = np.zeros((self._ring, k, config.value_bytes), dtype=np.uint8)
        self._red = np.zeros(
            (self._ring, len(config.offsets), k, config.redundancy_bytes), dtype=np.uint8
        )
        self._key_ids = np.arange(k, dtype=np.int64)
        # the redundancy of frames D_L - j, for the lead-in frame -j (row j - 1)
        self._lead_in = lead_in and config.lead > 0
        self._lead_red = np.zeros(
            (config.lead if self._lead_in else 0, len(config.offsets), k, config.redundancy_bytes),
            dtype=np.uint8,
        )
        # fec: the parity shares of the block being sent (computed at its first send tick)
        self._fec = FecLayout.of(config) if config.strategy == "fec" else None
        self._parity: tuple[int, list[bytes]] | None = None

    # -- config carousel -----------------------------------------------------------------------
    def config_packets(self) -> list[bytes]:
        """The config, segmented into CONFIG packets, for the carousel."""
        c = self.config
        return [
            self._packet(PacketType.CONFIG, seg.index, seg.pack())
            for seg in ConfigSegment.split(c.to_bytes(), c.config_hash, c.max_packet_size)
        ]

    # -- data -----------------------------------------------------------------------------------
    def push(self, keys: FloatArray) -> list[bytes]:
        """Add the next captured frame; returns the packets due now."""
        c = self.config
        keys = np.asarray(keys, dtype=np.float64)
        if keys.shape != (c.n_keys, 3):
            raise ConfigError(f"a frame has {c.n_keys} keys of 3 values, got shape {keys.shape}")
        if not np.all(np.isfinite(keys)):
            raise ConfigError(f"frame {self.n_pushed} holds NaN or infinite values")
        if self._ended:
            raise ConfigError("the stream was flushed: it takes no more frames")
        t = self.n_pushed
        if self._range is not None:
            pos = keys[self._translation]
            if (pos < self._range[0]).any() or (pos > self._range[1]).any():
                self.frames_clipped += 1
                self.first_clipped = t if self.first_clipped is None else self.first_clipped
        slot = t % self._ring
        raw, bits = pack_values(c, keys)
        self._values[slot] = raw
        # redundancy that protects frame t rides with frame t - D_L; computed once, here
        # (rc: every offset's slice in one product)
        packed = c.mother.packed_syndromes(bits) if c.has_mother else None
        for i, d in enumerate(c.offsets):
            if t - d < 0 and not self._lead_in:
                continue
            # before the stream's start: the lead-in frame t - d's (codec.wire LEAD_IN)
            dst = self._lead_red[d - t - 1] if t - d < 0 else self._red[(t - d) % self._ring]
            if packed is not None:
                dst[i] = packed[:, i]
            elif c.strategy == "ildpc":
                z = c.codes[i].syndrome(bits)
                dst[i] = np.packbits(z, axis=1)
            else:
                dst[i] = raw
        self.n_pushed += 1
        out = self._packets_for_tick(self._tick)
        self._tick += 1
        return out

    def flush(self) -> list[bytes]:
        """Packets still owed after the last frame (the rest of the last block), at once."""
        return [p for tick in self.flush_ticks() for p in tick]

    def flush_ticks(self) -> list[list[bytes]]:
        """Packets still owed after the last frame, one list per frame period: a sender
        paces them like the rest (a receiver refuses packets far ahead of its clock)."""
        out: list[list[bytes]] = []
        c = self.config
        self._ended = True  # (fec: the last block's parity says where the stream ends)
        again = self._marked_again() if self._fec is not None and self.n_pushed else []
        tail = np.arange(max(0, self.n_pushed - 2 * c.window - c.lead), self.n_pushed)
        end = int(c.schedule.send_tick(tail).max()) if len(tail) else self._tick
        if c.trail and self.n_pushed:
            # trailing offsets: the last frames' redundancy rides with frames after the
            # stream (lead-out packets), up to the frame |D_L| after the last one
            after = np.arange(self.n_pushed, self.n_pushed + c.trail)
            end = max(end, int(c.schedule.send_tick(after).max()))
        if self._fec is not None and self.n_pushed:
            # the last block's parity is spread over its whole send period
            w = c.schedule.window
            end = max(end, ((self.n_pushed - 1) // w + 2) * w - 2 + c.lead)
        while self._tick <= end:
            out.append(self._packets_for_tick(self._tick))
            self._tick += 1
        if again:  # (with the first tick after the last frame)
            out[:1] = [again + (out[0] if out else [])]
        return out

    def _packets_for_tick(self, tick: int) -> list[bytes]:
        c = self.config
        f = c.schedule.frame_at_tick(tick)
        if f is None:
            j = c.schedule.lead_in_at(tick) if self._lead_in else None
            return [] if j is None else self._lead_in_packets(j)
        parity = self._parity_packets(tick, f) if self._fec is not None else []
        if f >= self.n_pushed:
            return self._lead_out_packets(f) if c.trail else parity
        return self._data_packets(f) + parity

    def _data_packets(self, f: int) -> list[bytes]:
        payloads, absent = self._payloads(f)
        return [self._packet(PacketType.DATA, n, p, absent) for n, p in payloads]

    def _lead_out_packets(self, f: int) -> list[bytes]:
        """Trailing offsets: the LEAD_IN packets of frame ``f`` after the stream's end, which
        carry the redundancy of the last frames ``f + D_L`` (D_L < 0), as frame ``f`` would."""
        c = self.config
        absent = self._absent(f)
        if absent == (1 << len(c.offsets)) - 1:
            return []
        return self._redundancy_packets(f % c.key_time_modulus, self._red[f % self._ring], absent)

    def _absent(self, f: int) -> int:
        """The offsets whose frame ``f + D_L`` is outside the stream (never captured: after
        its end, or, trailing, before its start): frame ``f``'s slots for them are left out."""
        return sum(
            1 << i for i, d in enumerate(self.config.offsets) if not 0 <= f + d < self.n_pushed
        )

    def _redundancy_packets(
        self, key_time: int, red: NDArray[np.uint8], absent: int
    ) -> list[bytes]:
        c = self.config
        out = []
        for lo in range(0, c.n_keys, c.keys_per_packet):
            part = LeadIn(key_time, lo, red[:, lo : lo + c.keys_per_packet], absent)
            out.append(self._packet(PacketType.LEAD_IN, len(part.key_ids), part.pack(), absent))
        return out

    def _lead_in_packets(self, j: int) -> list[bytes]:
        """The LEAD_IN packets of frame -j: the redundancy of frames D_L - j >= 0."""
        c = self.config
        # an offset below j protects no frame from here; one past the stream's end neither
        absent = sum(1 << i for i, d in enumerate(c.offsets) if d < j or d - j >= self.n_pushed)
        if absent == (1 << len(c.offsets)) - 1:
            return []
        return self._redundancy_packets(j, self._lead_red[j - 1], absent)

    def _payloads(self, f: int) -> tuple[list[tuple[int, bytes]], int]:
        """Frame ``f``'s DATA payloads (fragment count, bytes) and their absent mask."""
        c = self.config
        slot = f % self._ring
        absent = self._absent(f)
        out: list[tuple[int, bytes]] = []
        per = c.keys_per_packet
        for lo in range(0, c.n_keys, per):
            hi = min(lo + per, c.n_keys)
            frags = Fragments(
                self._key_ids[lo:hi],
                f % c.key_time_modulus,
                self._values[slot, lo:hi],
                self._red[slot][:, lo:hi],
                absent,
            )
            out.append((hi - lo, frags.pack()))
        return out, absent

    def _parity_packets(self, tick: int, f: int) -> list[bytes]:
        """fec: the parity packets due with the block's frame sent at ``tick``."""
        c, lay = self.config, self._fec
        assert lay is not None
        w = c.schedule.window
        start = f - f % w
        if start >= self.n_pushed:
            return []
        if self._parity is None or self._parity[0] != start:
            # the whole block is captured by its first send tick (the stream's end: the
            # frames never captured count as empty shares, lost to the receiver)
            data = []
            for pos in range(w):
                g = start + int(c.schedule.perm[pos])
                pl = self._payloads(g)[0] if g < self.n_pushed else []
                for part in range(lay.packets_per_frame):
                    data.append(lay.pad(pl[part][1] if pl else b""))
            self._parity = (start, lay.parity(data))
        pos = int(c.schedule.inv[f % w])
        # the stream's last block, once it has ended: its frames, whose end the receiver
        # then knows (no other packet of a fec stream could say it: it has no offsets)
        last = self.n_pushed - start if self._ended and self.n_pushed <= start + w else 0
        return [self._parity_packet(start, q, last) for q in lay.parity_at(pos)]

    def _parity_packet(self, start: int, q: int, last: int) -> bytes:
        assert self._parity is not None and self._parity[0] == start
        count, mask = fec_mark(last)
        share = FecShare(start % self.config.key_time_modulus, q, self._parity[1][q])
        return self._packet(PacketType.FEC, count, share.pack(), mask)

    def _marked_again(self) -> list[bytes]:
        """fec, once the stream has ended: the last block's parity that went out before
        (unmarked: its first send tick came with the last frame; with one frame a block,
        all of it), again with the block's frame count. A receiver files a share once."""
        sched = self.config.schedule
        w = sched.window
        start = (self.n_pushed - 1) // w * w
        if self._parity is None or self._parity[0] != start:
            return []  # (none of its parity went out yet)
        # the block's positions sent so far: those whose tick came before this one
        sent = min(max(self._tick - sched.tick_of(start + int(sched.perm[0])), 0), w)
        lay = self._fec
        assert lay is not None
        last = self.n_pushed - start
        return [self._parity_packet(start, q, last) for p in range(sent) for q in lay.parity_at(p)]

    def _packet(self, kind: PacketType, count: int, payload: bytes, absent: int = 0) -> bytes:
        head = PacketHeader(kind, self.session_id, self._next_seq(), self.generation, count, absent)
        return Packet(head, payload).pack()

    def _next_seq(self) -> int:
        s = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        return s
