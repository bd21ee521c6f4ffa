"""The simulator drives the render node's receive session: the config carousel through the
channel, a late join and a sender restart, in virtual time."""

from __future__ import annotations

import numpy as np
import pytest

from codec.skeleton import positions
from codec.stream import JointStatus, preset
from codec.stream.receiver import SESSION_IDLE_S
from node.sources import load_motion
from sim.channel import NoLoss, TraceReplay, parse_loss
from sim.experiment import evaluate, simulate_stream

WALK = load_motion("builtin:walk", fps=30)  # 10 s
REF = positions(WALK)


def test_carousel_through_the_channel_at_zero_loss_plays_every_frame() -> None:
    cfg = preset("interactive", WALK.skeleton)
    run = simulate_stream(WALK, cfg, NoLoss(), carousel_every=15)
    assert list(run.frame_index) == list(range(WALK.n_frames))
    assert (run.key_status == JointStatus.RECEIVED).all()
    assert run.stats.sessions == 1 and run.stats.packets_malformed == 0
    assert np.abs(run.positions - REF).max() < 2 * cfg.quantizer.step


def test_config_known_in_advance_matches_a_lossless_carousel() -> None:
    """At zero loss the carousel changes nothing but the packet count."""
    cfg = preset("default", WALK.skeleton)
    a = simulate_stream(WALK, cfg, NoLoss())
    b = simulate_stream(WALK, cfg, NoLoss(), carousel_every=15)
    assert np.array_equal(a.frame_index, b.frame_index)
    assert np.array_equal(a.positions, b.positions)
    assert b.packets_sent > a.packets_sent


def test_late_join_starts_at_a_block_and_is_exact_from_there() -> None:
    cfg = preset("interactive", WALK.skeleton)
    # a config every 60 frames: long enough a wait after the join that some of the held
    # data's frames fall due before the config arrives
    join, carousel = 61, 60
    run = simulate_stream(WALK, cfg, NoLoss(), carousel_every=carousel, join_at=join)
    idx = run.frame_index
    assert len(idx) > 0 and np.all(np.diff(idx) == 1)  # contiguous from its first frame
    # packets sent from `join` on carry frames from join - latency on; the receiver waits
    # for a config and starts at the next interleaving block
    assert join - cfg.latency_frames <= idx[0] <= join + carousel + 2 * cfg.window
    assert idx[-1] == WALK.n_frames - 1
    # data that arrived before the first config was held and replayed, not dropped
    assert run.stats.packets_waiting_config > 0 and run.stats.frames_before_config > 0
    # everything after the first block is received whole
    whole = idx >= idx[0] + 2 * cfg.window + cfg.lead
    assert (run.key_status[whole] == JointStatus.RECEIVED).all()
    assert np.abs(run.positions[whole] - REF[idx[whole]]).max() < 2 * cfg.quantizer.step


def test_sender_restart_opens_a_second_take_on_the_motion_it_sends() -> None:
    cfg = preset("interactive", WALK.skeleton)
    restart = 150
    run = simulate_stream(WALK, cfg, NoLoss(), carousel_every=15, restart_at=restart)
    assert run.stats.sessions == 2 and [t.session for t in run.stats.takes] == [
        "00000001",
        "00000002",
    ]
    first, second = run.take == 0, run.take == 1
    assert first.any() and second.any()
    # the first take plays on (holding its last pose) until its session has been silent
    # for SESSION_IDLE_S and the newcomer's config opens the second take
    # every frame the old sender sent is played, none dropped with its decoder at the switch
    assert set(range(restart)) <= set(run.frame_index[first].tolist())
    after = first & (run.frame_index >= restart)
    assert (run.key_status[after] != JointStatus.RECEIVED).all()
    assert run.frame_index[after].max(initial=restart) < restart + SESSION_IDLE_S * 30 + 15
    assert run.frame_index[second].min() >= restart
    assert run.frame_index[second].max() == WALK.n_frames - 1
    # both takes show the right motion: frame numbers were mapped to the motion's
    whole = (run.key_status == JointStatus.RECEIVED).all(axis=1)
    assert whole[first].sum() > 100 and whole[second].sum() > 100
    err = np.abs(run.positions[whole] - REF[run.frame_index[whole]]).max()
    assert err < 2 * cfg.quantizer.step


@pytest.mark.parametrize("name", ["paper", "default"])
def test_lossy_carousel_decodes_as_well_as_a_config_known_in_advance(name: str) -> None:
    """At 30 % loss config packets are lost too; the run's error stays close to the run
    whose config was known before the stream."""
    cfg = preset(name, WALK.skeleton)
    known = evaluate(simulate_stream(WALK, cfg, parse_loss("ge:0.3,5", 2)), WALK)
    run = simulate_stream(WALK, cfg, parse_loss("ge:0.3,5", 2), carousel_every=15)
    carousel = evaluate(run, WALK)
    assert run.stats.sessions == 1
    assert carousel.frames >= known.frames - 2 * cfg.window - cfg.lead
    assert carousel.mpjpe_mm < 1.5 * known.mpjpe_mm + 1.0


@pytest.mark.parametrize("name", ["simple", "interactive", "default"])
def test_a_stream_whose_first_seconds_are_lost_still_plays_from_its_first_frame(
    name: str,
) -> None:
    """Every packet of the first 4 s is lost (more than the decoder's ring holds): the first
    packet that arrives sets the clock, and the stream plays, from frame 0, received whole
    after that (the outage is held, not skipped)."""
    cfg = preset(name, WALK.skeleton)
    lost = np.zeros(100_000, dtype=bool)
    lost[: 4 * 30 * cfg.packets_per_frame] = True
    run = simulate_stream(WALK, cfg, TraceReplay(lost))
    assert list(run.frame_index) == list(range(WALK.n_frames))
    after = run.frame_index >= 4 * 30 + 2 * cfg.window + cfg.lead + 1
    assert (run.key_status[after] == JointStatus.RECEIVED).all()


@pytest.mark.parametrize("name", ["simple", "interactive"])
def test_data_held_for_seconds_before_the_config_is_decoded_whole(name: str) -> None:
    """The config arrives 7 s after the data (its first carousel packets lost): the held data
    spans more than the decoder's ring, and is replayed on its own timeline, so every frame
    since the first packet comes out, with its data, none skipped."""
    from codec.stream import StreamEncoder, StreamReceiver

    cfg = preset(name, WALK.skeleton)
    keys = cfg.layout.keys_from_motion(WALK)
    enc = StreamEncoder(cfg, session_id=5)
    rx = StreamReceiver(margin_s=0.0)
    out = []
    config_at = 7 * 30
    for t in range(WALK.n_frames):
        now = t / cfg.fps
        if t == config_at:
            for p in enc.config_packets():
                rx.handle(p, now)
        for p in enc.push(keys[t]):
            rx.handle(p, now)
        out += rx.poll(now)
    idx = np.array([f.index for f in out])
    assert idx[0] <= 2 * cfg.window and np.all(np.diff(idx) == 1)
    before = idx < config_at - cfg.latency_frames
    assert before.sum() > 150
    status = np.array([f.key_status for f in out])
    assert (status[before][2 * cfg.window :] == JointStatus.RECEIVED).all()
    assert rx.stats().frames_before_config >= before.sum()
