"""Bezier interpolation of lost keys: the numpy reference and the jitted hot path agree."""

from __future__ import annotations

import numpy as np

from codec.curves import estimate_lost, find_neighbours, interpolate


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


def test_angles_are_unwrapped_across_the_turn() -> None:
    vals = np.zeros((5, 1, 3))
    vals[:, 0, 0] = [170.0, 178.0, 0.0, -166.0, -158.0]  # +8 degrees per frame through 180
    have = np.ones((5, 1), dtype=bool)
    have[2] = False
    est, _, _ = estimate_lost(have, vals, 2, np.array([0]), np.array([True]), np.array([0.05]))
    assert abs(((est[0, 0] - 186.0 + 180) % 360) - 180) < 0.5


def test_jitted_path_matches_the_numpy_reference() -> None:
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
        e1, s1, h1 = interpolate(find_neighbours(have, vals, center, cols), wrap, floor[:, None])
        e2, s2, h2 = estimate_lost(have, vals, center, cols, wrap, floor)
        assert np.array_equal(np.isnan(e1), np.isnan(e2)) and np.array_equal(h1, h2)
        ok = ~np.isnan(e1).any(axis=1)
        np.testing.assert_allclose(e2[ok], e1[ok], atol=1e-9, rtol=1e-12)
        np.testing.assert_allclose(s2[ok], s1[ok], atol=1e-9, rtol=1e-12)
