"""Bezier interpolation of lost keys: the kernel against the numpy oracle of tests/naive.py."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from codec.curves import estimate_lost
from codec.errors import InputError
from tests import naive

pytestmark = pytest.mark.kernels


def test_linear_motion_is_interpolated_exactly() -> None:
    t = np.arange(41, dtype=np.float64)
    vals = np.stack([0.01 * t, -0.02 * t + 1, 0.5 + 0 * t], axis=1)[:, None, :]  # (W, 1, 3)
    have = np.ones((41, 1), dtype=bool)
    have[17:24] = False
    for center in range(17, 24):
        est, sigma, held = estimate_lost(
            have, vals, center, np.array([0]), np.array([False]), np.array([1e-4])
        )
        np.testing.assert_allclose(est[0], vals[center, 0], atol=1e-12)
        assert not held[0] and (sigma > 0).all()


def test_one_sided_keys_are_held_and_no_neighbour_is_nan() -> None:
    vals = np.arange(30, dtype=np.float64).reshape(10, 1, 3)
    have = np.zeros((10, 1), dtype=bool)
    have[2] = True
    est, _, held = estimate_lost(have, vals, 6, np.array([0]), np.array([False]), np.array([1e-3]))
    assert held[0] and np.array_equal(est[0], vals[2, 0])
    est, _, held = estimate_lost(
        np.zeros((10, 1), dtype=bool), vals, 6, np.array([0]), np.array([False]), np.array([1e-3])
    )
    assert np.isnan(est).all()


def test_a_held_key_s_sigma_grows_with_the_speed_on_its_side() -> None:
    """Held keys, by hand: sigma = floor + (speed + HOLD_SPEED) * distance, the speed from
    the two nearest keys on the known side (either side), else HOLD_SPEED_UNKNOWN; angle
    keys take the HOLD_TURN pair, their speed measured across the turn. The value goes on
    at that speed, damped: v_near + v * HOLD_TAU * (1 - exp(-d / HOLD_TAU))."""
    from codec._curve_kernels import (
        HOLD_SPEED,
        HOLD_SPEED_UNKNOWN,
        HOLD_TAU,
        HOLD_TURN,
        HOLD_TURN_UNKNOWN,
    )

    def damped(d: float) -> float:
        return HOLD_TAU * (1 - np.exp(-d / HOLD_TAU))

    fl = np.array([1e-3])
    no_wrap, wrap = np.array([False]), np.array([True])
    vals = np.zeros((12, 1, 3))
    vals[:, 0, 0] = 0.02 * np.arange(12)  # 2 cm a frame along x, still along y and z
    for known, center, dist, go in (((2, 4), 7, 3, 1), ((8, 11), 5, 3, -1)):  # past, future
        have = np.zeros((12, 1), dtype=bool)
        have[list(known)] = True
        est, sigma, held = estimate_lost(have, vals, center, np.array([0]), no_wrap, fl)
        assert held[0]
        near = vals[known[0] if go < 0 else known[1], 0]
        assert np.allclose(est[0], near + go * np.array([0.02, 0.0, 0.0]) * damped(dist))
        want = fl[0] + (np.array([0.02, 0.0, 0.0]) + HOLD_SPEED) * dist
        assert np.allclose(sigma[0], want)
    have = np.zeros((12, 1), dtype=bool)
    have[9] = True  # one key only, after: its speed is unknown
    est, sigma, _ = estimate_lost(have, vals, 4, np.array([0]), no_wrap, fl)
    assert np.allclose(sigma[0], fl[0] + (HOLD_SPEED_UNKNOWN + HOLD_SPEED) * 5)
    assert np.array_equal(est[0], vals[9, 0])  # nothing to extrapolate from: held still
    _, sigma, _ = estimate_lost(have, vals, 4, np.array([0]), wrap, fl)
    assert np.allclose(sigma[0], fl[0] + (HOLD_TURN_UNKNOWN + HOLD_TURN) * 5)
    ang = np.zeros((12, 1, 3))
    ang[8, 0, 0], ang[10, 0, 0] = 178.0, -174.0  # 8 degrees in 2 frames, through 180
    have = np.zeros((12, 1), dtype=bool)
    have[[8, 10]] = True
    est, sigma, _ = estimate_lost(have, ang, 5, np.array([0]), wrap, fl)
    assert np.isclose(sigma[0, 0], fl[0] + (4.0 + HOLD_TURN) * 3)
    assert np.isclose(est[0, 0], 178.0 - 4.0 * damped(3))  # backwards: -4 degrees a frame


def test_a_coasting_key_goes_at_most_hold_reach_from_its_key() -> None:
    """Two keys a glitch apart (the capture jumps 0.56 m in a frame, as 003_02 does) would
    send a coasting key metres away; it stops HOLD_REACH from its nearest key (angles:
    HOLD_REACH_TURN), in either direction, and a slow key is not touched by the cap."""
    from codec._curve_kernels import HOLD_REACH, HOLD_REACH_TURN

    fl, no_wrap, wrap = np.array([1e-3]), np.array([False]), np.array([True])
    vals = np.zeros((30, 1, 3))
    vals[:13, 0, 0] = 0.8
    vals[13, 0, 0] = 0.24  # the glitch: -0.56 m a frame
    vals[:, 0, 1] = 0.001 * np.arange(30)  # 1 mm a frame: far from the cap
    have = np.zeros((30, 1), dtype=bool)
    have[[12, 13]] = True
    est, _, held = estimate_lost(have, vals, 25, np.array([0]), no_wrap, fl)
    assert held[0]
    assert np.isclose(est[0, 0], 0.24 - HOLD_REACH)
    assert 0.013 < est[0, 1] < 0.013 + 0.001 * 12
    have[:] = False
    have[[16, 17]] = True  # from the future side, backwards: the same cap
    vals[16:, 0, 0] = 5.0
    vals[17:, 0, 0] = 3.0
    est, _, _ = estimate_lost(have, vals, 2, np.array([0]), no_wrap, fl)
    assert np.isclose(est[0, 0], 5.0 + HOLD_REACH)
    ang = np.zeros((30, 1, 3))
    ang[12, 0, 0], ang[13, 0, 0] = 170.0, -150.0  # +40 degrees a frame through 180
    have[:] = False
    have[[12, 13]] = True
    est, _, _ = estimate_lost(have, ang, 25, np.array([0]), wrap, fl)
    assert np.isclose(est[0, 0], -150.0 + HOLD_REACH_TURN)


def test_angles_are_unwrapped_across_the_turn() -> None:
    vals = np.zeros((5, 1, 3))
    vals[:, 0, 0] = [170.0, 178.0, 0.0, -166.0, -158.0]  # +8 degrees per frame through 180
    have = np.ones((5, 1), dtype=bool)
    have[2] = False
    est, _, _ = estimate_lost(have, vals, 2, np.array([0]), np.array([True]), np.array([0.05]))
    assert abs(((est[0, 0] - 186.0 + 180) % 360) - 180) < 0.5


def test_kernel_matches_the_numpy_oracle() -> None:
    rng = np.random.default_rng(0)
    for _ in range(300):
        w, k = 60, 12
        have = rng.random((w, k)) < rng.uniform(0.05, 0.9)
        vals = rng.normal(size=(w, k, 3)) * rng.choice([0.3, 100.0])
        center = int(rng.integers(0, w))
        cols = np.flatnonzero(~have[center])
        if not len(cols):
            continue
        wrap = rng.random(len(cols)) < 0.3
        floor = np.full(len(cols), 1e-3)
        fps = float(rng.choice([30.0, 24.0, 60.0, 120.0]))
        nb = naive.find_neighbours(have, vals, center, cols)
        e1, s1, h1 = naive.interpolate(nb, wrap, floor[:, None], 30.0 / fps)
        e2, s2, h2 = estimate_lost(have, vals, center, cols, wrap, floor, fps)
        assert np.array_equal(np.isnan(e1), np.isnan(e2)) and np.array_equal(h1, h2)
        ok = ~np.isnan(e1).any(axis=1)
        np.testing.assert_allclose(e2[ok], e1[ok], atol=1e-9, rtol=1e-12)
        np.testing.assert_allclose(s2[ok], s1[ok], atol=1e-9, rtol=1e-12)


def test_a_held_key_coasts_the_same_in_time_at_any_rate() -> None:
    """Distances and speeds are in reference frames (1/30 s): a key held 0.5 s past a
    steady motion coasts to the same value with the same sigma at 30 and 120 fps; counted
    in frames, 120 fps would have given HOLD_SPEED's part of the sigma four times the
    distance. (A two-sided gap's
    sigma is not rate-free: its bend comes from tangents at the next key out, one frame
    away, which a higher rate brings closer.)"""
    fl = np.array([1e-3])
    out = {}
    for fps in (30.0, 120.0):
        t = np.arange(int(2.0 * fps)) / fps
        vals = np.stack([0.3 * t, np.sin(t), 0.1 * t * t], axis=1)[:, None, :]
        have = np.ones((len(t), 1), dtype=bool)
        center = int(1.0 * fps)
        have[center - int(0.5 * fps) + 1 :] = False  # the last 0.5 s unknown
        col, no_wrap = np.array([0]), np.array([False])
        est, sigma, held = estimate_lost(have, vals, center, col, no_wrap, fl, fps)
        assert held[0]
        out[fps] = est[0], sigma[0]
        if fps == 120.0:
            frames = estimate_lost(have, vals, center, col, no_wrap, fl)[1][0, 0]
            assert frames > 1.5 * sigma[0, 0]  # (0.33 m against 0.20)
    # x moves at a steady 0.3 m/s: its two nearest keys give the same speed in time
    np.testing.assert_allclose(out[120.0][0][0], out[30.0][0][0], rtol=1e-9)
    np.testing.assert_allclose(out[120.0][1][0], out[30.0][1][0], rtol=1e-9)


def test_edge_rows_and_no_lost_keys() -> None:
    rng = np.random.default_rng(1)
    have = rng.random((9, 4)) < 0.5
    vals = rng.normal(size=(9, 4, 3))
    for center in (0, 8):
        cols = np.arange(4)
        e1, s1, h1 = naive.interpolate(
            naive.find_neighbours(have, vals, center, cols),
            np.zeros(4, bool),
            np.full((4, 1), 1e-3),
        )
        e2, s2, h2 = estimate_lost(have, vals, center, cols, np.zeros(4, bool), np.full(4, 1e-3))
        np.testing.assert_allclose(e2, e1, atol=1e-12)
        np.testing.assert_allclose(s2, s1, atol=1e-12)
        assert np.array_equal(h1, h2)
    est, sigma, held = estimate_lost(
        have, vals, 3, np.zeros(0, np.int64), np.zeros(0, bool), np.zeros(0)
    )
    assert est.shape == sigma.shape == (0, 3) and held.shape == (0,)


def _args(**change: Any) -> dict[str, Any]:
    args: dict[str, Any] = {
        "have": np.ones((5, 4), dtype=bool),
        "values": np.zeros((5, 4, 3)),
        "center": 2,
        "cols": np.array([0, 3]),
        "wrap": np.zeros(2, dtype=bool),
        "floor": np.full(2, 1e-3),
    }
    args.update(change)
    return args


@pytest.mark.parametrize(
    "change, message",
    [
        ({"have": np.ones((5, 4), dtype=np.uint8)}, r"have must be a \(W, K\) bool array"),
        ({"have": np.ones(5, dtype=bool)}, r"have must be a \(W, K\) bool array"),
        ({"values": np.zeros((5, 4, 2))}, r"values must be a \(5, 4, 3\) float array"),
        ({"values": np.zeros((5, 4, 3), dtype=np.int64)}, "got dtype int64"),
        ({"center": 5}, r"center must be an integer row in \[0, 5\), got 5"),
        ({"center": -1}, "center must be an integer row"),
        ({"center": 2.0}, "center must be an integer row"),
        ({"cols": np.array([0.0, 3.0])}, r"cols must be an \(N,\) integer array"),
        ({"cols": np.array([[0, 3]])}, r"cols must be an \(N,\) integer array"),
        ({"cols": np.array([0, 4])}, r"cols must be key indices in \[0, 4\), got 0..4"),
        ({"cols": np.array([-1, 3])}, "cols must be key indices"),
        ({"wrap": np.zeros(3, dtype=bool)}, r"wrap must be an \(2,\) bool array"),
        ({"wrap": np.zeros(2)}, "wrap must be an"),
        ({"floor": np.full(3, 1e-3)}, r"floor must be an \(2,\) float array"),
        ({"floor": np.array([1e-3, np.nan])}, "floor must be finite and >= 0"),
        ({"floor": np.array([1e-3, -1.0])}, "floor must be finite and >= 0"),
    ],
)
def test_inputs_are_checked_before_the_kernel_runs(change: dict[str, Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        estimate_lost(**_args(**change))


def test_values_need_not_be_finite_where_keys_are_unknown() -> None:
    args = _args()
    args["have"][1] = False
    args["values"][1] = np.nan
    est, _, _ = estimate_lost(**args)
    assert np.isfinite(est).all()
