"""The ildpc decode step (codec.stream.syndromes) on real streams: rate-compatible syndromes
decoded jointly, root ROTATION keys with their own quantiser, and bone lengths as side
information."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from codec.errors import ConfigError
from codec.quantize import Quantizer
from codec.skeleton import Skeleton, motion_from_euler
from codec.stream import JointStatus, StreamConfig, preset
from codec.stream.config import ANGLE16, FIXED16
from codec.stream.syndromes import SyndromeDecoder
from sim.channel import parse_loss
from sim.experiment import simulate_stream
from sim.synth import builtin_motion

ROT = ("Zrotation", "Xrotation", "Yrotation")


def _chain(n: int = 5) -> Skeleton:
    """A root with one child: its orientation is no function of the positions, so the
    stream carries a root ROTATION key."""
    offsets = np.zeros((n, 3))
    offsets[1:, 1] = 0.3
    offsets[2:, 0] = 0.1
    channels = (("Xposition", "Yposition", "Zposition", *ROT),) + (ROT,) * (n - 1)
    return Skeleton(tuple(f"j{i}" for i in range(n)), (-1, *range(n - 1)), offsets, channels)


def _spinning(sk: Skeleton, frames: int = 240, fps: float = 30.0):  # type: ignore[no-untyped-def]
    t = np.arange(frames)[:, None] / fps
    euler = np.zeros((frames, sk.n_joints, 3))
    euler[:, 0, 0] = (170.0 + 90.0 * t[:, 0]) % 360.0 - 180.0  # yaw through the turn, twice
    euler[:, 0, 1] = 20 * np.sin(2 * np.pi * 0.3 * t[:, 0])
    euler[:, 1:, 1] = 15 * np.sin(2 * np.pi * 0.5 * t + np.arange(1, sk.n_joints))
    trans = np.broadcast_to(sk.offsets, (frames, sk.n_joints, 3)).copy()
    trans[:, 0, 0] = 0.5 * np.sin(2 * np.pi * 0.2 * t[:, 0])
    return motion_from_euler(sk, fps, euler, trans, "spin")


def _rc(sk: Skeleton, **kw: object) -> StreamConfig:
    base: dict[str, object] = dict(
        strategy="ildpc",
        syndrome_code="rc",
        interleaver="spread",
        window=24,
        offsets=(4, 12, 20),
        syndrome_bits=32,
        quantizer=FIXED16,
        angle_quantizer=ANGLE16,
    )
    return StreamConfig(sk, **{**base, **kw})  # type: ignore[arg-type]


def test_a_rotation_key_needs_an_angle_quantiser_as_wide_as_a_position() -> None:
    sk = _chain()
    assert StreamConfig(sk, strategy="duplicate").layout.is_rotation().any()
    with pytest.raises(ConfigError, match="ROTATION key"):
        _rc(sk, angle_quantizer=Quantizer("float32"))
    with pytest.raises(ConfigError, match="ROTATION key"):
        StreamConfig(sk, quantizer=FIXED16, syndrome_bits=48)  # ldpc too


def test_recovered_root_rotations_are_exact_through_the_turn() -> None:
    sk = _chain()
    motion = _spinning(sk)
    cfg = _rc(sk)
    rot = int(np.flatnonzero(cfg.layout.is_rotation())[0])
    truth = cfg.layout.keys_from_motion(motion)
    want = cfg.angle_quantizer.round_trip(truth[:, rot])
    recovered = 0
    for seed in range(1, 5):
        run = simulate_stream(motion, cfg, parse_loss("ge:0.5,4", seed))
        st = run.key_status[:, rot]
        got = run.keys[:, rot]
        idx = run.frame_index
        rec = st == JointStatus.RECOVERED
        recovered += int(rec.sum())
        np.testing.assert_array_equal(got[rec], want[idx][rec])
        # received rotations are the quantised truth as well
        np.testing.assert_array_equal(got[st == 0], want[idx][st == 0])
    assert recovered >= 20


def test_rotation_key_near_the_wrap_decodes_from_one_slice() -> None:
    sk = _chain()
    cfg = _rc(sk)
    dec = SyndromeDecoder(cfg)
    rot = int(np.flatnonzero(cfg.layout.is_rotation())[0])
    aq = cfg.angle_quantizer
    truth = aq.round_trip(np.array([[179.95, 12.0, -30.0]]))
    bits = aq.to_bits(truth)
    z = np.packbits(cfg.codes[1].syndrome(bits), axis=1)
    red = np.zeros((3, 1, cfg.redundancy_bytes), dtype=np.uint8)
    red[1, 0] = z[0]
    have = np.array([[False], [True], [False]])
    est = np.array([[-179.9 + 360.0, 12.03, -29.98]])  # unwrapped past the range
    res = dec.decode(np.array([rot]), red, have, est, np.full((1, 3), 0.05))
    assert res.ok[0]
    np.testing.assert_array_equal(res.values, truth)


def test_two_slices_give_exact_keys_with_a_useless_estimate() -> None:
    motion = builtin_motion("walk")
    cfg = preset("default", motion.skeleton, syndrome_code="rc", syndrome_bits=32)
    cfg = cfg.replace(window=140, offsets=(20, 40, 60))
    dec = SyndromeDecoder(cfg)
    keys = cfg.layout.keys_from_motion(motion)[10]
    bits = cfg.quantizer.to_bits(keys)
    k = np.arange(cfg.n_keys)
    red = np.stack([np.packbits(code.syndrome(bits), axis=1) for code in cfg.codes])
    have = np.zeros((3, cfg.n_keys), dtype=bool)
    have[0] = have[2] = True
    est = np.full((cfg.n_keys, 3), np.nan)  # no estimate at all
    res = dec.decode(k, red, have, est, np.ones((cfg.n_keys, 3)))
    assert res.ok.all()
    np.testing.assert_array_equal(res.values, cfg.quantizer.round_trip(keys))
    # one slice and no estimate: 16 bits stay free, so nothing is accepted
    have[2] = False
    res = dec.decode(k, red, have, est, np.ones((cfg.n_keys, 3)))
    assert not res.ok.any()


def test_known_bone_lengths_pick_the_right_key_where_the_estimate_cannot() -> None:
    """A poor estimate (12 cm off, sigma 12 cm) and one 32-bit slice: alone, too many keys of
    the coset are plausible; with the parent known, the bone length singles out the right
    one for many more keys."""
    motion = builtin_motion("walk")
    cfg = preset("default", motion.skeleton, syndrome_code="rc", syndrome_bits=32)
    cfg = cfg.replace(window=140, offsets=(20, 40, 60))
    dec = SyndromeDecoder(cfg)
    q = cfg.quantizer
    frames = cfg.layout.keys_from_motion(motion)
    rng = np.random.default_rng(4)
    alone = anchored = wrong = 0
    for f in range(0, frames.shape[0], 7):
        keys = q.round_trip(frames[f])
        bits = q.to_bits(keys)
        red = np.stack([np.packbits(code.syndrome(bits), axis=1) for code in cfg.codes])
        # lost keys whose parent arrived
        lost_set: set[int] = set()
        for i in np.flatnonzero(dec.parent >= 0):
            if int(dec.parent[i]) not in lost_set:
                lost_set.add(int(i))
        lost = np.array(sorted(lost_set), dtype=np.int64)
        have = np.zeros((3, len(lost)), dtype=bool)
        have[1] = True
        est = keys[lost] + rng.normal(0, 0.12, (len(lost), 3))
        sigma = np.full((len(lost), 3), 0.12)
        known = np.ones(cfg.n_keys, dtype=bool)
        known[lost] = False
        a = dec.decode(lost, red[:, lost], have, est, sigma)
        b = dec.decode(lost, red[:, lost], have, est, sigma, known, keys)
        alone += int(a.ok.sum())
        anchored += int(b.ok.sum())
        wrong += int((b.ok & ~(b.values == keys[lost]).all(axis=1)).sum())
    assert anchored > 1.5 * alone + 10
    assert wrong <= 0.005 * anchored + 1


def test_a_decoded_key_off_a_rigid_bone_is_rejected_with_its_decoded_neighbour() -> None:
    """A key decoded before its neighbour was known had no bone to check: afterwards, a key
    more than BONE_TOL off its bone's length from a known joint is un-recovered, and so is
    that joint if it was decoded in the same call (one of the two is wrong); a received
    joint stays."""
    motion = builtin_motion("walk")
    cfg = preset("default", motion.skeleton)
    dec = SyndromeDecoder(cfg)
    keys = cfg.quantizer.round_trip(cfg.layout.keys_from_motion(motion)[10])
    child = int(np.flatnonzero(dec.parent >= 0)[0])
    parent = int(dec.parent[child])
    known = np.ones(cfg.n_keys, dtype=bool)
    along = keys[child] - keys[parent]
    along /= np.linalg.norm(along)  # a shift along the bone changes its length as much
    for shift, kept in ((0.0, True), (0.003, True), (0.05, False)):
        ok = np.array([True])
        vals = keys[[child]] + shift * along
        dec._reject_broken_bones(np.array([child]), ok, vals, known, keys, ok.copy())
        assert ok[0] == kept, shift
    # both decoded here: the broken bone takes both out; an unbroken one neither
    both = np.array([child, parent])
    for shift, kept in ((0.05, False), (0.0, True)):
        ok = np.array([True, True])
        vals = keys[both] + [shift * along, np.zeros(3)]
        frame = keys.copy()
        frame[both] = vals
        dec._reject_broken_bones(both, ok, vals, known, frame, ok.copy())
        assert ok.tolist() == [kept, kept]
    # a key its slices pinned (not a guess) is trusted: only its guessed neighbour goes
    ok = np.array([True, True])
    vals = keys[both] + [0.05 * along, np.zeros(3)]
    frame = keys.copy()
    frame[both] = vals
    dec._reject_broken_bones(both, ok, vals, known, frame, np.array([True, False]))
    assert ok.tolist() == [False, True]


def test_keys_decoded_in_a_pass_move_the_others_estimates_by_their_common_error() -> None:
    """In an outage the interpolation is off mostly by the body's own motion: the median
    error of the keys a pass decoded shifts the estimates of those that failed, whose sigma
    shrinks towards (a multiple of) the spread of those errors, and their LLRs follow."""
    from codec.stream import syndromes

    motion = builtin_motion("walk")
    cfg = preset("default", motion.skeleton)
    dec = SyndromeDecoder(cfg)
    truth = cfg.layout.keys_from_motion(motion)[10]
    rng = np.random.default_rng(2)
    keys = np.arange(cfg.n_keys)
    est = truth + [0.4, 0.0, -0.2] + rng.normal(0, 0.005, truth.shape)  # a whole-body lag
    sig = np.full_like(est, 0.3)
    llr = np.zeros((cfg.n_keys, cfg.key_bits))
    done, retry = keys[:6], keys[6:]
    moved = dec._shift_estimates(keys, done, truth[done], retry, est, sig, llr)
    assert moved.all()
    np.testing.assert_allclose(est[retry], truth[retry], atol=0.03)
    # (shrunk, to no less than SHIFT_SIGMA_FLOOR of what it was)
    assert (sig[retry] < 0.2).all() and (sig[retry] >= syndromes.SHIFT_SIGMA_FLOOR * 0.3).all()
    assert (sig[done] == 0.3).all()
    assert np.abs(llr[retry]).max() > 0 and not llr[done].any()
    # too few keys decoded, or an error within the estimates' sigma: nothing moves
    est2, sig2 = truth + 0.4, np.full_like(est, 0.3)
    few = keys[: syndromes.SHIFT_MIN_KEYS - 1]
    assert not dec._shift_estimates(keys, few, truth[few], retry, est2, sig2, llr).any()
    est3 = truth + 0.05
    assert not dec._shift_estimates(keys, done, truth[done], retry, est3, sig2, llr).any()
    np.testing.assert_array_equal(est3[retry], truth[retry] + 0.05)


def test_bones_of_joints_with_position_channels_are_learned_while_they_stay_rigid() -> None:
    """A joint with position channels may move against its parent, so its bone is side
    information only once received frames show it rigid (LEARN_FRAMES of them within
    LEARN_TOL); a bone that stretches later is dropped for good."""
    from codec.stream import syndromes

    motion = builtin_motion("walk")
    sk = motion.skeleton
    pos = ("Xposition", "Yposition", "Zposition")
    chans = tuple(
        ch if not ch or sk.has_position(j) else pos + ch for j, ch in enumerate(sk.channels)
    )
    sk2 = Skeleton(sk.names, sk.parents, sk.offsets, chans)
    cfg = preset("default", sk2)
    dec = SyndromeDecoder(cfg)
    learned = dec._learn_c
    fixed = np.flatnonzero(dec.parent >= 0)  # End Sites: no channels, rigid from the start
    assert len(learned) > 0 and (dec.parent[learned] < 0).all()
    frames = cfg.layout.keys_from_motion(dataclasses.replace(motion, skeleton=sk2))
    everything = np.ones(cfg.n_keys, dtype=bool)
    for f in range(syndromes.LEARN_FRAMES - 1):
        dec.observe(frames[f], everything)
    assert (dec.parent[learned] < 0).all()
    dec.observe(frames[syndromes.LEARN_FRAMES], everything)
    np.testing.assert_array_equal(dec.parent[learned], dec._learn_p)
    lengths = np.linalg.norm(frames[0][learned] - frames[0][dec._learn_p], axis=1)
    np.testing.assert_allclose(dec.bone[learned], lengths, atol=1e-9)
    assert set(dec._bone_child) == set(learned) | set(fixed)
    # a key missing from a frame teaches nothing; a stretched bone is dropped, for good
    stretched = frames[20].copy()
    c = int(learned[0])
    stretched[c] += 0.05 * (stretched[c] - stretched[dec.parent[c]])
    dec.observe(stretched, everything)
    assert dec.parent[c] < 0 and (dec.parent[learned[1:]] >= 0).all()
    for f in range(30, 40):
        dec.observe(frames[f], everything)
    assert dec.parent[c] < 0
