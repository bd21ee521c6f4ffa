"""Early decoding (``rc``): a lost key one syndrome slice can recover is decoded as soon as
the last packet that could carry it was due, not at its own deadline, so the frames before
it interpolate towards it instead of coasting on from the last keys they had (measured on
the tuning clips, when such keys were held still: ``default`` at 74 %/35 went from 1.54x to
1.12x the copy baseline's MPJPE, since a copy was always taken on arrival)."""

from __future__ import annotations

import numpy as np
import pytest

from codec.stream import JointStatus, StreamConfig, StreamDecoder, StreamEncoder, decoder, preset
from codec.wire import Fragments, Packet, PacketHeader, PacketType
from sim.synth import builtin_motion
from tests.codec import LEADING_RC

WALK = builtin_motion("walk", fps=30, seconds=20)
A = 300  # the last frame whose keys arrive; frame A plays (tick A + latency) mid-stream
U = A + 4  # a later frame of which one syndrome slice arrives, and nothing else


def _scenario(cfg: StreamConfig, raw: bytes, u_data: bool) -> tuple[Packet, int] | None:
    """One packet of the scenario (its key time), or None where it is lost: frames <= A
    arrive whole, and of the later frames only frame U's slice at offset D_1 (in frame U -
    D_1's packet), and U's own data when ``u_data``."""
    pkt = Packet.parse(raw)
    if pkt.kind != PacketType.DATA:
        return None
    h = pkt.header
    f = Fragments.parse(pkt.payload, h.count, cfg.fragment_layout, h.absent)
    if f.key_time > A and not (u_data and f.key_time == U):
        return None
    absent = h.absent
    for i, d in enumerate(cfg.offsets):
        if f.key_time + d > A and not (i == 0 and f.key_time + d == U):
            absent |= 1 << i
    head = PacketHeader(h.kind, h.session, h.seq, h.generation, h.count, absent)
    body = Fragments(f.key_ids, f.key_time, f.values, f.redundancy, absent).pack()
    return Packet(head, body), f.key_time


def _play(early: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[np.ndarray, np.ndarray]:
    """WALK on ``default``'s leading schedule (LEADING_RC): frames <= A arrive whole; of
    the later frames only one slice of frame U (offset D_1, in frame U - D_1's packet)
    arrives. Returns the key status and the keys of every frame played, each packet pushed
    at its send tick."""
    monkeypatch.setattr(decoder, "EARLY_ML", early)
    cfg = preset("default", WALK.skeleton, fps=WALK.fps, **LEADING_RC)
    d0 = cfg.offsets[0]
    assert U - d0 <= A
    enc = StreamEncoder(cfg, session_id=5)
    keys = cfg.layout.keys_from_motion(WALK)
    ticks = [enc.push(keys[t]) for t in range(WALK.n_frames)] + enc.flush_ticks()
    dec = StreamDecoder(cfg, session_id=5, margin_s=0.0, start_frame=0)
    dec.infer_end = False  # (_scenario flags lost slots absent: no end of the stream)
    out = []
    for tick, packets in enumerate(ticks):
        out += dec.pop(tick / cfg.fps)
        for raw in packets:
            got = _scenario(cfg, raw, u_data=False)
            if got is not None:
                assert dec.push_packet(got[0], tick / cfg.fps)
    popped = len(out)
    out += dec.flush(WALK.n_frames)
    assert [o.index for o in out] == list(range(WALK.n_frames))
    assert popped > U  # U played at its deadline, in real time, not at the flush
    return np.array([o.key_status for o in out]), np.array([o.keys for o in out])


def test_a_lone_slice_key_anchors_the_frames_before_it(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = preset("default", WALK.skeleton, fps=WALK.fps, **LEADING_RC)
    truth = cfg.layout.keys_from_motion(WALK)
    status, keys = {}, {}
    for early in (True, False):
        status[early], keys[early] = _play(early, monkeypatch)
        assert (status[early][: A + 1] == JointStatus.RECEIVED).all()
        # frame U comes back from its one slice either way, exactly
        assert (status[early][U] == JointStatus.RECOVERED).all()
        assert np.abs(keys[early][U] - truth[U]).max() < 1e-3
        assert (status[early][U + 1 :] == JointStatus.HELD).all()
    # decoded early, frame U was known when the frames between A and U played
    between = slice(A + 1, U)
    # (most keys: a fast limb's lone slice may fail early, when the frames just before A
    # have not come yet, and be decoded at its own deadline with the better estimate)
    assert (status[True][between] == JointStatus.INTERPOLATED).mean() > 0.9
    assert (status[False][between] == JointStatus.HELD).all()
    err = {e: np.linalg.norm(keys[e][between] - truth[between], axis=-1).mean() for e in keys}
    # (late, the frames between are extrapolated from before A: 14.4 mm on this walk, where
    # holding them was 97.9 mm; early, interpolated towards U: 7.9 mm)
    assert err[True] < 0.65 * err[False]


def test_the_early_queue_is_bounded_and_starts_over_when_the_clock_is_set_again() -> None:
    """The queue holds at most EARLY_SCAN_TICKS ticks' worth of frames whatever the budget
    leaves it, and a tick before the last one scanned (the clock set again after a spoof or
    a restart) empties it and scans from there, instead of waiting for the old tick."""
    cfg = preset("default", WALK.skeleton, fps=WALK.fps, **LEADING_RC)
    dec = StreamDecoder(cfg, session_id=5, margin_s=0.0, start_frame=0)
    cap = (len(cfg.offsets) + 1) * decoder.EARLY_SCAN_TICKS
    assert dec._early_queue.maxlen == cap
    far = 1 << 20
    dec._decode_early(far - cfg.latency_frames, far, 0)  # no budget: everything stays queued
    assert 0 < len(dec._early_queue) <= cap and dec._early_tick == far
    near = cfg.latency_frames + 200
    dec._decode_early(200, near, 0)
    assert dec._early_tick == near
    assert all(200 < u <= near for u in dec._early_queue)


def test_a_genuine_key_that_comes_after_an_early_decode_replaces_a_wrong_one() -> None:
    """Frame U's data packets come late (jitter), after the early pass recovered its keys
    from one slice and before U plays. Keys decoded right stay (duplicates); keys decoded
    wrong (here: made wrong in the ring, since a wrong ML decode cannot be had on demand)
    are replaced by the packet's, and counted in ``keys_corrected``."""
    cfg = preset("default", WALK.skeleton, fps=WALK.fps, **LEADING_RC)
    enc = StreamEncoder(cfg, session_id=5)
    keys = cfg.layout.keys_from_motion(WALK)
    ticks = [enc.push(keys[t]) for t in range(WALK.n_frames)] + enc.flush_ticks()
    dec = StreamDecoder(cfg, session_id=5, margin_s=0.0, start_frame=0)
    out = []
    held_back: list[Packet] = []
    late_tick = U + cfg.latency_frames - 1  # after U's early decode, before it plays
    wrong = np.array([0, 3, 7])
    for tick, packets in enumerate(ticks):
        out += dec.pop(tick / cfg.fps)
        if tick == late_tick:
            slot = dec._slot(U)
            assert (dec._status[slot] == JointStatus.RECOVERED).all()  # decoded early
            dec._vals[slot, wrong] += 0.25
            before = dec.stats.duplicates
            for pkt in held_back:
                assert dec.push_packet(pkt, tick / cfg.fps)
            assert dec.stats.keys_corrected == len(wrong)
            assert dec.stats.duplicates - before == cfg.n_keys - len(wrong)
        for raw in packets:
            got = _scenario(cfg, raw, u_data=True)
            if got is None:
                continue
            if got[1] == U:
                assert tick < late_tick
                held_back.append(got[0])
            else:
                assert dec.push_packet(got[0], tick / cfg.fps)
    out += dec.flush(WALK.n_frames)
    frame_u = out[U]
    assert frame_u.index == U
    status = np.asarray(frame_u.key_status)
    assert (status[wrong] == JointStatus.RECEIVED).all()
    assert (np.delete(status, wrong) == JointStatus.RECOVERED).all()
    assert np.abs(frame_u.keys - keys[U]).max() < 1e-3


def test_the_early_pass_takes_at_most_one_frame_s_keys_a_frame(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """However much of recover_budget a frame leaves, its early pass decodes at most one
    frame's keys (a cluster of completed frames waits a tick or two instead of making one
    frame period the worst one), and the early pass still recovers keys."""
    from sim.channel import parse_loss
    from sim.experiment import simulate_stream

    cfg = preset("interactive", WALK.skeleton, fps=WALK.fps)
    assert decoder.recover_budget(cfg) > 2 * cfg.n_keys  # the cap, not the budget, binds
    asked, used = [], []
    real = decoder.StreamDecoder._decode_early

    def spy(self: StreamDecoder, t: int, tick: int, budget: float) -> float:
        n = real(self, t, tick, budget)
        if tick < decoder.END_TICK:
            asked.append(budget)
            used.append(n)
        return n

    monkeypatch.setattr(decoder.StreamDecoder, "_decode_early", spy)
    simulate_stream(WALK, cfg, parse_loss("ge:0.5,10", 3))
    assert asked and max(asked) <= cfg.n_keys and max(used) <= cfg.n_keys
    assert sum(used) > 0
