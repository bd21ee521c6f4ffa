"""The genie bound of a schedule and the share of wrong (accepted, not exact) recoveries."""

from __future__ import annotations

import numpy as np
import pytest

from codec.stream import JointStatus, StreamEncoder, preset
from codec.wire import LeadIn, Packet, PacketType
from node.sources import load_motion
from sim.channel import TraceReplay, parse_loss
from sim.experiment import Case, _init_worker, evaluate, run_case, simulate_stream
from sim.genie import (
    Recorder,
    _restored,
    _restored_in_span,
    genie_config,
    genie_mpjpe,
    wrong_share,
)

FLIP = load_motion("builtin:flip", fps=30)


def test_recorder_replays_the_same_pattern() -> None:
    rec = Recorder(parse_loss("ge:0.4,6", seed=9))
    a = [rec.lost() for _ in range(500)]
    replay = rec.replay()
    assert replay is not None and replay.pattern(500).tolist() == a
    timed = Recorder(parse_loss("ge-ms:0.4,100", seed=9))
    b = [timed.lost_at(i / 30) for i in range(300)]
    assert timed.decisions == b
    assert Recorder(parse_loss("none")).replay() is None


@pytest.mark.parametrize("name", ["default", "interactive", "paper", "live", "default-copy"])
def test_genie_stream_carries_the_same_key_groups(name: str) -> None:
    cfg = preset(name, FLIP.skeleton)
    g = genie_config(cfg)
    assert g is not None and g.strategy == "duplicate" and g.offsets == cfg.offsets
    assert (g.window, g.interleaver, g.quantizer, g.angle_quantizer) == (
        cfg.window,
        cfg.interleaver,
        cfg.quantizer,
        cfg.angle_quantizer,
    )
    assert g.latency_frames == cfg.latency_frames
    assert g.keys_per_packet == cfg.keys_per_packet
    assert g.packets_per_frame == cfg.packets_per_frame
    sent = _carried(cfg)
    rec = Recorder(parse_loss("none"))
    simulate_stream(FLIP, cfg, rec)
    assert len(sent) == len(rec.decisions)  # the run's packets, one for one
    n = FLIP.n_frames
    data = [got for got in sent if 0 <= got[0][0] < n]
    # every data packet carries every offset's slot, but where frame t + D_L is outside
    # the stream (leading: after its end; trailing: before its start)
    assert all(
        len(got) == 1 + len(cfg.offsets) or got[0][0] + cfg.lead >= n or got[0][0] - cfg.trail < 0
        for got in data
    )
    if cfg.trail:  # the lead-out (frames after the end): only redundancy, of the last frames
        after = [got[1:] for got in sent if got[0][0] >= n]
        assert sorted({t for got in after for t, _ in got}) == list(range(n - cfg.trail, n))
    else:  # the lead-in (frames -j before the stream): only redundancy, of frames D_L - j >= 0
        lead = [got[1:] for got in sent if got[0][0] < 0]
        assert sorted({t for got in lead for t, _ in got}) == list(range(cfg.lead))
    # strategies that are their own genie
    assert genie_config(preset("default-fec", FLIP.skeleton)) is None
    assert genie_config(preset("interleaved", FLIP.skeleton)) is None


def _carried(cfg: object) -> list[list[tuple[int, int]]]:
    """Per packet the run sends: (frame, first key) of its data, then of its redundancy."""
    from codec.stream import StreamConfig, StreamEncoder

    assert isinstance(cfg, StreamConfig)
    g = genie_config(cfg)
    assert g is not None
    enc = StreamEncoder(g, session_id=1)
    zero = np.zeros((g.n_keys, 3))
    ticks = [enc.push(zero) for _ in range(FLIP.n_frames)] + enc.flush_ticks()
    out = []
    for p in (p for tick in ticks for p in tick):
        pkt = Packet.parse(p)
        t, k = int.from_bytes(pkt.payload[1:3], "little"), int(pkt.payload[0])
        if pkt.kind == PacketType.LEAD_IN:  # frame -j: it carries no keys of its own
            h = pkt.header
            lead = LeadIn.parse(pkt.payload, h.count, g.fragment_layout, h.absent)
            # (trailing offsets: a frame after the stream's end, as its key time says)
            t, k = (lead.key_time if g.trail else -lead.key_time), lead.first
        red = [(t + d, k) for i, d in enumerate(g.offsets) if not pkt.header.absent >> i & 1]
        out.append([(t, k), *red])
    return out


def _genie_with(cfg: object, lost: list[bool]) -> float:
    from codec.stream import StreamConfig

    assert isinstance(cfg, StreamConfig)
    rec = Recorder(TraceReplay(np.array(lost)))
    run = simulate_stream(FLIP, cfg, rec)
    return genie_mpjpe(FLIP, cfg, rec, run)


def test_genie_restores_a_key_whose_redundancy_arrived() -> None:
    """Frame 40's data lost, the packets carrying its redundancy kept: the genie has it
    exact (as good as no loss); with those lost too, it is interpolated."""
    cfg = preset("interactive", FLIP.skeleton)
    sent = _carried(cfg)
    clean = _genie_with(cfg, [False] * len(sent))
    data40 = [got[0][0] == 40 for got in sent]
    assert _genie_with(cfg, data40) == clean
    both = [d or any(t == 40 for t, _ in got[1:]) for d, got in zip(data40, sent)]
    assert _genie_with(cfg, both) > clean


@pytest.mark.parametrize("name", ["interactive", "default"])
def test_genie_is_a_bound_on_the_decoder(name: str) -> None:
    cfg = preset(name, FLIP.skeleton)
    for seed in (1, 2):
        rec = Recorder(parse_loss("ge:0.4,4", seed))
        run = simulate_stream(FLIP, cfg, rec)
        genie = genie_mpjpe(FLIP, cfg, rec, run)
        real = evaluate(run, FLIP).mpjpe_mm
        # not a strict bound (README Not done yet): on seed 1 `interactive` decodes to
        # 21.45 mm against its genie's 22.52, all of it in frames 265-268, a flip with
        # nothing received, where the keys the genie restores around it extrapolate worse
        assert 0 < genie <= real * 1.06, (genie, real)


def test_wrong_share_counts_accepted_keys_that_are_not_exact() -> None:
    cfg = preset("interactive-copy", FLIP.skeleton)
    run = simulate_stream(FLIP, cfg, parse_loss("ge:0.3,3", 4))
    rec = run.key_status == JointStatus.RECOVERED
    n = int(rec.sum())
    assert n > 10 and wrong_share(run, FLIP) == 0.0  # a copy is always exact
    f, k = np.argwhere(rec)[0]
    run.keys[f, k, 0] += 0.01  # one recovered key 1 cm off
    assert wrong_share(run, FLIP) == pytest.approx(1 / n)
    run.key_status[:] = JointStatus.RECEIVED
    assert wrong_share(run, FLIP) == 0.0  # nothing recovered: nothing wrong


def test_sim_results_carry_wrong_share_genie_and_burst_ms() -> None:
    _init_worker({"flip": FLIP})
    r = run_case(Case("flip", "interactive", 0.3, 150.0, 1, burst_ms=True))
    assert 0.0 <= r.wrong_share <= 1.0
    assert 0 < r.genie_mpjpe_mm <= r.metrics.mpjpe_mm * 1.02
    assert np.isnan(run_case(Case("flip", "interactive", 0.3, 5.0, 1, genie=False)).genie_mpjpe_mm)
    fec = run_case(Case("flip", "interactive-fec", 0.3, 5.0, 1))
    assert fec.genie_mpjpe_mm == fec.metrics.mpjpe_mm  # an MDS code is its own genie


@pytest.mark.parametrize("name", ["live", "paper", "default"])
def test_the_genie_plays_its_frames_at_their_deadlines(
    name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The genie's copies flag every slot absent, which from a sender says the stream ends
    there (StreamDecoder.stream_end): its decoders do not read it so (infer_end), or a
    leading schedule's genie would hold the frames of an outage until the keys after it
    came, and play them late, knowing those (the fourteenth session's first run gave
    `live` 1.4 mm against 2.1)."""
    from codec.stream import StreamReceiver

    late: list[float] = []
    real = StreamReceiver.poll

    def poll(self: StreamReceiver, now: float) -> list:
        out = real(self, now)
        late.extend(now * cfg.fps - f.index - cfg.latency_frames for f in out)
        return out

    cfg = preset(name, FLIP.skeleton)
    rec = Recorder(parse_loss("ge-ms:0.3,100", seed=3))
    run = simulate_stream(FLIP, cfg, rec)
    monkeypatch.setattr(StreamReceiver, "poll", poll)
    genie_mpjpe(FLIP, cfg, rec, run)
    assert late and max(late) <= 2.0, max(late)


@pytest.mark.parametrize("name", ["live", "interactive", "live-copy"])
def test_the_span_bound_restores_every_frame_a_packet_of_its_span_could_carry(name: str) -> None:
    """The delay's bound (span): a whole frame wherever any packet came between its
    capture and its playout, a superset of what the schedule's own packets carry."""
    cfg = preset(name, FLIP.skeleton)
    g = genie_config(cfg)
    assert g is not None
    enc = StreamEncoder(g, session_id=1)
    keys = g.layout.keys_from_motion(FLIP)
    ticks = [enc.push(keys[t]) for t in range(FLIP.n_frames)] + enc.flush_ticks()
    n_packets = sum(len(tick) for tick in ticks)
    groups = -(-g.n_keys // g.keys_per_packet)
    L = cfg.latency_frames
    # one tick's packets come, every other is lost: the frames captured in its span only
    keep = 150
    lost = [i != keep for i, tick in enumerate(ticks) for _ in tick]
    got = _restored_in_span(g, ticks, lost, FLIP.n_frames)
    assert {t for t, _ in got} == set(range(keep - L + 1, keep + 1))
    assert len(got) == L * groups
    assert _restored(g, ticks, lost).keys() <= got.keys()  # (what that tick's packets carried)
    assert set(got.values()) == {keep}
    # a bursty pattern: the schedule's genie set within the span's
    pattern = parse_loss("ge:0.5,6", seed=5).pattern(n_packets).tolist()
    sched = {(t, grp) for t, grp in _restored(g, ticks, pattern) if 0 <= t < FLIP.n_frames}
    span = _restored_in_span(g, ticks, pattern, FLIP.n_frames)
    assert sched <= span.keys() and len(span) > len(sched)


def test_the_span_bound_is_no_worse_than_the_genie() -> None:
    cfg = preset("live", FLIP.skeleton)
    clean = _genie_with(cfg, [False] * len(_carried(cfg)))
    for seed in (1, 2):
        rec = Recorder(parse_loss("ge:0.3,5", seed))
        run = simulate_stream(FLIP, cfg, rec)
        genie = genie_mpjpe(FLIP, cfg, rec, run)
        span = genie_mpjpe(FLIP, cfg, rec, run, span=True)
        assert clean <= span <= genie * 1.02, (clean, span, genie)
        assert span < genie  # (live's key groups ride in different packets of a tick)


def test_sim_results_carry_the_span_bound_when_asked() -> None:
    _init_worker({"flip": FLIP})
    r = run_case(Case("flip", "live", 0.3, 100.0, 2, burst_ms=True, span=True))
    assert 0 < r.span_mpjpe_mm <= r.genie_mpjpe_mm * 1.02
    assert np.isnan(run_case(Case("flip", "live", 0.3, 5.0, 2)).span_mpjpe_mm)  # off: none
    fec = run_case(Case("flip", "live-fec", 0.3, 5.0, 2, span=True))
    assert np.isnan(fec.span_mpjpe_mm)  # (no copy stream to play it in: the copy's gives it)


@pytest.mark.parametrize("name", ["live-copy", "interactive-copy", "default-copy"])
@pytest.mark.parametrize("spec", ["ge:0.3,5", "ge-ms:0.3,100"])
def test_a_trailing_copy_is_its_own_genie(name: str, spec: str) -> None:
    """The genie is causal: a restored key reaches its decoder when the first packet that
    restored it came, as a copy reaches the copy scheme's. Before (at its data packet's
    send tick) `live-copy`'s genie knew frames up to three ticks before any packet
    carrying them was in."""
    cfg = preset(name, FLIP.skeleton)
    rec = Recorder(parse_loss(spec, seed=2))
    run = simulate_stream(FLIP, cfg, rec)
    real = evaluate(run, FLIP).mpjpe_mm
    assert genie_mpjpe(FLIP, cfg, rec, run) == pytest.approx(real, rel=1e-9)
    if name == "live-copy":  # (the longer delays' look-ahead hides the difference)
        assert genie_mpjpe(FLIP, cfg, rec, run, causal=False) < 0.9 * real


def test_interactive_copy_is_its_own_genie_at_heavy_loss() -> None:
    """At 74 %/35 the old genie (its keys at their data's send tick) missed
    `interactive-copy` by 17 mm on FLIP (seed 1: 385.0 against 367.7); the causal one is
    exact."""
    cfg = preset("interactive-copy", FLIP.skeleton)
    rec = Recorder(parse_loss("ge:0.74,35", seed=1))
    run = simulate_stream(FLIP, cfg, rec)
    real = evaluate(run, FLIP).mpjpe_mm
    assert genie_mpjpe(FLIP, cfg, rec, run) == pytest.approx(real, rel=1e-9)
    assert abs(genie_mpjpe(FLIP, cfg, rec, run, causal=False) - real) > 5.0


def test_the_genie_starts_playing_when_the_run_s_first_data_came() -> None:
    """Every packet of frames 0-11 lost (the lead-in's came: frames 0-2 are recoverable):
    the run's decoder plays nothing before its first DATA packet, then the overdue frames at
    once. The genie's starts at the same tick, and restores what the run recovered, so the
    two are equal; it had played them on time (0.72 mm against the run's 0.97 here, and on
    other patterns worse than the run: the fifteenth session's review)."""
    cfg = preset("live", FLIP.skeleton)
    sent = _carried(cfg)
    lost = [0 <= got[0][0] < 12 for got in sent]
    rec = Recorder(TraceReplay(np.array(lost)))
    run = simulate_stream(FLIP, cfg, rec)
    real = evaluate(run, FLIP).mpjpe_mm
    assert (run.key_status[:3] == JointStatus.RECOVERED).all()  # (the lead-in's frames)
    assert genie_mpjpe(FLIP, cfg, rec, run) == pytest.approx(real, rel=1e-9)
    assert genie_mpjpe(FLIP, cfg, rec, run, span=True) == pytest.approx(real, rel=1e-9)
