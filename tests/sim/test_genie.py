"""The genie bound of a schedule and the share of wrong (accepted, not exact) recoveries."""

from __future__ import annotations

import numpy as np
import pytest

from codec.stream import JointStatus, preset
from codec.wire import Packet, PacketType
from node.sources import load_motion
from sim.channel import TraceReplay, parse_loss
from sim.experiment import Case, _init_worker, evaluate, run_case, simulate_stream
from sim.genie import Recorder, genie_config, genie_mpjpe, wrong_share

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


@pytest.mark.parametrize("name", ["default", "interactive", "paper"])
def test_genie_stream_loses_the_same_packets(name: str) -> None:
    cfg = preset(name, FLIP.skeleton)
    g = genie_config(cfg)
    assert g is not None and g.strategy == "duplicate"
    assert (g.window, g.offsets, g.interleaver, g.quantizer) == (
        cfg.window,
        cfg.offsets,
        cfg.interleaver,
        cfg.quantizer,
    )
    assert g.keys_per_packet == cfg.keys_per_packet
    assert g.packets_per_frame == cfg.packets_per_frame
    # strategies that are their own genie
    dup = preset("duplicate", FLIP.skeleton)
    assert genie_config(dup) is dup
    assert genie_config(preset("default-fec", FLIP.skeleton)) is None
    assert genie_config(preset("interleaved", FLIP.skeleton)) is None


def test_genie_restores_a_key_whose_copy_arrived() -> None:
    """Frame 40's data lost, the packet carrying its redundancy kept: the genie has it
    exact even where the syndrome decoder may not; with that packet lost too, it does not."""
    cfg = preset("interactive", FLIP.skeleton)
    g = genie_config(cfg)
    assert g is not None
    # which packets carry frame 40 (its data), and which its redundancy (frame 40 - D_L)
    rec = Recorder(parse_loss("none"))
    simulate_stream(FLIP, g, rec)
    n = len(rec.decisions)
    from codec.stream import StreamEncoder

    enc = StreamEncoder(g, session_id=1)
    keys = g.layout.keys_from_motion(FLIP)
    frames: list[int] = []
    for t in range(FLIP.n_frames):
        frames += [_frame_of(p) for p in enc.push(keys[t])]
    for tick in enc.flush_ticks():
        frames += [_frame_of(p) for p in tick]
    assert len(frames) == n
    lost_data = np.array([f == 40 for f in frames])
    run = simulate_stream(FLIP, g, TraceReplay(lost_data))
    row = list(run.frame_index).index(40)
    assert np.all(run.key_status[row] == JointStatus.RECOVERED)
    d0, d1 = cfg.offsets
    both = lost_data | np.array([f in (40 - d0, 40 - d1) for f in frames])
    run = simulate_stream(FLIP, g, TraceReplay(both))
    assert np.all(run.key_status[row] >= JointStatus.INTERPOLATED)


def _frame_of(p: bytes) -> int:
    pkt = Packet.parse(p)
    assert pkt.kind == PacketType.DATA
    return int.from_bytes(pkt.payload[1:3], "little")


@pytest.mark.parametrize("name", ["interactive", "default"])
def test_genie_is_a_bound_on_the_decoder(name: str) -> None:
    cfg = preset(name, FLIP.skeleton)
    for seed in (1, 2):
        rec = Recorder(parse_loss("ge:0.4,4", seed))
        run = simulate_stream(FLIP, cfg, rec)
        genie = genie_mpjpe(FLIP, cfg, rec, run)
        real = evaluate(run, FLIP).mpjpe_mm
        assert 0 < genie <= real * 1.02, (genie, real)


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
