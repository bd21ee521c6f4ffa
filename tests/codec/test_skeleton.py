"""Kinematics: the FK and IK kernels against the numpy oracles of tests/naive.py, round trips,
resampling, and the wrappers' input checks."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from codec._ik_kernels import _swing
from codec.errors import ConfigError, InputError
from codec.rotations import euler_to_matrix
from codec.skeleton import (
    Motion,
    Skeleton,
    forward_kinematics,
    ik_plan,
    inverse_kinematics,
    positions,
    resample,
)
from node.sources import load_motion
from tests import naive
from tests.conftest import CLIP_FRAMES, DATA, needs_data

pytestmark = pytest.mark.kernels


# Without JIT the kernels run as Python, about 200 times slower: the round trips then take
# every clip's first frames only (enough to run every line of the kernels; the jitted run
# takes whole clips).
_FRAMES = 240 if os.environ.get("NUMBA_DISABLE_JIT") == "1" else None


def _fk_ik_fk_error_mm(spec: str) -> float:
    m = load_motion(spec)
    m = m.slice(0, _FRAMES or m.n_frames)
    p = positions(m)
    back = positions(inverse_kinematics(m.skeleton, p, m.fps))
    return float(np.abs(back - p).max() * 1000)


@needs_data
@pytest.mark.parametrize("clip", sorted(CLIP_FRAMES))
def test_fk_ik_fk_round_trip_on_every_shared_clip(clip: str) -> None:
    assert _fk_ik_fk_error_mm(str(DATA / clip)) <= 0.1


@pytest.mark.parametrize("name", ["walk", "jump", "flip"])
def test_fk_ik_fk_round_trip_builtin(name: str) -> None:
    assert _fk_ik_fk_error_mm(f"builtin:{name}") <= 0.1


def test_ik_restores_bone_lengths_from_noisy_positions() -> None:
    m = load_motion("builtin:walk").slice(0, 60)
    p = positions(m)
    noisy = p + np.random.default_rng(0).normal(scale=0.01, size=p.shape)
    back = positions(inverse_kinematics(m.skeleton, noisy, m.fps))
    par = np.array(m.skeleton.parents[1:])
    lengths = np.linalg.norm(back[:, 1:] - back[:, par], axis=-1)
    np.testing.assert_allclose(
        lengths, np.broadcast_to(m.skeleton.bone_lengths()[1:], lengths.shape), atol=1e-9
    )


def test_resample_integer_ratio_is_exact_decimation() -> None:
    m = load_motion("builtin:flip")
    r = resample(m, 30)
    assert r.fps == 30 and r.n_frames == 300
    np.testing.assert_array_equal(r.rotations, m.rotations[::4])


def test_resample_fractional_ratio_interpolates() -> None:
    m = load_motion("builtin:walk")
    r = resample(m, 50)
    assert r.n_frames == int((m.n_frames - 1) / 2.4) + 1
    pr, pm = positions(r.slice(0, 6)), positions(m.slice(0, 13))
    # frame 5 at 50 fps is t = 0.1 s = frame 12 at 120 fps exactly
    np.testing.assert_allclose(pr[5], pm[12], atol=1e-9)
    # a frame between two samples lies where blending its neighbours puts it (to within 1 mm)
    mid = pr[1]  # t = 0.02 s = frame 2.4
    blend = 0.6 * pm[2] + 0.4 * pm[3]
    assert np.abs(mid - blend).max() < 1e-3


def test_resample_rejects_bad_rate() -> None:
    with pytest.raises(ConfigError):
        resample(load_motion("builtin:walk"), 0)


# --- kernels against their oracles -----------------------------------------------------------
def _random_motion(frames: int = 12, seed: int = 0) -> Motion:
    m = load_motion("builtin:walk").slice(0, frames)
    rng = np.random.default_rng(seed)
    rot = euler_to_matrix(rng.uniform(-180, 180, m.rotations.shape[:3]), "ZXY")
    trans = m.translations + rng.normal(scale=0.05, size=m.translations.shape)
    return Motion(m.skeleton, m.fps, rot, trans)


def test_fk_kernel_matches_the_oracle() -> None:
    m = _random_motion()
    pos, glob = forward_kinematics(m)
    want_pos, want_glob = naive.forward_kinematics(m.rotations, m.translations, m.skeleton.parents)
    np.testing.assert_allclose(pos, want_pos, atol=1e-12)
    np.testing.assert_allclose(glob, want_glob, atol=1e-12)


def test_swing_kernel_matches_the_oracle() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 3))
    b = np.concatenate([rng.normal(size=(30, 3)), -a[30:35], 2.5 * a[35:]])  # opposite, same
    out = np.empty((3, 3))
    for i in range(len(a)):
        _swing(a[i], b[i], out)
        np.testing.assert_allclose(out, naive.rotation_between(a[i], b[i]), atol=1e-9)
    _swing(np.zeros(3), b[0], out)
    np.testing.assert_array_equal(out, np.eye(3))


def test_rotation_oracles_are_right() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    r = naive.rotation_between(a, b)
    got = np.einsum("nij,nj->ni", r, a / np.linalg.norm(a, axis=1, keepdims=True))
    np.testing.assert_allclose(got, b / np.linalg.norm(b, axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    opp = naive.rotation_between(a, -a)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", opp, a), -a, atol=1e-9)
    true = euler_to_matrix(rng.uniform(-180, 180, (10, 3)), "XYZ")
    src = rng.normal(size=(4, 3))
    dst = np.einsum("fij,nj->fni", true, src)
    np.testing.assert_allclose(naive.kabsch(src, dst, np.ones(4)), true, atol=1e-9)


@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_ik_kernel_matches_the_oracle(noise: float) -> None:
    m = _random_motion(seed=1)
    p = positions(m) + np.random.default_rng(2).normal(scale=noise, size=(m.n_frames, 26, 3))
    plan = ik_plan(m.skeleton)
    got = inverse_kinematics(m.skeleton, p, m.fps, plan).rotations
    np.testing.assert_allclose(got, naive.inverse_kinematics(p, plan), atol=1e-9)


def test_ik_kernel_matches_the_oracle_with_a_given_root_rotation() -> None:
    m = _random_motion(seed=4)
    p = positions(m)
    root = m.rotations[:, 0]
    got = inverse_kinematics(m.skeleton, p, m.fps, root_rotation=root).rotations
    np.testing.assert_allclose(got[:, 0], root, atol=0)
    np.testing.assert_allclose(
        got, naive.inverse_kinematics(p, ik_plan(m.skeleton), root), atol=1e-9
    )


# --- the IK plan belongs to its skeleton -----------------------------------------------------
def _stretched(sk: Skeleton, factor: float) -> Skeleton:
    return dataclasses.replace(sk, offsets=sk.offsets * factor)


def test_a_plan_is_used_only_with_its_own_skeleton() -> None:
    m = load_motion("builtin:walk").slice(0, 5)
    sk = m.skeleton
    p = positions(m)
    big = _stretched(sk, 2.0)
    plan, big_plan = ik_plan(sk), ik_plan(big)
    assert plan.arrays is plan.arrays  # built once
    np.testing.assert_allclose(big_plan.arrays[5], 2.0 * plan.arrays[5])
    with pytest.raises(InputError, match="plan was made for another skeleton"):
        inverse_kinematics(big, p, m.fps, plan)
    # an equal skeleton (a second copy, as a config blob rebuilds it) may share the plan
    twin = Skeleton.from_dict(sk.to_dict())
    np.testing.assert_array_equal(
        inverse_kinematics(twin, p, m.fps, plan).rotations,
        inverse_kinematics(sk, p, m.fps, plan).rotations,
    )
    # each plan gives its own skeleton's answer, in any order of use
    again = inverse_kinematics(big, 2.0 * p, m.fps, big_plan).rotations
    np.testing.assert_allclose(again, inverse_kinematics(sk, p, m.fps, plan).rotations, atol=1e-9)


# --- input checks ------------------------------------------------------------------------------
def test_ik_inputs_are_checked_before_the_kernel_runs() -> None:
    m = load_motion("builtin:walk").slice(0, 4)
    sk, p = m.skeleton, positions(m)
    bad_nan = p.copy()
    bad_nan[2, 3, 1] = np.nan
    cases = [
        ({"global_positions": p[:, :-1]}, r"global_positions must have shape \(F, 26, 3\)"),
        ({"global_positions": p[..., :2]}, r"global_positions must have shape \(F, 26, 3\)"),
        ({"global_positions": p[0]}, r"global_positions must have shape \(F, 26, 3\)"),
        ({"global_positions": bad_nan}, "global_positions must be finite"),
        ({"global_positions": p.astype(complex)}, "global_positions must hold real numbers"),
        ({"root_rotation": m.rotations[:3, 0]}, r"root_rotation must have shape \(4, 3, 3\)"),
        ({"root_rotation": np.full((4, 3, 3), np.inf)}, "root_rotation must be finite"),
    ]
    for change, message in cases:
        args = {"global_positions": p, "root_rotation": None, **change}
        with pytest.raises(InputError, match=message):
            inverse_kinematics(sk, args["global_positions"], m.fps, None, args["root_rotation"])


def test_fk_inputs_are_checked_before_the_kernel_runs() -> None:
    m = load_motion("builtin:walk").slice(0, 3)
    rot = m.rotations.copy()
    rot[1, 2, 0, 0] = np.nan
    with pytest.raises(InputError, match=r"motion\.rotations must be finite"):
        forward_kinematics(Motion(m.skeleton, m.fps, rot, m.translations))
    trans = m.translations.copy()
    trans[0, 0, 0] = np.inf
    with pytest.raises(InputError, match=r"motion\.translations must be finite"):
        forward_kinematics(Motion(m.skeleton, m.fps, m.rotations, trans))
    ints = np.zeros(m.translations.shape, dtype=np.int64)
    pos, _ = forward_kinematics(Motion(m.skeleton, m.fps, m.rotations, ints))  # type: ignore[arg-type]
    assert pos.dtype == np.float64
