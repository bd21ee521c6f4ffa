"""Trailing redundancy offsets (D_L < 0): frame t carries the redundancy of frame t - |D_L|.

The paper's offsets lead: frame t's syndromes ride with frame t - D_L, sent before its data,
so a frame's data waits D_L frames and a lone syndrome of a lost key meets an estimate with
little look-ahead. Trailing offsets send the data first and the redundancy after it, at the
same delay; the last frames' redundancy goes out after the stream in lead-out packets.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from codec.errors import ConfigError
from codec.stream import (
    JointStatus,
    OutputFrame,
    StreamConfig,
    StreamDecoder,
    StreamEncoder,
    preset,
)
from codec.stream.config import NUDGE_MAX, preset_at
from codec.wire import Fragments, LeadIn, Packet, PacketType
from sim.synth import builtin_motion

WALK = builtin_motion("walk", fps=30, seconds=6)


def _cfg(**kw: object) -> StreamConfig:
    return preset("interactive", WALK.skeleton, fps=WALK.fps, **kw)


def _stream(cfg: StreamConfig) -> list[tuple[int, bytes]]:
    enc = StreamEncoder(cfg, session_id=9)
    keys = cfg.layout.keys_from_motion(WALK)
    out = [(t, p) for t in range(WALK.n_frames) for p in enc.push(keys[t])]
    for i, tick in enumerate(enc.flush_ticks()):
        out += [(WALK.n_frames + i, p) for p in tick]
    return out


def _play(
    cfg: StreamConfig,
    packets: list[tuple[int, bytes]],
    drop: Callable[[Packet], bool] = lambda pkt: False,
) -> tuple[list[OutputFrame], StreamDecoder]:
    dec = StreamDecoder(cfg, session_id=9, margin_s=0.0, start_frame=0)
    out: list[OutputFrame] = []
    for tick, raw in packets:
        pkt = Packet.parse(raw)
        out += dec.pop(tick / cfg.fps)
        if not drop(pkt):
            dec.push_packet(pkt, tick / cfg.fps)
    return out + dec.flush(WALK.n_frames), dec


def test_offsets_of_both_signs_and_too_long_trails_are_refused() -> None:
    with pytest.raises(ConfigError, match="mix signs"):
        _cfg(window=1, interleaver="none", offsets=(-2, 5))
    with pytest.raises(ConfigError, match="trailing offset"):
        _cfg(window=1, interleaver="none", offsets=(-2, -5000))
    # a trailing offset is not bound by the window (the paper's D_L <= D_I is for leading)
    cfg = _cfg(window=5, offsets=(-6, -13, -20))
    assert (cfg.lead, cfg.trail) == (0, 20)
    assert cfg.latency_frames == 2 * 5 + 20 - 1
    with pytest.raises(ConfigError, match="exceeds the interleaving window"):
        _cfg(window=5, offsets=(6, 13, 20))


def test_the_config_travels_to_a_receiver_with_its_trailing_offsets() -> None:
    cfg = _cfg(window=1, interleaver="none", offsets=(-10, -20, -28))
    back = StreamConfig.from_bytes(cfg.to_bytes())
    assert back.offsets == (-10, -20, -28) and back.config_hash == cfg.config_hash


@pytest.mark.parametrize("strategy", ["ildpc", "duplicate"])
def test_data_goes_first_and_every_frame_arrives_exact(strategy: str) -> None:
    cfg = _cfg(strategy=strategy, window=1, interleaver="none", offsets=(-3, -7, -12))
    packets = _stream(cfg)
    data_ticks: dict[int, int] = {}
    for tick, raw in packets:
        pkt = Packet.parse(raw)
        if pkt.kind == PacketType.DATA:
            h = pkt.header
            f = Fragments.parse(pkt.payload, h.count, cfg.fragment_layout, h.absent)
            data_ticks.setdefault(f.key_time, tick)
    assert data_ticks[0] == 0 and data_ticks[50] == 50  # no lead: sent as captured
    out, _ = _play(cfg, packets)
    assert [o.index for o in out] == list(range(WALK.n_frames))
    truth = cfg.quantizer.round_trip(cfg.layout.keys_from_motion(WALK))
    assert all((o.key_status == JointStatus.RECEIVED).all() for o in out)
    assert np.array_equal(np.array([o.keys for o in out]), truth)


@pytest.mark.parametrize("strategy", ["ildpc", "duplicate"])
def test_the_last_frames_come_back_from_the_lead_out(strategy: str) -> None:
    """Every DATA packet of the last 6 frames is lost: their redundancy rides with frames
    after the stream's end (lead-out packets), and two syndromes or a copy make them exact."""
    cfg = _cfg(strategy=strategy, window=1, interleaver="none", offsets=(-2, -4, -9))
    n = WALK.n_frames
    lay = cfg.fragment_layout

    def last_data(pkt: Packet) -> bool:
        if pkt.kind != PacketType.DATA:
            return False
        f = Fragments.parse(pkt.payload, pkt.header.count, lay, pkt.header.absent)
        return f.key_time >= n - 6

    packets = _stream(cfg)
    outs = [
        LeadIn.parse(p.payload, p.header.count, lay, p.header.absent).key_time
        for p in (Packet.parse(raw) for _, raw in packets)
        if p.kind == PacketType.LEAD_IN
    ]
    assert sorted(set(outs)) == list(range(n, n + 9))  # the frames after the end
    out, dec = _play(cfg, packets, last_data)
    assert [o.index for o in out] == list(range(n))
    tail = np.array([o.key_status for o in out[-6:]])
    assert (tail == JointStatus.RECOVERED).all()
    truth = cfg.quantizer.round_trip(cfg.layout.keys_from_motion(WALK)[-6:])
    assert np.array_equal(np.array([o.keys for o in out[-6:]]), truth)
    assert not dec.stats.rejected


@pytest.mark.parametrize("name", ["interactive", "interactive-copy", "default-copy"])
def test_a_trailing_preset_at_another_rate_keeps_its_times(name: str) -> None:
    ref = preset_at(name, 30.0)
    for fps in (60.0, 120.0):
        f = preset_at(name, fps)
        assert all(d < 0 for d in f["offsets"]) and len(f["offsets"]) == len(ref["offsets"])
        cfg = preset(name, WALK.skeleton, fps=fps)
        # no more delay than at 30 fps, and within a frame or two of it
        assert cfg.latency_s <= preset(name, WALK.skeleton).latency_s + 1e-9
        assert cfg.latency_s >= preset(name, WALK.skeleton).latency_s - 2.0 / fps
        # the offsets keep their times (the last one may give a frame to the window), moved
        # by up to NUDGE_MAX frames off one residue (tests/codec/test_presets.py)
        most = (1.0 + NUDGE_MAX) / fps
        assert abs(f["offsets"][0] / fps - ref["offsets"][0] / 30.0) < most


def test_a_receiver_whose_first_packets_were_lost_still_plays_from_frame_0() -> None:
    """A node does not know where the stream starts; its first packet is frame 6's. That
    packet, and those after it, carry the redundancy of frames 0 .. 5, so it plays them."""
    cfg = _cfg(strategy="duplicate", window=1, interleaver="none", offsets=(-7, -12))
    lay = cfg.fragment_layout

    def first_data(pkt: Packet) -> bool:
        if pkt.kind != PacketType.DATA:
            return False
        f = Fragments.parse(pkt.payload, pkt.header.count, lay, pkt.header.absent)
        return f.key_time < 6

    dec = StreamDecoder(cfg, session_id=9, margin_s=0.0)  # start unknown, as a node
    out = []
    for tick, raw in _stream(cfg):
        pkt = Packet.parse(raw)
        out += dec.pop(tick / cfg.fps)
        if not first_data(pkt):
            dec.push_packet(pkt, tick / cfg.fps)
    out += dec.flush(WALK.n_frames)
    assert [o.index for o in out] == list(range(WALK.n_frames))
    assert (np.array([o.key_status for o in out[:6]]) == JointStatus.RECOVERED).all()


def test_the_first_frames_send_no_slots_for_frames_before_the_stream() -> None:
    cfg = _cfg(window=1, interleaver="none", offsets=(-3, -7, -12))
    absent = {}
    for _, raw in _stream(cfg):
        pkt = Packet.parse(raw)
        if pkt.kind == PacketType.DATA:
            h = pkt.header
            f = Fragments.parse(pkt.payload, h.count, cfg.fragment_layout, h.absent)
            absent[f.key_time] = h.absent
    assert absent[0] == 0b111 and absent[3] == 0b110 and absent[7] == 0b100
    assert absent[12] == 0 and absent[100] == 0


def test_a_late_replayed_packet_leaves_newer_frames_alone() -> None:
    """With trailing offsets a packet's redundancy targets frames |D_L| before it. One
    replayed 20 frames after its frame played reaches behind the ring (frame - 120 is past
    the look-back), into the slot of a frame received but not yet played: it must not
    clear that frame's keys."""
    long_walk = builtin_motion("walk", fps=30, seconds=20)
    cfg = preset(
        "interactive", long_walk.skeleton, strategy="duplicate", window=1,
        interleaver="none", offsets=(-10, -120),
    )  # fmt: skip
    enc = StreamEncoder(cfg, session_id=9)
    keys = cfg.layout.keys_from_motion(long_walk)
    dec = StreamDecoder(cfg, session_id=9, margin_s=0.0, start_frame=0)
    sent: dict[int, Packet] = {}
    out: list[OutputFrame] = []
    ticks = [enc.push(keys[t]) for t in range(long_walk.n_frames)] + enc.flush_ticks()
    for tick, tick_packets in enumerate(ticks):
        out += dec.pop(tick / cfg.fps)
        for raw in tick_packets:
            pkt = Packet.parse(raw)
            if pkt.kind == PacketType.DATA:
                h = pkt.header
                f = Fragments.parse(pkt.payload, h.count, cfg.fragment_layout, h.absent)
                sent[f.key_time] = pkt
            dec.push_packet(pkt, tick / cfg.fps)
        if tick == 300:
            assert dec.next_out is not None
            stale = dec.next_out - 20
            late_before = dec.stats.late
            assert dec.push_packet(sent[stale], tick / cfg.fps)  # kept, as late
            assert dec.stats.late == late_before + 1
    out += dec.flush(long_walk.n_frames)
    truth = cfg.quantizer.round_trip(keys)
    assert [o.index for o in out] == list(range(long_walk.n_frames))
    assert all((o.key_status == JointStatus.RECEIVED).all() for o in out)
    assert np.array_equal(np.array([o.keys for o in out]), truth)


def test_a_delay_beyond_what_a_receiver_takes_is_refused() -> None:
    from codec.stream.schema import MAX_LATENCY_FRAMES, MAX_WINDOW

    ok = _cfg(window=MAX_WINDOW, interleaver="spread", offsets=(-(MAX_WINDOW),))
    assert ok.latency_frames == MAX_LATENCY_FRAMES
    from codec.stream.decoder import RING_MOST

    assert StreamDecoder(ok).ring <= RING_MOST  # within the rings a receiver had
    with pytest.raises(ConfigError, match="exceeds the"):
        _cfg(window=MAX_WINDOW, interleaver="spread", offsets=(-(MAX_WINDOW + 1),))


def test_the_genie_restores_the_last_frames_from_the_lead_out() -> None:
    """The genie (sim.genie) reads a lead-out packet as the frame after the stream's end that
    it stands for: the last frames, their data lost, are restored from it."""
    from sim.channel import NoLoss, TraceReplay
    from sim.experiment import evaluate, simulate_stream
    from sim.genie import Recorder, genie_mpjpe

    cfg = _cfg(window=1, interleaver="none", offsets=(-2, -4, -9))
    n, lay = WALK.n_frames, cfg.fragment_layout
    lost = []
    for _, raw in _stream(cfg):
        pkt = Packet.parse(raw)
        h = pkt.header
        is_last = pkt.kind == PacketType.DATA and (
            Fragments.parse(pkt.payload, h.count, lay, h.absent).key_time >= n - 6
        )
        lost.append(is_last)
    rec = Recorder(TraceReplay(np.array(lost)))
    run = simulate_stream(WALK, cfg, rec)
    clean = evaluate(simulate_stream(WALK, cfg, NoLoss()), WALK).mpjpe_mm
    assert genie_mpjpe(WALK, cfg, rec, run) == pytest.approx(clean, abs=1e-9)
