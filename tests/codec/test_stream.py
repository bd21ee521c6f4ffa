"""The stream codec: config wire form, zero loss, outages, determinism, delay, bad packets."""

from __future__ import annotations

import numpy as np
import pytest

from codec._curve_kernels import HOLD_REACH, HOLD_REACH_TURN, HOLD_TAU
from codec.errors import ConfigError, FragmentError
from codec.skeleton import positions, resample
from codec.stream import PRESETS, JointStatus, StreamConfig, StreamDecoder, StreamEncoder, preset
from codec.wire import PACKET_OVERHEAD
from node.sources import load_motion
from sim.channel import LossModel, NoLoss, parse_loss
from sim.experiment import simulate_stream
from sim.synth import builtin_motion

FLIP = load_motion("builtin:flip", fps=30)
REF = positions(FLIP)


@pytest.mark.parametrize("name", PRESETS)
def test_config_round_trips_exactly(name: str) -> None:
    cfg = preset(name, FLIP.skeleton)
    blob = cfg.to_bytes()
    back = StreamConfig.from_bytes(blob)
    assert back.to_bytes() == blob and back.config_hash == cfg.config_hash
    assert back.skeleton.same_as(cfg.skeleton)
    bad = bytearray(blob)
    bad[20] ^= 1
    with pytest.raises(FragmentError, match="CRC"):
        StreamConfig.from_bytes(bytes(bad))
    for n in range(len(blob)):
        with pytest.raises(FragmentError):
            StreamConfig.from_bytes(blob[:n])


def test_config_rejects_impossible_settings() -> None:
    sk = FLIP.skeleton
    with pytest.raises(ConfigError, match="exceeds the interleaving window"):
        preset("paper", sk, offsets=(100,))
    with pytest.raises(ConfigError, match="syndrome_bits"):
        preset("paper", sk, syndrome_bits=200)
    with pytest.raises(ConfigError, match="cannot hold one fragment"):
        preset("paper", sk, max_packet_size=30)
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("fastest", sk)


@pytest.mark.parametrize("name", PRESETS)
def test_zero_loss_reproduces_the_input(name: str) -> None:
    cfg = preset(name, FLIP.skeleton)
    run = simulate_stream(FLIP, cfg, NoLoss())
    assert list(run.frame_index) == list(range(FLIP.n_frames))
    assert np.all(run.key_status == JointStatus.RECEIVED)
    err = np.abs(run.positions - REF).max()
    if cfg.quantizer.kind == "float32":
        # float32 keys decode bit-exactly; the pose is rebuilt from them in float64
        truth = cfg.layout.keys_from_motion(FLIP).astype(np.float32).astype(np.float64)
        assert np.array_equal(run.keys, truth)
        assert err < 1e-5
    else:
        assert err < 2 * cfg.quantizer.step  # positions within quantisation


def test_can_fd_packets_fit_64_bytes() -> None:
    cfg = preset("paper", FLIP.skeleton, max_packet_size=64)
    enc = StreamEncoder(cfg)
    pk = []
    for t in range(200):
        pk += enc.push(cfg.layout.keys_from_motion(FLIP.slice(t, t + 1))[0])
    assert pk and max(map(len, pk)) <= 64
    assert cfg.keys_per_packet == (64 - PACKET_OVERHEAD) // cfg.fragment_size


class _Outage(LossModel):
    """Lose every packet sent in the ticks ``[a, b)`` of the send schedule."""

    def __init__(self, a: int, b: int, fps: float) -> None:
        self.a, self.b, self.fps = a, b, fps

    def lost(self) -> bool:
        return False

    def lost_at(self, t: float) -> bool:
        return self.a <= round(t * self.fps) < self.b

    @property
    def expected_loss(self) -> float:
        return 0.0


def _outage_pattern(cfg: StreamConfig, outage_s: float, start_s: float) -> _Outage:
    """Lose every packet sent between start and start + outage (per the send schedule)."""
    a = int(start_s * cfg.fps) + cfg.window + cfg.lead
    return _Outage(a, a + int(outage_s * cfg.fps), cfg.fps)


@pytest.mark.parametrize("name", ["simple", "paper", "default"])
def test_total_loss_for_5_s_holds_then_recovers(name: str) -> None:
    m = resample(builtin_motion("jump", seconds=25.0), 30)  # stays in the capture volume
    cfg = preset(name, m.skeleton)
    pattern = _outage_pattern(cfg, 5.0, 2.0)
    run = simulate_stream(m, cfg, pattern)
    ref = positions(m)[run.frame_index]
    assert np.isfinite(run.positions).all()
    assert len(run.frame_index) == m.n_frames  # the output never stops
    err = np.linalg.norm(run.positions - ref, axis=-1).mean(axis=1)
    held = (run.key_status == JointStatus.HELD).all(axis=1)
    if cfg.window == 1:
        assert held.sum() >= 4.0 * cfg.fps  # no interleaving: the outage is held, not invented
    # holding means the pose comes to rest: it goes on from the last keys before the
    # outage, damped, then (once the first key after it is in sight but nothing before is
    # within reach) comes back towards that key the same way, so each run of held frames
    # slows down then speeds up again, with at most one jump where the side changes (keys
    # recovered from syndromes sent before the outage may split it into several runs)
    # (in key space, where each key is extrapolated on its own; angles across the turn)
    rot = cfg.layout.is_rotation()

    def moves(frames: np.ndarray) -> np.ndarray:
        d = np.diff(run.keys[frames], axis=0)
        d[:, rot] = (d[:, rot] + 180.0) % 360.0 - 180.0
        return d

    hs = np.flatnonzero(held)
    for run_hs in np.split(hs, np.flatnonzero(np.diff(hs) > 1) + 1):
        steps = np.abs(moves(run_hs)).max(axis=(1, 2))
        if len(steps) > 2:
            steps = np.delete(steps, np.argmax(steps))  # the side's change, if there is one
            low = np.argmin(steps)
            slack = 1e-9 + 1e-6 * steps.max()
            assert (np.diff(steps[: low + 1]) <= slack).all()
            assert (np.diff(steps[low:]) >= -slack).all()
            if len(steps) > 6 * HOLD_TAU:  # long enough to come to rest on either side
                assert steps[low] < 0.05 * steps.max() + 1e-9
    if cfg.window == 1:
        # no interleaving: the outage starts with the keys carried on from before it, every
        # key the same number of frames on, so each value's steps shrink by exp(-1 /
        # HOLD_TAU) a frame (a hold would not move, an undamped line would not slow down),
        # until it is HOLD_REACH from its key (those are left out here)
        first = hs[: np.flatnonzero(np.diff(hs) > 1)[0] + 1] if (np.diff(hs) > 1).any() else hs
        d = moves(first[:12])
        reach = np.where(rot, HOLD_REACH_TURN, HOLD_REACH)[:, None]
        free = (np.abs(d).sum(axis=0) < 0.5 * reach) & (np.abs(d) > 1e-6).all(axis=0)
        assert free.sum() >= 3  # values that move, and stay within the reach
        ratio = np.abs(d[1:][:, free]) / np.abs(d[:-1][:, free])
        np.testing.assert_allclose(ratio, np.exp(-1 / HOLD_TAU), rtol=1e-3)
    # frames sent during the outage; one window after the last of them, all is exact again
    a = int(2.0 * cfg.fps) + cfg.window + cfg.lead
    b = a + int(5.0 * cfg.fps)
    hit = [f for k in range(a, b) if (f := cfg.schedule.frame_at_tick(k)) is not None]
    if min(hit) > 0:
        assert err[: min(hit)].max() < 1.0  # before the outage: exact
    back = max(hit) + cfg.window + cfg.lead + 1
    assert back < len(err) and err[back:].max() < 1.0


def test_determinism_same_inputs_same_packets_same_output() -> None:
    cfg = preset("default", FLIP.skeleton)
    keys = cfg.layout.keys_from_motion(FLIP)

    def packets() -> list[bytes]:
        enc = StreamEncoder(cfg, session_id=7)
        out = []
        for k in keys:
            out += enc.push(k)
        return out + enc.flush()

    assert packets() == packets()
    a = simulate_stream(FLIP, cfg, parse_loss("ge:0.5,8", 3))
    b = simulate_stream(FLIP, cfg, parse_loss("ge:0.5,8", 3))
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.key_status, b.key_status)


def test_packets_far_ahead_of_the_clock_are_refused() -> None:
    """flush() hands out the last block at once; a receiver that got it at once would see
    packets seconds ahead of its playout clock, and refuses them: pace by flush_ticks()."""
    cfg = preset("default", FLIP.skeleton)
    keys = cfg.layout.keys_from_motion(FLIP)
    enc = StreamEncoder(cfg, session_id=3)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    for t, k in enumerate(keys):
        for p in enc.push(k):
            assert dec.push(p, t / cfg.fps)
    ticks = enc.flush_ticks()
    assert len(ticks) > cfg.window and sum(map(len, ticks)) > 0
    late = [p for tick in ticks[-cfg.window :] for p in tick]
    assert late and not any(dec.push(p, FLIP.n_frames / cfg.fps) for p in late)
    assert dec.stats.rejected["key time ahead of the clock"] == len(late)


@pytest.mark.parametrize("name", ["simple", "paper", "default", "interactive"])
def test_playout_delay_is_what_the_config_implies(name: str) -> None:
    cfg = preset(name, FLIP.skeleton)
    d = cfg.window if cfg.window > 1 else 1
    assert cfg.latency_frames == 2 * d + cfg.lead + cfg.trail - 1  # ~ 2 D_I / fps + D_L
    keys = cfg.layout.keys_from_motion(FLIP)
    enc = StreamEncoder(cfg, session_id=1)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    played: dict[int, float] = {}
    for t in range(FLIP.n_frames):
        now = t / cfg.fps
        for p in enc.push(keys[t]):
            dec.push(p, now)
        for f in dec.pop(now):
            played[f.index] = now
    for idx, when in played.items():
        assert when - idx / cfg.fps == pytest.approx(cfg.latency_s, abs=1.01 / cfg.fps)
    if name == "paper":
        assert 6.0 < cfg.latency_s < 6.6  # 2 x 90 / 30 = 6 s plus D_L


def test_duplicates_reordering_late_packets_and_garbage() -> None:
    cfg = preset("default", FLIP.skeleton)
    keys = cfg.layout.keys_from_motion(FLIP)
    enc = StreamEncoder(cfg, session_id=5)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    rng = np.random.default_rng(0)
    out = []
    held: list[bytes] = []
    for t in range(FLIP.n_frames):
        now = t / cfg.fps
        for p in enc.push(keys[t]):
            dec.push(p, now)
            dec.push(p, now)  # duplicate
            if rng.random() < 0.3:
                held.append(p)  # will come back much later
            bad = bytearray(p)
            bad[rng.integers(len(bad))] ^= 0xFF
            assert not dec.push(bytes(bad), now)  # corrupted: rejected whole
            assert not dec.push(p[: rng.integers(len(p))], now)  # truncated
        if t % 50 == 49:
            for p in held:
                dec.push(p, now)  # late and reordered
            held.clear()
        out += dec.pop(now)
    for i, tick in enumerate(enc.flush_ticks()):  # paced, one frame period a tick
        for p in tick:
            dec.push(p, (FLIP.n_frames + i) / cfg.fps)
    out += dec.flush(FLIP.n_frames)
    assert [o.index for o in out] == list(range(FLIP.n_frames))
    pos = np.array([o.positions for o in out])
    assert np.abs(pos - REF).max() < 2 * cfg.quantizer.step
    assert dec.stats.duplicates > 0 and dec.stats.packets_rejected > 0


def test_packets_from_another_session_are_ignored() -> None:
    cfg = preset("interactive", FLIP.skeleton)
    keys = cfg.layout.keys_from_motion(FLIP)
    a, b = StreamEncoder(cfg, session_id=1), StreamEncoder(cfg, session_id=2)
    dec = StreamDecoder(cfg, session_id=1, margin_s=0.0, start_frame=0)
    for t in range(60):
        for p in a.push(keys[t]):
            dec.push(p, t / 30)
        for p in b.push(keys[(t + 100) % FLIP.n_frames]):
            assert not dec.push(p, t / 30)
    assert dec.stats.rejected["other session"] > 0
