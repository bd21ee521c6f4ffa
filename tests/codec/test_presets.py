"""Properties of the shipped presets' schedules that no channel point of the evaluation
catches on its own."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from codec.skeleton import Motion
from codec.stream import JointStatus, StreamConfig, preset
from sim.channel import parse_loss
from sim.experiment import simulate_stream
from sim.synth import builtin_motion, builtin_skeleton

SK = builtin_skeleton()


def _one_residue_share(cfg: StreamConfig, period: int) -> float:
    """Share of frames whose data and every redundancy slice go out on ticks of one residue
    mod ``period``. At one packet a tick, a loss that repeats every ``period`` packets takes
    such a frame's keys whole (with 50 % loss in mean bursts of 1 the Gilbert-Elliott chain
    alternates strictly: period 2). A frame's slice at offset d rides with frame t - d
    (leading d > 0: an earlier frame; trailing d < 0: a later one)."""
    n = max(3000, 8 * cfg.window)  # (the pattern repeats within `period` windows)
    f = np.arange(4 * cfg.latency_frames, 4 * cfg.latency_frames + n)
    ticks = np.stack(
        [cfg.schedule.send_tick(f)] + [cfg.schedule.send_tick(f - d) for d in cfg.offsets]
    )
    r = ticks % period
    return float((r == r[0]).all(axis=0).mean())


@pytest.mark.parametrize("name", ["default", "interactive", "live"])
def test_a_periodic_loss_never_takes_every_description_of_a_class_preset_s_frame(
    name: str,
) -> None:
    """Every latency class at 30 fps, periods 2-8 (an alternating chain, a TDMA slot, a
    periodic sender on the same CAN bus). The fourteenth session's first pick for
    `default`, -90, -140, -191 over 55 frames, had 22 % of its frames on one parity, and at
    50 %/1 on 85_14-neo (one packet a frame) it was 3.2x the copy."""
    cfg = preset(name, SK)
    assert cfg.offsets
    for period in range(2, 9):
        assert _one_residue_share(cfg, period) == 0.0, period
    bad = preset("default", SK, window=55, offsets=(-90, -140, -191))
    assert _one_residue_share(bad, 2) > 0.2


@pytest.mark.parametrize("fps", [24.0, 25.0, 29.97, 50.0, 60.0, 100.0, 120.0, 144.0, 240.0])
def test_scaled_presets_keep_every_frame_off_one_residue(
    fps: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Scaled by fps / 30 the offsets share factors (all even at 60 and 120 fps: at one
    packet a frame, a loss of every other packet took every description of half the
    frames); preset_at moves them a few frames, at the same delay, until no frame is on one
    residue mod 2..8 (tests/codec/test_presets_fps.py holds the delays)."""
    from codec.stream import config

    moved = 0
    for name in sorted(config.TIMED_PRESETS):
        cfg = preset(name, SK, fps=fps)
        if not cfg.offsets:
            continue
        for period in range(2, 9):
            assert _one_residue_share(cfg, period) == 0.0, (name, cfg.offsets, period)
            assert cfg.schedule.one_residue_share(cfg.offsets, period) == 0.0
        with monkeypatch.context() as mp:
            mp.setattr(config, "NUDGE_MAX", 0)  # (the offsets as scaled)
            plain = preset(name, SK, fps=fps)
        assert cfg.latency_frames == plain.latency_frames  # the same delay
        assert max(np.abs(np.subtract(cfg.offsets, plain.offsets))) <= config.NUDGE_MAX
        moved += cfg.offsets != plain.offsets
    assert moved > 0 or fps in (24.0, 25.0)  # (24, 25 fps: no scaled schedule hit one)


def _lost_whole(cfg: StreamConfig, m: Motion) -> NDArray[np.bool_]:
    """Which frames of the stream's steady state (before its last ``latency_frames``, whose
    redundancy goes out in the flush after the end) a strictly alternating loss takes
    whole (no key received or recovered), at one packet a frame."""
    ch = parse_loss("ge:0.5,1", 1)
    assert ch.pattern(8).tolist() in ([1, 0] * 4, [0, 1] * 4)  # (strict alternation)
    assert cfg.keys_per_packet >= cfg.n_keys  # one packet a frame
    run = simulate_stream(m, cfg, ch)
    got = np.isin(run.key_status, [JointStatus.RECEIVED, JointStatus.RECOVERED])
    whole = np.asarray((~got).all(axis=1), dtype=bool)
    return whole[run.frame_index < m.n_frames - cfg.latency_frames]


def test_default_loses_no_frame_whole_to_an_alternating_loss() -> None:
    """The jump (the walk leaves the quantiser's +-16.384 m after 12 s) through ge 50 %/1:
    every frame keeps a description, where -90, -140, -191 over 55 frames loses some
    whole (the data and every slice on lost packets)."""
    m = builtin_motion("jump", 30.0, 30.0)
    assert not _lost_whole(preset("default", m.skeleton), m).any()
    bad = preset("default", m.skeleton, window=55, offsets=(-90, -140, -191))
    assert _lost_whole(bad, m).mean() > 0.05
