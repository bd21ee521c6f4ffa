"""LEAD_IN packets: the redundancy of a session's first frames, sent before the stream.

Frame t's redundancy at offset D_L rides with frame t - D_L, so without them the frames
0 .. D_L - 1 of every session had less protection than the rest (no carrier at all for
frames 0 .. min(D_L) - 1), while the last frames' slots went out as zeros.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from codec.errors import FragmentError
from codec.interleave import Schedule
from codec.skeleton import positions
from codec.stream import (
    JointStatus,
    OutputFrame,
    StreamConfig,
    StreamDecoder,
    StreamEncoder,
    preset,
)
from codec.wire import (
    PACKET_OVERHEAD,
    FragmentLayout,
    Fragments,
    LeadIn,
    Packet,
    PacketHeader,
    PacketType,
)
from sim.synth import builtin_motion
from tests.codec import LEADING_RC

WALK = builtin_motion("walk", fps=30, seconds=8)


def _preset(name: str) -> StreamConfig:
    """Preset ``name`` on WALK; ``default`` with its leading schedule (LEADING_RC: the
    lead-in is for syndromes that lead the data)."""
    return preset(name, WALK.skeleton, fps=WALK.fps, **(LEADING_RC if name == "default" else {}))


@pytest.mark.parametrize(
    ("kind", "window", "lead"), [("spread", 120, 60), ("none", 1, 3), ("random", 11, 8)]
)
def test_every_lead_in_frame_has_an_idle_tick_before_the_first_block(
    kind: str, window: int, lead: int
) -> None:
    sched = Schedule(kind, window, lead, seed=3)
    first_data = int(sched.send_tick(0 if kind == "none" else int(sched.perm[0])))
    ticks = {j: t for t in range(first_data + window) if (j := sched.lead_in_at(t)) is not None}
    assert sorted(ticks) == list(range(1, lead + 1))
    for j, tick in ticks.items():
        assert tick == int(sched.send_tick(-j)) and 0 <= tick < first_data
        assert sched.frame_at_tick(tick) is None  # no DATA frame is due then
        assert lead - j <= tick  # every frame it protects (<= lead - j) is captured by then


@pytest.mark.parametrize(
    ("kind", "window", "lead"), [("spread", 140, 21), ("none", 1, 12), ("random", 42, 32)]
)
def test_one_frame_s_send_tick_in_plain_integers_is_the_array_s(
    kind: str, window: int, lead: int
) -> None:
    """The receiver's per-packet ``tick_of`` gives what ``send_tick`` gives, for lead-in
    frames (negative) and frames blocks apart, as a plain int."""
    sched = Schedule(kind, window, lead, seed=5)
    frames = np.arange(-lead, 5 * window + 7)
    ticks = [sched.tick_of(int(f)) for f in frames]
    assert all(type(t) is int for t in ticks)
    assert ticks == sched.send_tick(frames).tolist()


def test_absent_slots_are_left_out_of_the_fragments() -> None:
    lay = FragmentLayout(n_keys=8, value_bytes=6, n_offsets=3, redundancy_bytes=4)
    red = np.arange(3 * 5 * 4, dtype=np.uint8).reshape(3, 5, 4)
    frags = Fragments(np.arange(5), 77, np.ones((5, 6), np.uint8), red, absent=0b101)
    raw = frags.pack()
    assert len(raw) == 5 * (3 + 6 + 4) == 5 * lay.size_for(0b101)
    back = Fragments.parse(raw, 5, lay, 0b101)
    assert np.array_equal(back.redundancy[1], red[1])
    assert not back.redundancy[0].any() and not back.redundancy[2].any()
    with pytest.raises(FragmentError, match="expected"):
        Fragments.parse(raw, 5, lay, 0)  # the mask decides the size: nothing is guessed
    with pytest.raises(FragmentError, match="offsets the stream does not have"):
        Fragments.parse(raw, 5, lay, 0b1000)
    # a LEAD_IN payload: j and the first key once, then only the slots present
    lead = LeadIn(3, 2, red, absent=0b001)
    raw = lead.pack()
    assert len(raw) == 3 + 5 * 2 * 4
    back_l = LeadIn.parse(raw, 5, lay, 0b001)
    assert (back_l.key_time, list(back_l.key_ids)) == (3, [2, 3, 4, 5, 6])
    assert np.array_equal(back_l.redundancy[1:], red[1:]) and not back_l.redundancy[0].any()
    with pytest.raises(FragmentError, match="key id out of range"):
        LeadIn.parse(raw, 5, FragmentLayout(6, 6, 3, 4), 0b001)
    for cut in range(len(raw)):
        with pytest.raises(FragmentError):
            LeadIn.parse(raw[:cut], 5, lay, 0b001)


def _stream(cfg: StreamConfig, lead_in: bool) -> list[tuple[int, bytes]]:
    """Every packet of WALK's stream with its send tick."""
    enc = StreamEncoder(cfg, session_id=5, lead_in=lead_in)
    keys = cfg.layout.keys_from_motion(WALK)
    out = [(t, p) for t in range(WALK.n_frames) for p in enc.push(keys[t])]
    for i, tick in enumerate(enc.flush_ticks()):
        out += [(WALK.n_frames + i, p) for p in tick]
    return out


@pytest.mark.parametrize("name", ["default", "duplicate", "paper", "live"])
def test_lead_in_carries_what_the_stream_end_leaves_out(name: str) -> None:
    cfg = _preset(name)
    with_lead = _stream(cfg, True)
    without = _stream(cfg, False)
    kinds = [Packet.parse(p).kind for _, p in with_lead]
    lead_pkts = [
        Packet.parse(p) for _, p in with_lead if Packet.parse(p).kind == PacketType.LEAD_IN
    ]
    assert kinds.index(PacketType.DATA) > max(
        i for i, k in enumerate(kinds) if k == PacketType.LEAD_IN
    )
    # one LEAD_IN frame per j = 1 .. lead, each with the slots of the offsets >= j
    per = -(-cfg.n_keys // cfg.keys_per_packet)
    assert len(lead_pkts) == cfg.lead * per
    slots = sum(
        len(cfg.fragment_layout.present(p.header.absent)) * p.header.count for p in lead_pkts
    )
    assert slots == sum(cfg.offsets) * cfg.n_keys
    # bytes: the slots the stream's end leaves out (they went out as zeros before) are
    # exactly as many as the lead-in carries, so over a session the lead-in costs only
    # its packets' headers and fragment heads
    n_off, rb = len(cfg.offsets), cfg.redundancy_bytes
    data = [Packet.parse(p) for _, p in without]
    left_out = sum(
        (n_off - len(cfg.fragment_layout.present(p.header.absent))) * p.header.count * rb
        for p in data
        if p.kind == PacketType.DATA
    )
    assert left_out == slots * rb
    extra = sum(len(p) for _, p in with_lead) - sum(len(p) for _, p in without)
    heads = len(lead_pkts) * (PACKET_OVERHEAD + 3)
    assert extra == heads + left_out
    assert heads < 0.01 * sum(len(p) for _, p in without)


def _play(
    dec: StreamDecoder,
    packets: list[tuple[int, bytes]],
    drop: Callable[[Packet], bool] = lambda pkt: False,
) -> list[OutputFrame]:
    """Push each packet at its send tick (no network delay), playing frames as they fall
    due; the rest at the end."""
    out: list[OutputFrame] = []
    for tick, raw in packets:
        pkt = Packet.parse(raw)
        out += dec.pop(tick / dec.config.fps)
        if not drop(pkt):
            assert dec.push_packet(pkt, tick / dec.config.fps)
    return out + dec.flush(WALK.n_frames)


@pytest.mark.parametrize("name", ["default", "duplicate"])
def test_first_frames_come_back_from_the_lead_in(name: str) -> None:
    """Every DATA packet of frames below the lead is lost; the rest arrive. With the
    lead-in, frames 0 .. D_2 - 1 (two or more slices or a copy from it) are exact."""
    cfg = _preset(name)
    truth = cfg.layout.keys_from_motion(WALK)
    exact_upto = sorted(cfg.offsets)[-2] if name == "default" else cfg.lead
    results = {}
    lay = cfg.fragment_layout

    def first_data(pkt: Packet) -> bool:
        if pkt.kind != PacketType.DATA:
            return False
        frags = Fragments.parse(pkt.payload, pkt.header.count, lay, pkt.header.absent)
        return frags.key_time < cfg.lead

    for lead_in in (True, False):
        dec = StreamDecoder(cfg, session_id=5, margin_s=0.0, start_frame=0)
        out = _play(dec, _stream(cfg, lead_in), first_data)
        assert [o.index for o in out] == list(range(WALK.n_frames))
        results[lead_in] = np.array([o.key_status for o in out[:exact_upto]])
        if lead_in:
            keys = np.array([o.keys for o in out[:exact_upto]])
            q = cfg.quantizer
            assert np.array_equal(keys, q.round_trip(truth[:exact_upto]))
    assert (results[True] == JointStatus.RECOVERED).all()
    assert (results[False] != JointStatus.RECOVERED).mean() > 0.5


def test_a_receiver_that_starts_on_a_lead_in_packet_plays_from_frame_0() -> None:
    cfg = preset("live", WALK.skeleton, fps=WALK.fps)  # window 1: a block is one frame
    dec = StreamDecoder(cfg, session_id=5, margin_s=0.0)  # start unknown, as a node
    out = _play(dec, _stream(cfg, True))
    assert [o.index for o in out] == list(range(WALK.n_frames))
    assert all((o.key_status == JointStatus.RECEIVED).all() for o in out)


def test_bad_lead_in_packets_are_refused_by_name() -> None:
    cfg = _preset("default")
    lay = cfg.fragment_layout
    k = 4
    red = np.zeros((len(cfg.offsets), k, cfg.redundancy_bytes), np.uint8)

    def packet(j: int, absent: int) -> bytes:
        head = PacketHeader(PacketType.LEAD_IN, 5, 0, 0, k, absent)
        return Packet(head, LeadIn(j, 0, red, absent).pack()).pack()

    dec = StreamDecoder(cfg, session_id=5, margin_s=0.0, start_frame=0)
    d0 = cfg.offsets[0]
    assert not dec.push(packet(0, 0), 0.0)  # frame 0 is no lead-in frame
    assert not dec.push(packet(d0 + 1, 0), 0.0)  # a slot of offset d0 < j: before frame 0
    assert not dec.push(packet(1, (1 << len(cfg.offsets)) - 1), 0.0)  # nothing in it
    assert dec.stats.rejected["lead-in frame out of range"] == 3
    assert dec.push(packet(d0 + 1, 0b001), 0.0)  # the same with offset d0's slot absent
    assert len(lay.present(0b001)) == len(cfg.offsets) - 1


def test_no_frame_plays_before_the_sessions_first_key() -> None:
    """A LEAD_IN packet sets the clock, but while every DATA packet is lost there is no
    value to show: the frames due meanwhile wait (rather than show the rest pose at the
    origin) and play from the first key that arrives."""
    cfg = preset("live", WALK.skeleton, fps=WALK.fps)
    dec = StreamDecoder(cfg, session_id=5, margin_s=0.0, start_frame=0)
    first_data = 20  # every DATA packet sent before this tick is lost
    played_at: dict[int, int] = {}
    truth = positions(WALK)
    for tick, raw in _stream(cfg, True):
        for o in dec.pop(tick / cfg.fps):
            played_at[o.index] = tick
            assert np.abs(o.positions - truth[o.index]).max() < 1.0
        pkt = Packet.parse(raw)
        if pkt.kind == PacketType.DATA and tick < first_data:
            continue
        dec.push_packet(pkt, tick / cfg.fps)
    assert min(played_at.values()) >= first_data
    assert sorted(played_at) == list(range(len(played_at)))  # from frame 0, none skipped
    assert len(played_at) > first_data
