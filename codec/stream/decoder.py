"""The render side: packets in (with their arrival time), frames out at their deadline.

The decoder keeps a ring of recent frames: received key values, which keys are known, and
the redundancy (syndromes or copies) that arrived for each frame. At a frame's playout
deadline it

1. finds the frame's lost keys;
2. for each lost key whose redundancy arrived, estimates it from the Bezier curve through the
   known keys, turns the estimate and its expected error into bit LLRs, and runs the batched
   LDPC decoder (``ildpc``), or takes the copy (``duplicate``); a decode that fails, fails its
   check rows, or lands implausibly far from the estimate is discarded;
3. adds every verified key back to the curve (later frames use it) and interpolates the rest;
4. rebuilds the pose on the skeleton (IK for positions, FK for rotations).

Time is passed in: ``push(packet, arrival)`` and ``pop(now)``. The playout clock is anchored
on the earliest packet relative to its scheduled send time, so a frame plays
``latency_frames / fps + margin`` after its capture.
"""

from __future__ import annotations

import math
import re
import time as _time
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..curves import REFERENCE_FPS, RingCurves
from ..errors import ConfigError, FragmentError
from ..wire import Fragments, LeadIn, Packet, PacketType, extend_frame
from . import syndromes
from ._frame_kernels import _finish_frame, _write_keys, _write_redundancy
from .config import StreamConfig
from .encoder import unpack_values
from .fec import FecReceiver
from .keys import JointStatus
from .syndromes import KEY_US_BASE, MIN_CANDIDATES, US_PER_CANDIDATE, SyndromeDecoder, key_us_rc

FloatArray = NDArray[np.float64]
# Frames of history the curves look at: 3.2 s at 30 fps, longer than any outage the cubic
# Bezier estimate is still worth more than a hold across. A stream at another rate looks back
# as long in time, and ahead (at most 4x back) as far as its delay, within the largest ring
# the 30-fps rule allocates (RING_MOST: what a hostile config can make a receiver keep); at
# 120 fps 96 frames let `default` decode 64 % of a fully lost frame in time, 3.2 s 79 %.
WINDOW_BACK = 96
RING_MOST = 2048
# The longest playout margin a decoder takes (s): its ring holds the frames that arrive that
# far ahead of the one playing (a 1-s margin left `live-copy`'s frames 28-30, 58-59, ...
# "too far" and unplayed: the ring had been sized for the latency alone)
MAX_MARGIN_S = 5.0


def check_margin(margin_s: float) -> float:
    """A playout margin (s) a decoder takes, or ConfigError."""
    if not 0.0 <= margin_s <= MAX_MARGIN_S:
        raise ConfigError(f"playout margin must be in [0, {MAX_MARGIN_S:g}] s, got {margin_s}")
    return margin_s


# Mother codes decode lost keys early, once their last packet was due (StreamDecoder.
# _decode_early); a switch for measuring it.
EARLY_ML = True
# The early pass looks at most this many send ticks back (a frame period's scan is one).
EARLY_SCAN_TICKS = 64
END_TICK = 1 << 62  # flush: every packet is in
# How far the playout clock may move earlier, in all, from where the session's first packet
# put it, as a share of the playout margin: that packet's extra delay over the least-delayed
# one. A packet earlier than that claims a frame the sender cannot have sent yet (a spoofed
# key time) and is refused before it touches any state, so spoofed key times can shift the
# playout by at most half the margin, which the margin absorbs (a genuine packet still beats
# its deadline). A first packet delayed by more (a stall) is the re-anchoring's job below.
EARLY_SHARE_OF_MARGIN = 0.5
MIN_EARLY_S = 0.02  # the floor, for a zero margin (the simulator's exact arrivals)
MAX_EARLY_S = 2.0  # and the cap, for a margin of seconds
# ...unless for this long hardly any packet fits the clock and the playout point (early,
# late for a frame already played, or outside the ring): then they, not the stream, are
# wrong (the first packet was stalled longer still, or a spoof set them before the genuine
# stream began), and both are set again.
REANCHOR_S = 1.0
# ...where "no packet fits" means fewer than this share of what the stream sends in that time
# (the genuine stream at 90 % loss still fits more; a spoofer trickling packets does not).
FIT_SHARE = 0.1
# Packets of such a run kept to replay once the clock is set again: REANCHOR_S of the
# densest stream (~20 packets a frame at 120 fps is 2,400 a second).
MAX_MISFITS_HELD = 4096
# Overdue frames played at once after a stall (a suspended laptop, a clock set again): the
# last this many seconds of them; older ones are skipped, not played as a burst of minutes.
MAX_CATCH_UP_S = 1.0


# The receive path's stages, as `stage_s` sums them: a DATA packet's fragments parsed and
# checked, its keys and redundancy written into the ring; at a frame's deadline its lost keys
# interpolated, their LLRs, their syndrome decoding (or copies) with its plausibility check,
# the pose (IK and FK), and the frame's key and joint status.
STAGES = ("parse", "ring", "interpolate", "llr", "decode", "ik", "status")


@dataclass
class OutputFrame:
    """One decoded frame."""

    index: int  # the sender's frame counter
    positions: FloatArray  # (J, 3) global joint positions, metres
    rotations: FloatArray  # (J, 3, 3) local rotations
    root_translation: FloatArray  # (3,)
    key_status: NDArray[np.int8]  # (K,) JointStatus per key
    joint_status: NDArray[np.int8]  # (J,)
    keys: FloatArray  # (K, 3) the decoded key values
    decode_ms: float = 0.0
    take: int = 0  # which take of the receive session it belongs to (set by StreamReceiver)


@dataclass
class DecoderStats:
    fragments: int = 0
    reanchored: int = 0  # times the playout clock was found wrong and set again
    frames_skipped: int = 0  # overdue by more than MAX_CATCH_UP_S: never played
    keys_over_budget: int = 0  # lost keys with redundancy left to interpolation (budget)
    duplicates: int = 0
    # recovered keys (ML guesses) that a genuine packet, come after the decode, showed wrong;
    # each was replaced in the ring (a frame already played stays as it was shown)
    keys_corrected: int = 0
    late: int = 0
    too_far: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    frames: int = 0
    keys_lost: int = 0
    keys_recovered: int = 0
    keys_interpolated: int = 0
    keys_held: int = 0
    # decodes run, and those that gave nothing: a key tried by the early pass and again at
    # its deadline is two attempts, and a failure for each try that gave nothing
    # (keys_recovered and keys_lost count keys, once)
    decode_attempts: int = 0
    decode_failures: int = 0

    @property
    def packets_rejected(self) -> int:
        return sum(self.rejected.values())


# Time to syndrome-decode one lost key on the reference machine (2-core x86-64, numba),
# measured with the worst-frame pattern: its bit LLRs, then one BP (+ OSD) block per offset.
# LLRs (re-measured for issue 14 with interpolation sigmas of 5-60 mm, CPU time, median of
# 7 runs of 100 keys): 28.5 us for float32 keys, 11.4 us for 16-bit fixed point; a block of
# k = 96: 9 us at column weight <= 3, 32 us at 4. Fixed point since the tenth session's
# Fourier kernel (codec._quantize_kernels._gray_interior): 3.2 us, the 11.4 scaled by what
# the same measurement gave on one day for both kernels (9.2 -> 2.55 us at the worst sigma).
LLR_US_FLOAT32 = 28.5
LLR_US_PER_FIXED_BIT = 3.2 / 16
BLOCK_US = {1: 9.0, 2: 9.0, 3: 9.0, 4: 32.0}
# Share of a frame period the syndrome decoding of one frame may take: at 120 fps 1.25 ms, so
# that with the rest of the path (interpolation, IK, packets: ~0.5 ms for 100 keys) the
# worst frame stays within 2 ms, and any config (bench decode's `limits`: the most keys at
# the highest rate the limits allow) far within its deadline. At 30 fps it is 5 ms: a rig
# of up to ~130 float32 keys still has every lost key decoded.
DECODE_SHARE = 0.15
# ...and the joint step over the bones (codec.stream.syndromes.JOINT_TOP) has a budget of
# its own, this share of the period, for the frame's passes together: at 30 fps 2 ms (a
# frame of 26 keys decoded jointly is 0.9 ms in the time model, of 100 keys 3.5 ms, and
# the rest are left to interpolation), at 120 fps 0.5 ms (thirteenth session, README
# "Joint decoding over the bones").
JOINT_SHARE = 0.06
# A cap on that share in milliseconds, for measuring (scripts/tune_coding.py --ml cap_ms=):
# 1.25 ms at 30 fps (the 120-fps budget) cost `interactive` 8-14 % and `default` 12 % at
# 74 %/35 on the tuning clips (thirteenth session, README "Joint decoding over the bones"),
# so none is set.
DECODE_CAP_MS: float | None = None
# The early pass's retries (keys that gained an anchor or a shifted estimate) are paid from
# what its keys were charged at their worst (a switch for measuring, as CHARGE_RETRIES).
CHARGE_EARLY = True


def _llr_us(config: StreamConfig) -> float:
    q = config.quantizer
    return LLR_US_FLOAT32 if q.kind == "float32" else LLR_US_PER_FIXED_BIT * q.bits


def rc_candidates(config: StreamConfig) -> int:
    """``rc``: the candidates the ML search may score per key: as many as let every key of
    a frame be decoded within DECODE_SHARE of its period, from MIN_CANDIDATES (the rest of
    a big rig's keys are interpolated, as before) to ML_PARAMS.max_candidates. A 26-key rig
    at 30 fps gets 256; 100 keys at 120 fps get 64."""
    room = DECODE_SHARE * 1e6 / config.fps / config.n_keys - _llr_us(config) - KEY_US_BASE
    most = syndromes.ML_PARAMS.max_candidates  # (read when called: scripts/tune_coding sets it)
    return int(min(most, max(MIN_CANDIDATES, room // US_PER_CANDIDATE)))


def _key_us(config: StreamConfig) -> float:
    """Modelled worst time (us) to syndrome-decode one lost key whose bits stay free."""
    if config.has_mother:  # one joint ML decode per key (codec.stream.syndromes)
        return _llr_us(config) + key_us_rc(rc_candidates(config))
    return _llr_us(config) + len(config.offsets) * BLOCK_US[min(config.column_weight, 4)]


def recover_budget(config: StreamConfig) -> int:
    """A frame's syndrome-decoding budget, in keys at their worst (an ML search scoring
    every candidate rc_candidates allows): DECODE_SHARE of the frame period over the
    modelled cost of one. ``rc`` at a frame's deadline spends it in the model's
    microseconds (a key its syndromes pin down, pinned_key_cost of a key; a search, its
    LLRs, the solve and each candidate it scored), the early pass and ``ldpc`` by keys; the
    keys it cannot pay for are interpolated. Deterministic: it depends on the config and
    the data only, never on the machine's load."""
    share_us = DECODE_SHARE * 1e6 / config.fps
    if DECODE_CAP_MS is not None:
        share_us = min(share_us, DECODE_CAP_MS * 1e3)
    return max(1, int(share_us / _key_us(config)))


def pinned_key_cost(config: StreamConfig) -> float:
    """``rc``: what a lost key whose syndromes pin it down costs of the budget, in keys.
    It needs no LLRs and no search (the stacked solve: KEY_US_BASE), so a frame whose
    last packets carry its keys (`live`: the syndromes go first) is not cut short by
    keys it can recover for a few microseconds each."""
    return KEY_US_BASE / _key_us(config)


def _reason(err: Exception) -> str:
    """A rejection reason for the statistics: the message with its numbers folded, so the
    set of reasons stays small however varied the bad packets are."""
    return re.sub(r"\d+", "N", str(err).split(" (")[0])[:48]


class StreamDecoder:
    """Decodes one session's data packets on ``config``.

    Parameters
    ----------
    config : the stream config (from the carousel)
    session_id : accept only this session's packets (``None``: the first one seen)
    margin_s : extra playout delay for network jitter
    generation : accept only this config generation (``None``: any)
    start_frame : the first frame to output, when known; otherwise the start of the block of
        the first packet that arrives
    """

    def __init__(
        self,
        config: StreamConfig,
        session_id: int | None = None,
        margin_s: float = 0.1,
        generation: int | None = None,
        start_frame: int | None = None,
    ) -> None:
        self.config = config
        self.session_id = session_id
        self.generation = generation
        self.margin_s = check_margin(margin_s)
        self.stats = DecoderStats()
        c = config
        self.k = c.n_keys
        look_ahead = c.latency_frames + 2
        # (packets come up to the latency and the margin ahead of the frame playing)
        margin_frames = math.ceil(margin_s * c.fps)
        arriving = look_ahead + margin_frames
        in_time = round(WINDOW_BACK * c.fps / REFERENCE_FPS)
        self.back = max(WINDOW_BACK, min(in_time, RING_MOST - arriving - 8))
        self.ahead = min(look_ahead, 4 * self.back)
        self.ring = 1 << int(np.ceil(np.log2(self.back + arriving + 8)))
        r, k = self.ring, self.k
        n_off = len(c.offsets)
        self._frame_of = np.full(r, -(1 << 62), dtype=np.int64)
        self._vals = np.zeros((r, k, 3))
        self._have = np.zeros((r, k), dtype=bool)
        self._red = np.zeros((r, n_off, k, c.redundancy_bytes), dtype=np.uint8)
        self._red_have = np.zeros((r, n_off, k), dtype=bool)
        self._status = np.zeros((r, k), dtype=np.int8)
        # recovered keys whose free bits the estimate chose (a late genuine key replaces them)
        self._guess = np.zeros((r, k), dtype=bool)
        self._anchor: float | None = None
        self._anchor0: float | None = None  # the first packet's anchor: bounds how far it moves
        # the vote on the clock: since when, packets that did not fit it and that did
        self._vote_since: float | None = None
        self._n_bad = self._n_good = 0
        self._all_late = True
        # that run's packets, replayed if it ends in setting the clock again
        self._misfits: deque[tuple[Packet, float, float]] = deque(maxlen=MAX_MISFITS_HELD)
        self._replaying = False
        self._ref_frame: int | None = None
        # the first frame to output: given when the stream's start is known (a recording, the
        # simulator), else the start of the block of the first packet seen (a late join)
        self.next_out: int | None = start_frame
        self.start_frame = start_frame
        self._wrap = c.layout.is_rotation()
        q = c.quantizer
        self._floor = np.where(self._wrap, 0.05, q.step if q.kind == "fixed" else 1e-4)
        self._plan = c.layout.plan()
        self._key_joint = np.array(c.layout.joints, dtype=np.int64)
        self._parents = c.skeleton.parents_array
        # a key never seen at all (start of a stream) takes its rest-pose value, later the
        # frame before's output
        self._last_out = self._rest_keys()
        self._curves = RingCurves(
            self._have, self._vals, self._frame_of, self._wrap, self._floor, self.config.fps
        )
        # seconds spent per stage of the receive path, summed over the session (for `bench
        # decode`; a perf_counter per stage costs well under a microsecond)
        self.stage_s = dict.fromkeys(STAGES, 0.0)
        self._lap_t = 0.0
        self.recover_budget = recover_budget(c)
        self.joint_budget_us = JOINT_SHARE * 1e6 / c.fps
        self._joint_left = self.joint_budget_us  # of the frame being played
        self._pinned_cost = pinned_key_cost(c)
        # rc's deadline pass in microseconds of the model: a worst-case search (the unit of
        # the budget), and the least one can cost (its LLRs, the solve, one candidate)
        self._key_us = _key_us(c)
        self._cheapest_search = (_llr_us(c) + KEY_US_BASE + US_PER_CANDIDATE) / self._key_us
        self.max_early_s = min(MAX_EARLY_S, max(MIN_EARLY_S, EARLY_SHARE_OF_MARGIN * margin_s))
        self._fec = FecReceiver(c, margin_frames) if c.strategy == "fec" else None
        most = 2 * self._fec.layout.n_parity if self._fec is not None else 0
        self._parity_waiting: deque[Packet] = deque(maxlen=most)
        self._copies = c.strategy == "duplicate"
        self._rebuilding = False
        # no frame plays before the session's first DATA packet: a LEAD_IN packet sets the
        # clock, but a frame due before any key value came would show the rest pose (pop
        # waits, then plays the overdue frames from that key on, as a late first packet
        # always did)
        self._keys_seen = False
        # the first frame after the sender's stream, as its packets tell it (_note_end): no
        # frame from there plays, where the clock would otherwise coast on invented frames
        # until the session falls silent; the newest frame whose keys came
        self.stream_end: int | None = None
        self._newest_keys = -1
        self._newest_tick = -(1 << 62)  # the send tick of the newest frame whose keys came
        # (off for sim.genie, whose bare copies flag every slot absent without an end)
        self.infer_end = True
        # mother codes: a frame's lost keys with syndromes are decoded once early, as soon as
        # the last packet that could carry them was due (see _decode_early)
        self._early = c.has_mother and EARLY_ML
        self._carriers = np.array([0, *c.offsets], dtype=np.int64)  # u - these carry u
        # (bounded: at most 1 + offsets frames complete a tick, over the ticks it may hold)
        self._early_queue: deque[int] = deque(maxlen=(len(c.offsets) + 1) * EARLY_SCAN_TICKS)
        self._early_tick = -(1 << 62)  # the last send tick scanned
        self._early_flushed = 0  # flush: frames below this were looked at
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) every kernel the receive path uses, so the
        first real frame never pays for compilation: LDPC, LLRs and IK."""
        c = self.config
        for code in c.codes:
            code.warm_up()
        if self._fec is not None:  # zfec's coders of each group (built on first use)
            self._fec.layout._codecs  # noqa: B018
        if c.strategy == "ildpc":
            c.quantizer.llrs(np.zeros((1, 3)), 0.01)
            # the syndrome step's own calls take the kernel paths: sigma per value, decoded
            # bits back to values (both compiled inside the first playout otherwise)
            c.quantizer.llrs(np.zeros((1, 3)), np.full((1, 3), 0.01))
            c.quantizer.from_bits(np.zeros((1, 3 * c.quantizer.bits), dtype=np.uint8))
            self._syndromes.warm_up()
        self._curves.estimate(0, self.back, self.ahead, np.zeros(1, dtype=np.int64))
        c.layout.poses_from_keys(self._last_out[None], self._plan)
        # the values of every fragment that arrives (scripts/cold_start.py found it compiling
        # inside the first stream's playout, 3.5 s on an empty cache)
        unpack_values(c, np.zeros(1, dtype=np.int64), np.zeros((1, c.value_bytes), np.uint8))
        no = np.zeros(0, dtype=np.int64)
        _finish_frame(
            self._vals[0], self._status[0], self._have[0], no, np.zeros((0, 3)),
            np.zeros(0, dtype=bool), self._last_out, self._key_joint, self._parents,
            np.empty((self.k, 3)), np.empty(self.k, dtype=np.int8),
            np.empty(c.skeleton.n_joints, dtype=np.int8),
        )  # fmt: skip
        _write_keys(self._vals, self._have, self._status, self._guess, 0, no, np.zeros((0, 3)), 0)
        no_red = np.zeros((0, c.redundancy_bytes), dtype=np.uint8)
        _write_redundancy(self._red, self._red_have, 0, 0, no, no_red)

    # -- input --------------------------------------------------------------------------------
    def push(self, data: bytes, arrival: float) -> bool:
        """Take one packet; returns whether it was accepted. Never raises on bad input."""
        try:
            pkt = Packet.parse(data)
        except FragmentError as e:
            self.stats.rejected[_reason(e)] += 1
            return False
        return self.push_packet(pkt, arrival)

    def push_packet(self, pkt: Packet, arrival: float) -> bool:
        """:meth:`push` for a packet already parsed (the receive session parses each once)."""
        t_in = _time.perf_counter()
        fec = pkt.kind == PacketType.FEC and self._fec is not None
        lead_in = pkt.kind == PacketType.LEAD_IN
        if pkt.kind != PacketType.DATA and not fec and not lead_in:
            return False
        if self.session_id is None and not fec:
            self.session_id = pkt.session
        if pkt.session != self.session_id:
            self.stats.rejected["other session"] += 1
            return False
        if self.generation is not None and pkt.generation != self.generation:
            self.stats.rejected["other config generation"] += 1
            return False
        if fec:
            return self._fec_parity(pkt)
        layout = self.config.fragment_layout
        h = pkt.header
        try:
            if lead_in:
                lead = LeadIn.parse(pkt.payload, h.count, layout, h.absent)
            else:
                frags = Fragments.parse(pkt.payload, h.count, layout, h.absent)
        except FragmentError as e:
            self.stats.rejected[_reason(e)] += 1
            return False
        if lead_in:
            present = [self.config.offsets[i] for i in layout.present(h.absent)]
            if not present:
                self.stats.rejected["lead-in frame out of range"] += 1
                return False
            if present[0] < 0:
                # trailing offsets: frame t after the stream's end (a lead-out), protecting
                # frames t + D_L; checked as the latest of them
                if lead.key_time >= self.config.key_time_modulus:
                    self.stats.rejected["key time out of range"] += 1
                    return False
                ref = self._ref_frame if self._ref_frame is not None else lead.key_time
                t = extend_frame(ref, lead.key_time, self.config.key_time_modulus)
                fit = t + max(present)
                if fit < 0:
                    self.stats.rejected["lead-in frame out of range"] += 1
                    return False
            else:
                # frame -j before the stream: it protects frames D_L - j >= 0 and carries no
                # values; every check below takes its first protected frame (``fit``)
                j = lead.key_time
                if not 1 <= j <= min(present):
                    self.stats.rejected["lead-in frame out of range"] += 1
                    return False
                t, fit = -j, min(present) - j
            send_t = self.config.schedule.tick_of(t) / self.config.fps
            return self._push_fragments(pkt, lead, t, fit, send_t, np.zeros((0, 3)), arrival, t_in)
        key_ids = frags.key_ids
        vals = unpack_values(self.config, key_ids, frags.values)
        if not np.isfinite(vals).all():
            # float32 keys can carry NaN or Inf: refused before they touch any state, so they
            # never reach the clock, the curves or the IK
            self.stats.rejected["non-finite key values"] += 1
            return False
        modulus = self.config.key_time_modulus
        if frags.key_time >= modulus:
            self.stats.rejected["key time out of range"] += 1
            return False
        ref = self._ref_frame if self._ref_frame is not None else frags.key_time
        t = extend_frame(ref, frags.key_time, modulus)
        if t < 0:
            self.stats.rejected["negative frame index"] += 1
            return False
        self._keys_seen = True  # (even one that does not fit the clock: the data has begun)
        send_t = self.config.schedule.tick_of(t) / self.config.fps
        return self._push_fragments(pkt, frags, t, t, send_t, vals, arrival, t_in)

    def _push_fragments(
        self,
        pkt: Packet,
        frags: Fragments | LeadIn,
        t: int,
        fit: int,
        send_t: float,
        vals: FloatArray,
        arrival: float,
        t_in: float,
    ) -> bool:
        """Frame ``t``'s fragments into the ring, once they fit the clock and the playout
        window; ``fit`` is the frame they are checked as (``t``, or a LEAD_IN packet's first
        protected frame), ``send_t`` when the sender's schedule sent them."""
        key_ids = frags.key_ids
        # range checks next: a key time outside the playout window, or one the sender cannot
        # have reached yet by the clock, touches no state (not the anchor, not the ring)
        c = self.config
        misfit = self._misfit(fit, send_t, arrival)
        # a packet for a frame already played fits the ring but not the clock: it is kept,
        # and votes that the clock is wrong (genuine packets beat their deadline)
        late = misfit is None and self.next_out is not None and fit < self.next_out
        if not self._replaying and (misfit is not None or late or self._vote_since is not None):
            if misfit is not None or late:
                self._misfits.append((pkt, arrival, arrival - send_t))
            if self._vote(misfit is not None or late, misfit is None, arrival):
                return self._reanchor()
        if misfit is not None:
            return self._count_misfit(misfit)
        anchored = self._anchor is not None
        # clock anchor: the least-delayed packet defines the offset to the sender's schedule
        off = arrival - send_t
        if self._anchor is None or off < self._anchor:
            self._anchor = off
        if self._anchor0 is None:
            self._anchor0 = off
        if self._ref_frame is None or fit > self._ref_frame or not anchored:
            self._ref_frame = fit
        if self.next_out is None:
            # a late join: start at the block of the first packet, but never at a frame whose
            # deadline has already passed (those are skipped, not played late)
            first_due = int(
                np.ceil((arrival - self._anchor - self.margin_s) * c.fps - c.latency_frames)
            )
            # (a LEAD_IN packet: the session's start is frame 0; trailing offsets, a packet
            # less than |D_L| frames into the session: its redundancy reaches frame 0, so the
            # session's first frames, whose own packets were lost, still play)
            block = fit - fit % c.schedule.window if t >= 0 else 0
            if c.trail and fit < c.trail:
                block = 0
            self.next_out = max(0, block, first_due)
        if not anchored and self._misfit(fit, send_t, arrival) is not None:
            return self._count_misfit("late" if fit < self.next_out else "too far")
        t_ring = _time.perf_counter()
        self.stage_s["parse"] += t_ring - t_in
        self.stats.fragments += len(key_ids)
        if fit < self.next_out:
            self.stats.late += 1
        if self.infer_end:
            self._note_end(pkt, t, isinstance(frags, LeadIn))
        if not isinstance(frags, LeadIn):  # a LEAD_IN frame has no keys of its own
            slot = self._slot(t)
            # a packet a fec group rebuilt holds recovered keys, not received ones
            got = JointStatus.RECOVERED if self._rebuilding else JointStatus.RECEIVED
            dup, fixed = _write_keys(
                self._vals, self._have, self._status, self._guess, slot, key_ids, vals, int(got)
            )
            self.stats.duplicates += dup - fixed
            self.stats.keys_corrected += fixed
            if fixed and fit >= self.next_out:  # not played yet: it plays received
                self.stats.keys_lost -= fixed
                self.stats.keys_recovered -= fixed
            if self._rebuilding:  # lost on the link, recovered by the erasure code
                self.stats.keys_lost += len(key_ids) - dup
                self.stats.keys_recovered += len(key_ids) - dup
        exact_slots: list[int] = []
        # the ring's frames: a target outside them (a trailing offset's, far behind, in a
        # packet replayed or held late) would take the slot of a newer frame and clear its keys
        lo, hi = max(0, self.next_out - self.back), self.next_out + self.ring - self.back - 1
        for i, d in enumerate(self.config.offsets):
            if pkt.header.absent >> i & 1:
                continue
            tgt = t + d
            if tgt < lo or tgt >= hi:
                continue
            s2 = self._slot(tgt)
            _write_redundancy(self._red, self._red_have, s2, i, key_ids, frags.redundancy[i])
            if self._exact_need and tgt >= self.next_out and self._sent_before(tgt, t):
                exact_slots.append(s2)
            elif self._copies and tgt >= self.next_out and self._sent_before(tgt, t):
                self._recover_copies(s2, i, key_ids)
        if exact_slots:  # every frame this packet's syndromes may complete, in one call
            self._recover_exact(exact_slots, key_ids)
        self.stage_s["ring"] += _time.perf_counter() - t_ring
        if self._fec is not None:
            self._fec_data(t, int(key_ids[0]), pkt)
            while self._parity_waiting and self._ref_frame is not None:
                self._fec_parity(self._parity_waiting.popleft())
        return True

    # -- fec (codec.stream.fec): parity shares in, rebuilt DATA packets pushed -------------
    def _fec_parity(self, pkt: Packet) -> bool:
        assert self._fec is not None
        if self._ref_frame is None:
            # before the session's first DATA packet nothing places a block: a well-formed
            # share is kept (the first two blocks' parity at most: a stream's first blocks
            # are what this is for) for when one comes, so a stream whose first data
            # packets were lost still rebuilds them
            try:
                self._fec.check_parity(pkt)
            except FragmentError as e:
                self.stats.rejected[_reason(e)] += 1
                return False
            if len(self._parity_waiting) == self._parity_waiting.maxlen:
                self.stats.rejected["fec parity before any data: two blocks' kept"] += 1
                return False
            self._parity_waiting.append(pkt)
            return True
        try:
            rebuilt = self._fec.parity(pkt, self._ref_frame, self.next_out)
        except FragmentError as e:
            self.stats.rejected[_reason(e)] += 1
            return False
        mark = self._fec.end_mark(pkt, self._ref_frame) if self.infer_end else None
        if mark is not None:  # (the stream's last block)
            self._end_at(*mark)
        self._push_rebuilt(rebuilt)
        return True

    def _fec_data(self, t: int, first_key: int, pkt: Packet) -> None:
        assert self._fec is not None
        if not self._rebuilding:  # a rebuilt packet is already a share of its block
            self._push_rebuilt(self._fec.data(t, first_key, pkt))

    def _push_rebuilt(self, packets: list[tuple[int, Packet]]) -> None:
        """DATA packets a fec group rebuilt: pushed like received ones, arriving when the
        clock says their frame was sent (so they never move it, nor vote on it)."""
        if not packets or self._anchor is None:
            return
        c = self.config
        was = self._rebuilding, self._replaying  # (nested: waiting parity replayed inside)
        self._rebuilding = self._replaying = True
        try:
            for t, p in packets:
                self.push_packet(p, self._anchor + c.schedule.tick_of(t) / c.fps)
        finally:
            self._rebuilding, self._replaying = was

    def _vote(self, bad: bool, fits_ring: bool, arrival: float) -> bool:
        """Whether the clock or the playout point is wrong: over REANCHOR_S from the first
        packet that did not fit them, fewer fitted than did not, and fewer than FIT_SHARE
        of what the stream sends. (A spoof now and then cannot hold a wrong clock; a flood
        of spoofs cannot displace a right one while the genuine stream arrives.)"""
        if self._vote_since is None:
            self._vote_since, self._n_bad, self._n_good, self._all_late = arrival, 0, 0, True
        if bad:
            self._n_bad += 1
            self._all_late = self._all_late and fits_ring
        else:
            self._n_good += 1
        if arrival - self._vote_since < REANCHOR_S:
            return False
        # wrong only if hardly anything fitted: far fewer packets than the stream sends
        # (so a flood of spoofs cannot outvote a genuine stream that still arrives), and
        # fewer than did not fit (so a spoof now and then cannot hold a wrong clock)
        expected = self.config.packets_per_frame * self.config.fps * REANCHOR_S
        wrong = self._n_good < min(self._n_bad, FIT_SHARE * expected)
        self._vote_since = None
        if not wrong:
            self._misfits.clear()
        return wrong

    def _reanchor(self) -> bool:
        """The clock or the playout point is wrong (a first packet stalled, a spoof set them
        before the genuine stream began or moved the clock): not the stream. Set them again,
        as a late join would, from the packets that did not fit and agree with each other
        (the offset to the sender's schedule of most of them: a spoof among them does not),
        replayed in arrival order, so nothing of the genuine stream is lost. If they were
        all merely late (the clock too early), the playout point only moves forward."""
        run = list(self._misfits)
        self._misfits.clear()
        all_late, old_next = self._all_late, self.next_out
        median = float(np.median([o for _, _, o in run]))
        self._anchor = self._anchor0 = None
        self.next_out = None
        if not all_late:
            self._ref_frame = None
            self.stream_end, self._newest_keys = None, -1  # (a spoof may have set them)
            self._newest_tick = -(1 << 62)
        self.stats.reanchored += 1
        ok = False
        self._replaying = True  # a packet that does not fit now is dropped, not buffered
        try:
            for p, at, o in run:
                if abs(o - median) <= self.max_early_s:
                    ok = self.push_packet(p, at) or ok
        finally:
            self._replaying = False
        if all_late and old_next is not None and (self.next_out or 0) < old_next:
            self.next_out = old_next  # never play a frame twice
        return ok

    @property
    def last_frame(self) -> int | None:
        """The newest frame a packet has carried (``None`` before any)."""
        return self._ref_frame

    def _misfit(self, t: int, send_t: float, arrival: float) -> str | None:
        """Why frame ``t`` (sent at ``send_t`` on the sender's schedule) does not fit the
        clock and the playout point, or ``None``: ``early`` (the sender cannot have sent it
        yet), ``late`` (behind the ring: its frame played long ago), ``too far`` (ahead of
        the ring)."""
        if self._anchor0 is not None and send_t - (arrival - self._anchor0) > self.max_early_s:
            return "early"
        if self.next_out is None or self._anchor is None:
            return None
        if t < self.next_out - self.back:
            return "late"
        if t >= self.next_out + self.ring - self.back - 1:
            return "too far"
        return None

    def _count_misfit(self, misfit: str) -> bool:
        """Count a packet that did not fit; whether it counts as accepted (a late or too
        far packet is well formed, only useless; an early one is refused)."""
        if misfit == "early":
            self.stats.rejected["key time ahead of the clock"] += 1
            return False
        if misfit == "late":
            self.stats.late += 1
        else:
            self.stats.too_far += 1
        return True

    def _slot(self, t: int) -> int:
        s = t % self.ring
        if self._frame_of[s] != t:
            self._frame_of[s] = t
            self._have[s] = False
            self._red_have[s] = False
            self._status[s] = 0
            self._guess[s] = False
        return s

    # -- output -------------------------------------------------------------------------------
    def deadline(self, t: int) -> float | None:
        """When frame ``t`` is due, on the caller's clock (``None`` before any packet)."""
        if self._anchor is None:
            return None
        return self._anchor + (t + self.config.latency_frames) / self.config.fps + self.margin_s

    def _note_end(self, pkt: Packet, t: int, lead_in: bool) -> None:
        """What accepted packet ``pkt`` of frame ``t`` tells of the stream's end. A slot
        flagged absent for an offset whose frame ``t + d`` is not before the stream is after
        its end (the encoder leaves out only those: ``StreamEncoder._absent``), and a LEAD_IN
        packet with trailing offsets is a frame after the end (a lead-out). A frame's keys at
        or past the bound prove it wrong (a stale or spoofed packet): it is dropped then,
        and none below the newest keys is taken, nor one from a packet the sender's
        schedule sent before those keys (a genuine end comes in the stream's last packets;
        the review's spoof of an old frame during an outage had held the playout)."""
        tick = self.config.schedule.tick_of(t) if t >= 0 else t
        if not lead_in:
            if self.stream_end is not None and t >= self.stream_end:
                self.stream_end = None
            self._newest_keys = max(self._newest_keys, t)
            self._newest_tick = max(self._newest_tick, tick)
        offsets = self.config.offsets
        ends = [t + d for i, d in enumerate(offsets) if pkt.header.absent >> i & 1 and t + d >= 0]
        if lead_in and offsets and offsets[0] < 0:
            ends.append(t)
        if ends:
            self._end_at(min(ends), tick)

    def _end_at(self, end: int, tick: int) -> None:
        """A packet the sender's schedule sent at ``tick`` says the stream ends before frame
        ``end``: taken unless keys of a frame from ``end`` on came already, or the packet
        was sent before the newest keys' (_note_end)."""
        if tick >= self._newest_tick and end > self._newest_keys:
            self.stream_end = end if self.stream_end is None else min(self.stream_end, end)

    def pop(self, now: float, skip_stale: bool = True) -> list[OutputFrame]:
        """Every frame whose deadline has passed, in order; after a stall (or a clock set
        again) only the last MAX_CATCH_UP_S of them, the rest counted as skipped. (Before the
        first frame, all of them: a known start frame means the whole recording is wanted;
        and all of them with ``skip_stale`` off, for packets replayed on their own
        timeline.)"""
        out: list[OutputFrame] = []
        if self.next_out is None or self._anchor is None or not self._keys_seen:
            return out
        c = self.config
        latest = int(np.floor((now - self._anchor - self.margin_s) * c.fps)) - c.latency_frames
        oldest = latest - int(MAX_CATCH_UP_S * c.fps)
        stall = self.stats.frames or self.start_frame is None  # not a known start
        if self.stream_end is not None:  # (no frame after the end is skipped: none exists)
            oldest = min(oldest, self.stream_end)
        if skip_stale and stall and self.next_out < oldest:
            self.stats.frames_skipped += oldest - self.next_out
            self.next_out = oldest
        while self.next_out is not None:
            if self.stream_end is not None and self.next_out >= self.stream_end:
                break  # (the sender's stream has ended: its last frame has played)
            dl = self.deadline(self.next_out)
            if dl is None or dl > now:
                break
            # the last tick whose packets are in by now: frame t's deadline allows one
            # period for the last packet of tick t + latency - 1 (Schedule.latency_frames)
            out.append(self._decode_frame(self.next_out, latest + c.latency_frames - 1))
            self.next_out += 1
        return out

    def flush(self, up_to: int, early: bool = True) -> list[OutputFrame]:
        """Decode every frame below ``up_to`` regardless of the clock (end of a recording:
        everything is in, and the early pass decodes every later frame first, unbounded;
        ``early`` off for a flush inside the live loop, which must stay bounded)."""
        out = []
        tick = END_TICK if early else None
        while self.next_out is not None and self.next_out < up_to:
            out.append(self._decode_frame(self.next_out, tick))
            self.next_out += 1
        return out

    def _llr_s(self) -> float:
        return self._syndromes.llr_s if self.config.strategy == "ildpc" else 0.0

    def _lap(self, stage: str) -> None:
        """Add the time since the last lap to ``stage``."""
        now = _time.perf_counter()
        self.stage_s[stage] += now - self._lap_t
        self._lap_t = now

    def _decode_frame(self, t: int, tick: int | None) -> OutputFrame:
        """Frame ``t``, decoded at send tick ``tick`` (the latest whose packets can be in;
        ``None``: no early pass)."""
        t0 = self._lap_t = _time.perf_counter()
        if self._fec is not None and self.session_id is not None:
            # a fec group whose last shares were lost is rebuilt when its block is due
            self._push_rebuilt(self._fec.due(t, self.session_id, self.generation or 0))
        c = self.config
        slot = self._slot(t)
        lost = np.flatnonzero(~self._have[slot])
        self.stats.frames += 1
        self.stats.keys_lost += len(lost)
        # every lost key's interpolation, once: recovering a key of this frame changes no
        # other key's curve, so the keys left to interpolation keep these estimates
        budget: float = self.recover_budget
        self._joint_left = self.joint_budget_us
        if self._early and tick is not None:
            # a frame spends at most recover_budget over both passes: the early pass may
            # spend what frame t's own keys will not need (each counted whole, pinned or
            # not: the early pass keeps what it was measured with)
            need = int(self._red_have[slot][:, lost].any(axis=0).sum()) if len(lost) else 0
            # ...and at most one frame's keys: frames complete one a tick on average, but a
            # spread interleaver completes them in clusters, and a cluster decoded in one
            # frame period was `interactive`'s worst frame (the rest wait for the next
            # ticks; the keys of a frame cut short, for that frame's own deadline)
            used = self._decode_early(t, tick, min(max(budget - need, 0), self.k))
            budget = budget if tick >= END_TICK else budget - used
            lost = np.flatnonzero(~self._have[slot])
            self._lap("decode")  # (the early pass is decoding: bench decode's stages)
        est, sigma, held = self._curves.estimate(t, self.back, self.ahead, lost)
        self._lap("interpolate")
        if len(lost) and c.offsets:
            llr_s = self._llr_s()
            self._recover(t, slot, lost, est, sigma, budget)
            self._lap("decode")
            llr_s = self._llr_s() - llr_s  # the LLRs, a stage of their own
            self.stage_s["llr"] += llr_s
            self.stage_s["decode"] -= llr_s
        keys = np.empty((self.k, 3))
        status = np.empty(self.k, dtype=np.int8)
        jstat = np.empty(c.skeleton.n_joints, dtype=np.int8)
        n_held, n_interp = _finish_frame(
            self._vals[slot], self._status[slot], self._have[slot], lost, est, held,
            self._last_out, self._key_joint, self._parents, keys, status, jstat,
        )  # fmt: skip
        if c.has_mother:  # bones of joints with position channels, from received keys
            self._syndromes.observe(keys, status == JointStatus.RECEIVED)
        self.stats.keys_held += n_held
        self.stats.keys_interpolated += n_interp
        self._last_out = keys
        self._lap("status")
        pos, rot, root = c.layout.poses_from_keys(keys[None], self._plan)
        self._lap("ik")
        ms = (self._lap_t - t0) * 1e3
        return OutputFrame(t, pos[0], rot[0], root[0], status, jstat, keys, ms)

    @staticmethod
    def _early_frames(q: deque[int], todo: range, t: int, end: int) -> Iterator[int]:
        """The frames the early pass takes next: ``todo`` (flush), else the queue's, in
        order, each taken off it as it is handed out; one beyond ``end`` (not in the ring's
        window yet) stops it and stays queued."""
        yield from todo
        while q:
            if q[0] > end:
                return
            u = q.popleft()
            if u > t:
                yield u

    def _last_tick(self, u: int) -> int:
        """The send tick of the last packet that carries frame ``u``'s keys or redundancy."""
        return int(self.config.schedule.send_tick(u - self._carriers).max())

    def _decode_early(self, t: int, tick: int, budget: float) -> float:
        """Before frame ``t`` plays, at send tick ``tick`` (the last one whose packets can
        have come): decode the lost keys of the later frames whose every packet (data and
        redundancy) was due by then, once each, with the estimate the ring gives now.

        Why: a key a lone syndrome recovers at its own deadline comes too late to anchor
        the frames before it, which hold or extrapolate instead (a copy is taken on
        arrival); decoded here it anchors them. Keys that fail are tried again at their
        own deadline, with the better estimate. Bounded in real time: the frames completed
        by each tick played are queued (at most 1 + offsets a tick, one on average), and
        each call decodes at most ``budget`` keys (what frame ``t``'s own decoding leaves of
        recover_budget, and at most one frame's keys), so no frame costs more than one full
        pass. At the end of a recording
        (``flush``: every packet is in, no deadline) every later frame is queued at once,
        unbounded. Returns what the keys tried cost of the budget."""
        c = self.config
        q = self._early_queue
        # (frame t plays now, so next_out is t: the ring holds frames below it + ring - back)
        end = min(t + self.ahead, t + self.ring - self.back - 2)
        flushing = tick >= END_TICK
        if flushing:  # every frame not yet looked at, in order (the queue's are among them)
            q.clear()
            todo = range(max(self._early_flushed, t + 1), end + 1)
            self._early_flushed = max(self._early_flushed, end + 1)
        else:
            if tick < self._early_tick:  # the clock was set again: start over
                q.clear()
                self._early_tick = tick - 1
            # the ticks since the last call, at most EARLY_SCAN_TICKS (after a stall the
            # older frames are decoded at their deadlines)
            for tk in range(max(self._early_tick + 1, tick - EARLY_SCAN_TICKS + 1), tick + 1):
                f = c.schedule.frame_at_tick(tk)
                if f is not None:
                    q.extend(u for u in f + self._carriers if self._last_tick(u) == tk)
            self._early_tick = tick
            while q and q[0] <= t:  # played already (or now): nothing to do early
                q.popleft()
            todo = range(0)
        keys_left = budget
        used = 0.0
        frames = self._early_frames(q, todo, t, end)
        while keys_left > 0 or flushing:  # (asked for only while there is budget)
            u = next(frames, None)
            if u is None:
                break
            slot = self._slot(u)
            lost = np.flatnonzero(~self._have[slot])
            if not len(lost) or not self._red_have[slot].any():
                continue
            est, sigma, _ = self._curves.estimate(u, self.back, self.ahead, lost)
            before = self.stats.keys_recovered
            # (keys past the budget are not over it: their own deadline decodes them)
            n = self._recover(u, slot, lost, est, sigma, self.k if flushing else keys_left, True)
            keys_left -= n
            used += n
            self.stats.keys_lost += self.stats.keys_recovered - before  # (found known)
        return used

    def _rest_keys(self) -> FloatArray:
        """Key values of the rest pose, for keys never seen at all (start of a stream)."""
        from ..skeleton import Motion

        sk = self.config.skeleton
        rest = Motion(
            sk,
            self.config.fps,
            np.broadcast_to(np.eye(3), (1, sk.n_joints, 3, 3)).copy(),
            sk.offsets[None].copy(),
            None,
        )
        return self.config.layout.keys_from_motion(rest)[0]

    def _recover(
        self,
        t: int,
        slot: int,
        lost: NDArray[np.int64],
        est_lost: FloatArray,
        sd_lost: FloatArray,
        budget: float,
        early: bool = False,
    ) -> float:
        """Recover the ``lost`` keys of frame ``t`` whose redundancy arrived (``est_lost``,
        ``sd_lost``: their interpolation and its expected error), ``ildpc``: as many as
        ``budget`` pays for (in worst-case keys: see recover_budget; ``early``: the early
        pass, which spends by keys and whose keys past it are not lost to it); returns what
        the keys tried cost of it."""
        c = self.config
        red_have = self._red_have[slot][:, lost]  # (n_off, L)
        usable = np.flatnonzero(red_have.any(axis=0))
        if not len(usable):
            return 0.0
        if c.strategy == "duplicate":
            cand = lost[usable]
            for i in range(len(c.offsets)):
                rows = cand[self._red_have[slot, i, cand] & ~self._have[slot, cand]]
                if len(rows):
                    vals = unpack_values(c, rows, self._red[slot, i, rows])
                    ok = np.isfinite(vals).all(axis=1)  # a float32 copy can carry NaN or Inf
                    self.stats.decode_failures += int((~ok).sum())
                    self._accept(slot, rows[ok], vals[ok])
            return float(len(usable))
        # the ildpc step (codec.stream.syndromes), within the frame's budget: at the frame's
        # deadline the keys their syndromes pin down first (pinned_key_cost each: `live`,
        # whose frames' last packets carry their keys, learns of a lost frame there), then
        # the rest in key order (root and trunk first); the keys past the budget are
        # interpolated instead. The early pass spends by keys as it always did: charged by
        # cost, it decoded more keys ahead of their deadlines, with the estimates of then,
        # and 135_06 lost 7 % at 74 %/35 (README "Frame rates").
        timed = c.has_mother and not early
        pinned = self._pinned(red_have[:, usable]) if timed else np.zeros(len(usable), bool)
        pin, rest = usable[pinned], usable[~pinned]
        n_pin = min(len(pin), int(budget / self._pinned_cost))
        # rc at the deadline: as many searches as could be paid at one candidate each; the
        # kernel then charges each key what it scored and skips those the rest cannot pay
        # for at their worst (rc_candidates), so a frame whose searches are short (a good
        # estimate: most of them) decodes more keys in the same worst-case time
        per_key = self._cheapest_search if timed else 1.0
        n = min(len(rest), max(int((budget - n_pin * self._pinned_cost) / per_key), 0))
        if n_pin < len(pin) or n < len(rest):
            self.stats.keys_over_budget += 0 if early else len(usable) - n_pin - n
            usable = np.sort(np.concatenate([pin[:n_pin], rest[:n]]))
        cand = lost[usable]
        sigma = np.maximum(sd_lost[usable], self._floor[cand][:, None])
        have = self._red_have[slot][:, cand] & ~self._have[slot, cand][None]
        # the LLRs of the searches are paid first (for the keys with an estimate: the
        # others take none), and the kernel gets what is left: a frame whose searches all
        # run to their worst decodes fewer of them than `budget` (45 of 53 for 100 keys at
        # 120 fps, where the ninth session's count gave 39), one of short searches more
        llr_us = (
            _llr_us(c) * int(np.isfinite(est_lost[rest[:n]]).all(axis=1).sum()) if timed else 0.0
        )
        # (the early pass charges its keys at their worst: their retries fit in what is left)
        early_us = n * self._key_us if CHARGE_EARLY else math.inf
        res = self._syndromes.decode(
            cand,
            self._red[slot][:, cand],
            have,
            est_lost[usable],
            sigma,
            self._have[slot],
            self._vals[slot],
            budget * self._key_us - llr_us if timed else early_us,
            self._joint_left,
        )
        self._joint_left -= res.joint_us
        self.stats.decode_attempts += res.attempts
        self.stats.decode_failures += res.failures
        self.stats.keys_over_budget += res.skipped
        if res.ok.any():
            self._accept(slot, cand[res.ok], res.values[res.ok])
            self._guess[slot, cand[res.ok & res.guess]] = True
        # (rc's retries in later passes, of keys that gained an anchor or a shifted
        # estimate, are paid from the same budget: syndromes.CHARGE_RETRIES)
        if timed:
            return (llr_us + res.spent_us) / self._key_us
        return float(n)  # (by keys: nothing is pinned outside the timed pass)

    def _pinned(self, red_have: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """``rc``: which keys (columns of ``red_have (n_off, L)``) have the syndromes that
        pin them down (exact without an estimate, for a table lookup)."""
        need = self._exact_need
        return red_have.sum(axis=0) >= need if need else np.zeros(red_have.shape[1], bool)

    @cached_property
    def _syndromes(self) -> SyndromeDecoder:
        return SyndromeDecoder(self.config, rc_candidates(self.config))

    @cached_property
    def _exact_need(self) -> int:
        """``rc``: the syndromes that pin a key down (0: no early decoding)."""
        c = self.config
        if not c.has_mother or not c.mother.pins:
            return 0
        return c.mother.slices_for_exact

    def _sent_before(self, frame: int, other: int) -> bool:
        """Whether ``frame``'s own packets go out before ``other``'s (if they have not come,
        they are lost, not yet to come)."""
        sched = self.config.schedule
        return sched.tick_of(frame) < sched.tick_of(other)

    def _recover_copies(self, slot: int, i: int, key_ids: NDArray[np.int64]) -> None:
        """``duplicate``: a lost key (its packet was due before this one) takes the copy at
        once, as ``rc`` takes an exact decode, so the frames decoded before its deadline
        interpolate from it too (the copy baseline must not be weaker for want of it)."""
        cand = key_ids[~self._have[slot, key_ids]]
        if not len(cand):
            return
        vals = unpack_values(self.config, cand, self._red[slot, i, cand])
        ok = np.isfinite(vals).all(axis=1)  # a float32 copy can carry NaN or Inf
        self.stats.keys_lost += len(cand)  # counted here: its frame will find it known
        self.stats.decode_failures += int((~ok).sum())
        self._accept(slot, cand[ok], vals[ok])

    def _recover_exact(self, slots: list[int], key_ids: NDArray[np.int64]) -> None:
        """``rc``: a lost key (its packet was due before this one) whose syndromes now pin
        it down is decoded at once (exact, no estimate needed), so the frames decoded before
        its own deadline interpolate from it too. Every slot of one packet in one kernel
        call: a table lookup and XOR of rows per key (codec.ldpc.ml.decode_exact_ring)."""
        sl, ks, vals, tried = self._syndromes.decode_exact_ring(
            self._red, self._red_have, self._have, self._exact_need,
            np.array(slots, dtype=np.int64), key_ids,
        )  # fmt: skip
        self.stats.keys_lost += tried  # counted here: its frame will find it known
        self.stats.decode_attempts += tried
        self.stats.decode_failures += tried - len(ks)
        if len(ks):
            self._vals[sl, ks] = vals
            self._have[sl, ks] = True
            self._status[sl, ks] = JointStatus.RECOVERED
            self.stats.keys_recovered += len(ks)

    def _accept(self, slot: int, rows: NDArray[np.int64], vals: FloatArray) -> None:
        self._vals[slot, rows] = vals
        self._have[slot, rows] = True
        self._status[slot, rows] = JointStatus.RECOVERED
        self.stats.keys_recovered += len(rows)
