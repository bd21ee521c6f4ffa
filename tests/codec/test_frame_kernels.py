"""The receive path's batched per-frame kernels against their numpy oracles (tests/naive.py):
interpolation straight from the decoder's ring, the pose (IK + FK, or Euler keys + FK) in one
call, value packing, and the frame's key and joint status."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from codec.curves import RingCurves, estimate_lost
from codec.errors import ConfigError, InputError
from codec.quantize import Quantizer
from codec.skeleton import Skeleton, forward_kinematics
from codec.stream import PRESETS, preset
from codec.stream._frame_kernels import (
    _bone_anchors,
    _broken_bones,
    _finish_frame,
    _write_keys,
    _write_redundancy,
)
from codec.stream.encoder import pack_values, unpack_values
from node.sources import load_motion
from tests import naive
from tests.conftest import DATA

pytestmark = pytest.mark.kernels

FLIP = load_motion("builtin:flip", fps=30)


def _ring(rng: np.random.Generator, r: int, k: int, t: int) -> tuple[np.ndarray, ...]:
    """A ring of ``r`` rows around frame ``t``: some rows hold stale frames (one ring turn
    older), some were never written, keys known at random."""
    frame_of = np.full(r, -(1 << 62), dtype=np.int64)
    for f in range(max(0, t - r + 4), t + r // 2):
        if rng.random() < 0.9:
            frame_of[f % r] = f - (r if rng.random() < 0.1 else 0)
    have = rng.random((r, k)) < rng.uniform(0.05, 0.95)
    vals = rng.normal(size=(r, k, 3)) * rng.choice([0.3, 100.0])
    return have, vals, frame_of


def test_ring_estimates_equal_the_copied_window_and_the_oracle() -> None:
    rng = np.random.default_rng(3)
    for trial in range(300):
        r, k = 64, 9
        t = int(rng.integers(0, 200))
        back, ahead = int(rng.integers(0, 40)), int(rng.integers(0, 20))
        have, vals, frame_of = _ring(rng, r, k, t)
        wrap = rng.random(k) < 0.3
        floor = rng.uniform(0, 0.01, k)
        curves = RingCurves(have, vals, frame_of, wrap, floor)
        cols = np.flatnonzero(rng.random(k) < 0.6).astype(np.int64)
        e1, s1, h1 = curves.estimate(t, back, ahead, cols)
        w_have, w_vals = naive.ring_window(have, vals, frame_of, t, back, ahead)
        e2, s2, h2 = estimate_lost(w_have, w_vals, back, cols, wrap[cols], floor[cols])
        # the same kernel on the same numbers: bit for bit
        assert np.array_equal(e1, e2, equal_nan=True), trial
        assert np.array_equal(s1, s2) and np.array_equal(h1, h2), trial
        e3, s3, h3 = naive.interpolate(
            naive.find_neighbours(w_have, w_vals, back, cols), wrap[cols], floor[cols, None]
        )
        ok = ~np.isnan(e3).any(axis=1)
        assert np.array_equal(np.isnan(e1), np.isnan(e3)) and np.array_equal(h1, h3)
        np.testing.assert_allclose(e1[ok], e3[ok], atol=1e-9, rtol=1e-12)
        np.testing.assert_allclose(s1[ok], s3[ok], atol=1e-9, rtol=1e-12)


def test_ring_curves_check_their_arrays_once_and_each_call() -> None:
    have, vals = np.zeros((8, 2), bool), np.zeros((8, 2, 3))
    frame_of, wrap, floor = np.zeros(8, np.int64), np.zeros(2, bool), np.full(2, 1e-3)
    RingCurves(have, vals, frame_of, wrap, floor)
    bad: list[tuple[Any, ...]] = [
        (have.astype(np.uint8), vals, frame_of, wrap, floor),
        (have, vals[:, :1], frame_of, wrap, floor),
        (have, vals, frame_of.astype(np.int32), wrap, floor),
        (have, vals, frame_of[:4], wrap, floor),
        (have, vals, frame_of, wrap[:1], floor),
        (have, vals, frame_of, wrap, np.array([1e-3, np.inf])),
        (have, np.asfortranarray(np.zeros((8, 2, 3))), frame_of, wrap, floor),
    ]
    for args in bad:
        with pytest.raises(InputError):
            RingCurves(*args)
    curves = RingCurves(have, vals, frame_of, wrap, floor)
    for cols in (np.array([2]), np.array([-1]), np.array([0.0]), np.array([[0]])):
        with pytest.raises(InputError, match="cols must be"):
            curves.estimate(0, 1, 1, cols)
    with pytest.raises(InputError, match="back and ahead"):
        curves.estimate(0, -1, 1, np.array([0]))


CLIPS = ["builtin:flip", "builtin:walk", "003_01.bvh", "07_05-walk.amc", "85_14-neo.bvh"]


@pytest.mark.parametrize("representation", ["positions", "fk"])
@pytest.mark.parametrize("clip", CLIPS)
def test_pose_kernel_equals_ik_then_fk(representation: str, clip: str) -> None:
    if not clip.startswith("builtin:"):
        if not DATA.is_dir():
            pytest.skip(f"shared CMU clips not found at {DATA}")
        clip = str(DATA / clip)
    motion = load_motion(clip, fps=30).slice(0, 40)
    name = "paper" if representation == "positions" else "simple"
    lay = preset(name, motion.skeleton).layout
    keys = lay.keys_from_motion(motion)
    keys = keys + np.random.default_rng(0).normal(0, 0.01, keys.shape)  # off the skeleton
    ref = lay.frames_from_keys(keys, 30.0, lay.plan())
    ref_pos, _ = forward_kinematics(ref)
    pos, rot, root = lay.poses_from_keys(keys)
    if representation == "positions":
        # the same kernels in the same order: bit for bit
        assert np.array_equal(pos, ref_pos) and np.array_equal(rot, ref.rotations)
    else:
        # Euler matrices in numba against numpy's matmul: equal to rounding
        np.testing.assert_allclose(pos, ref_pos, atol=1e-12)
        np.testing.assert_allclose(rot, ref.rotations, atol=1e-14)
    assert np.array_equal(root, ref.translations[:, 0])


def test_pose_kernel_refuses_bad_keys() -> None:
    lay = preset("paper", FLIP.skeleton).layout
    keys = lay.keys_from_motion(FLIP.slice(0, 2))
    with pytest.raises(InputError, match="keys must be an"):
        lay.poses_from_keys(keys[:, :-1])
    with pytest.raises(InputError, match="keys must be an"):
        lay.poses_from_keys(keys.astype(np.float32))
    keys[1, 3, 0] = np.nan
    with pytest.raises(InputError, match="finite"):
        lay.poses_from_keys(keys)
    other = load_motion("builtin:walk", fps=30).skeleton
    sk = Skeleton(other.names, other.parents, other.offsets * 2, other.channels)
    from codec.skeleton import ik_plan

    with pytest.raises(InputError, match="another skeleton"):
        lay.poses_from_keys(keys[:1], ik_plan(sk))


QUANTIZERS = [None, Quantizer("fixed", 11, -2.0, 3.0), Quantizer("fixed", 31, -1.0, 1.0)]


@pytest.mark.parametrize("name", [p for p in PRESETS if p not in ("fec",)])
@pytest.mark.parametrize("qi", range(len(QUANTIZERS)))
def test_value_packing_equals_the_oracle(name: str, qi: int) -> None:
    q = QUANTIZERS[qi]
    try:
        base = preset(name, FLIP.skeleton)
        kw: dict[str, Any] = {} if q is None else {"quantizer": q}
        if q is not None and base.strategy == "ildpc":
            kw["syndrome_bits"] = min(base.syndrome_bits, 3 * q.bits)
        cfg = preset(name, FLIP.skeleton, **kw)
    except ConfigError:
        pytest.skip(f"{name} does not take {q}")
    rot = cfg.layout.is_rotation()
    tq, aq = cfg.quantizer, cfg.angle_quantizer
    rng = np.random.default_rng(qi)
    edge = [np.inf, -np.inf, 0.0, -0.0, 16.384, -16.384, 1e-310, 3e38, 4e38]
    if tq.kind == "float32":
        edge.append(np.nan)  # (a fixed-point NaN is undefined in numpy's cast)
    for trial in range(200):
        keys = rng.normal(size=(cfg.n_keys, 3)) * rng.choice([0.01, 1, 10, 1e30, 1e-40])
        if trial % 5 == 0:
            keys[rng.random(keys.shape) < 0.2] = rng.choice(edge)
        with np.errstate(all="ignore"):
            want = naive.pack_values(keys, rot, tq, aq, cfg.value_bytes, cfg.key_bits)
        got = pack_values(cfg, keys)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]), trial
        ids = rng.permutation(cfg.n_keys)[: rng.integers(1, cfg.n_keys + 1)].astype(np.int64)
        raw = rng.integers(0, 256, (len(ids), cfg.value_bytes)).astype(np.uint8)
        with np.errstate(all="ignore"):
            want_v = naive.unpack_values(raw, rot[ids], tq, aq)
        assert np.array_equal(unpack_values(cfg, ids, raw), want_v, equal_nan=True), trial
    with pytest.raises(ConfigError, match="do not fit"):
        unpack_values(cfg, ids[:1], raw[:1, :-1])
    with pytest.raises(ConfigError, match="a frame has"):
        pack_values(cfg, keys[:-1])


def test_finish_frame_equals_the_oracle() -> None:
    rng = np.random.default_rng(5)
    sk = load_motion("builtin:walk", fps=30).skeleton
    key_joint = np.array(preset("paper", sk).layout.joints, dtype=np.int64)
    k, j = len(key_joint), sk.n_joints
    for trial in range(300):
        vals = rng.normal(size=(k, 3))
        status = rng.integers(0, 2, k).astype(np.int8)
        lost = np.flatnonzero(rng.random(k) < rng.uniform(0, 1)).astype(np.int64)
        have = rng.random(k) < 0.5
        have[lost] &= rng.random(len(lost)) < 0.3  # a few lost keys were recovered
        est = rng.normal(size=(len(lost), 3))
        est[rng.random(len(lost)) < 0.2, int(rng.integers(0, 3))] = np.nan
        held = rng.random(len(lost)) < 0.3
        fallback = rng.normal(size=(k, 3))
        want = naive.finish_frame(
            vals, status, have, lost, est, held, fallback, key_joint, sk.parents
        )
        keys, st, joint = np.empty((k, 3)), np.empty(k, np.int8), np.empty(j, np.int8)
        n_held, n_interp = _finish_frame(
            vals, status, have, lost, est, held, fallback, key_joint, sk.parents_array, keys, st,
            joint,
        )  # fmt: skip
        assert np.array_equal(keys, want[0]) and np.array_equal(st, want[1]), trial
        assert np.array_equal(joint, want[2]), trial
        assert n_held == int((want[1] == 3).sum() - (status == 3).sum())
        assert n_interp == int((want[1] == 2).sum() - (status == 2).sum())


def test_ring_writes_equal_fancy_indexing() -> None:
    """Packets' keys and redundancy into the ring, against the oracle: new keys, duplicates,
    and received keys over guesses (ML recoveries), equal (kept) or not (replaced), over a
    single axis too; exact keys (no guess) are never replaced."""
    rng = np.random.default_rng(7)
    r, k = 16, 30
    vals, have = rng.normal(size=(r, k, 3)), rng.random((r, k)) < 0.5
    status = rng.integers(0, 4, (r, k)).astype(np.int8)
    guess = have & (status == 1) & (rng.random((r, k)) < 0.7)
    red = rng.integers(0, 256, (r, 2, k, 6)).astype(np.uint8)
    red_have = rng.random((r, 2, k)) < 0.5
    want: list[Any] = [a.copy() for a in (vals, have, status, guess, red, red_have)]
    fixed = kept = exact_kept = 0
    for _ in range(300):
        slot, got = int(rng.integers(0, r)), int(rng.integers(0, 2))
        ids = rng.permutation(k)[: rng.integers(0, k + 1)].astype(np.int64)
        new_vals = rng.normal(size=(len(ids), 3))
        # some keys come with the value the ring holds, some with one axis changed
        same = rng.random(len(ids)) < 0.4
        new_vals[same] = vals[slot, ids[same]]
        axis = same & (rng.random(len(ids)) < 0.5)
        new_vals[axis, rng.integers(0, 3)] += 1.0
        was_guess, known = guess[slot, ids].copy(), have[slot, ids].copy()
        exact_rec = known & (status[slot, ids] == 1) & ~was_guess
        before = vals[slot, ids].copy()
        got_counts = _write_keys(vals, have, status, guess, slot, ids, new_vals, got)
        want_counts = naive.write_packet(
            want[0], want[1], want[2], want[3], slot, ids, new_vals, got
        )
        assert got_counts == want_counts
        fixed += want_counts[1]
        kept += int((known & was_guess & (got == 0) & (before == new_vals).all(axis=1)).sum())
        assert np.array_equal(vals[slot, ids[exact_rec]], before[exact_rec])
        exact_kept += int((exact_rec & (got == 0)).sum())
        off = int(rng.integers(0, 2))
        new_red = rng.integers(0, 256, (len(ids), 6)).astype(np.uint8)
        _write_redundancy(red, red_have, slot, off, ids, new_red)
        want[4][slot, off, ids] = new_red
        want[5][slot, off, ids] = True
        for a, b in zip([vals, have, status, guess, red, red_have], want):
            assert np.array_equal(a, b)
    assert fixed > 0 and kept > 0 and exact_kept > 0  # every case was met


def test_bone_anchors_equal_the_oracle() -> None:
    """The rc decoder's side information (known joints a rigid bone away) on a real rig,
    with known keys at random: parent first, then children in key order, at most two."""
    from codec.stream.syndromes import SyndromeDecoder

    motion = load_motion(str(DATA / "003_01.bvh")) if (DATA / "003_01.bvh").exists() else FLIP
    dec = SyndromeDecoder(preset("default", motion.skeleton))
    n_keys = len(dec.parent)
    assert (dec.parent >= 0).any()
    rng = np.random.default_rng(5)
    frame = rng.normal(size=(n_keys, 3))
    for _ in range(20):
        known = rng.random(n_keys) < rng.random()
        keys = rng.permutation(n_keys)[: rng.integers(1, n_keys)].astype(np.int64)
        anc, alen = np.zeros((len(keys), 2, 3)), np.zeros((len(keys), 2))
        cnt = np.zeros(len(keys), dtype=np.int64)
        _bone_anchors(
            keys, known, frame, dec.parent, dec.bone, dec._child_ptr, dec._child_idx,
            anc, alen, cnt,
        )  # fmt: skip
        want = naive.bone_anchors(keys, known, frame, dec.parent, dec.bone, dec.children)
        np.testing.assert_array_equal(anc, want[0])
        np.testing.assert_array_equal(alen, want[1])
        np.testing.assert_array_equal(cnt, want[2])


def test_bone_check_equals_the_oracle() -> None:
    """The rc decoder's bone check on a real rig: keys decoded at random, some near their
    bones' lengths and some off, against joints known before the call or decoded in it."""
    from codec.stream.syndromes import SyndromeDecoder

    motion = load_motion(str(DATA / "003_01.bvh")) if (DATA / "003_01.bvh").exists() else FLIP
    dec = SyndromeDecoder(preset("default", motion.skeleton))
    n_keys = len(dec.parent)
    rng = np.random.default_rng(8)
    seen: set[bool] = set()
    for _ in range(40):
        frame = rng.normal(scale=0.3, size=(n_keys, 3))
        known = rng.random(n_keys) < rng.random()
        keys = rng.permutation(n_keys)[: rng.integers(1, n_keys)].astype(np.int64)
        ok = rng.random(len(keys)) < 0.7
        values = rng.normal(scale=0.3, size=(len(keys), 3))
        # place some decoded keys exactly a bone's length (+- a little) from their parent
        for i in np.flatnonzero(ok & (dec.parent[keys] >= 0))[::2]:
            k, p = keys[i], dec.parent[keys[i]]
            d = rng.normal(size=3)
            values[i] = frame[p] + d / np.linalg.norm(d) * (dec.bone[k] + rng.normal(0, 0.01))
        bad = np.empty(len(keys), dtype=bool)
        _broken_bones(
            keys, ok, values, known, frame, dec._bone_child, dec.parent, dec.bone,
            dec._bone_tol, bad,
        )  # fmt: skip
        want = naive.broken_bones(
            keys, ok, values, known, frame, dec._bone_child, dec.parent, dec.bone, dec._bone_tol
        )
        np.testing.assert_array_equal(bad, want)
        seen.update(bool(x) for x in want[ok])
    assert seen == {False, True}  # both kinds of decoded key met
