"""Quantisation and exact LLRs, against brute-force sums over every code value."""

from __future__ import annotations

from math import erf, sqrt

import numpy as np
import pytest

from codec.errors import ConfigError
from codec.quantize import Quantizer


def test_fixed_point_round_trip_within_half_a_step() -> None:
    q = Quantizer("fixed", 16, -8.192, 8.192)
    v = np.random.default_rng(0).uniform(-8.192, 8.192, (100, 3))
    assert np.abs(q.round_trip(v) - v).max() <= q.step / 2 + 1e-12
    np.testing.assert_array_equal(q.from_bits(q.to_bits(v)), q.round_trip(v))
    assert q.to_bits(v).shape == (100, 48)


def test_gray_code_neighbours_differ_in_one_bit() -> None:
    q = Quantizer("fixed", 10, 0.0, 1023.0)
    codes = q.to_codes(np.arange(1024.0))
    diff = codes[1:] ^ codes[:-1]
    assert np.all((diff & (diff - 1)) == 0) and np.all(diff != 0)


def test_float32_is_bit_exact() -> None:
    q = Quantizer("float32")
    v = np.random.default_rng(1).normal(size=(50, 3)).astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(q.from_bits(q.to_bits(v)), v)
    assert q.to_bits(v).shape == (50, 96)


def _phi(x: float) -> float:
    return 0.5 * (1 + erf(x / sqrt(2)))


def _brute_fixed_llrs(q: Quantizer, x_hat: float, sigma: float) -> np.ndarray:
    n = 1 << q.bits
    levels = q.lo + np.arange(n) * q.step
    lo = np.concatenate([[-np.inf], levels[:-1] + q.step / 2])
    hi = np.concatenate([levels[1:] - q.step / 2, [np.inf]])
    mass = np.array([_phi((h - x_hat) / sigma) - _phi((a - x_hat) / sigma) for a, h in zip(lo, hi)])
    codes = q.to_codes(levels)
    out = []
    for j in range(q.bits - 1, -1, -1):
        one = ((codes >> j) & 1).astype(bool)
        p1, p0 = mass[one].sum(), mass[~one].sum()
        out.append(np.clip(np.log(max(p0, 1e-300) / max(p1, 1e-300)), -30, 30))
    return np.array(out)


@pytest.mark.parametrize("sigma_steps", [0.1, 0.7, 3.0, 40.0, 300.0])
def test_gray_llrs_match_brute_force(sigma_steps: float) -> None:
    q = Quantizer("fixed", 10, -1.0, 1.0)
    rng = np.random.default_rng(int(sigma_steps * 10))
    for x_hat in rng.uniform(-1.1, 1.1, 6):
        got = q.llrs(np.array([[x_hat]]), sigma_steps * q.step)[0]
        want = _brute_fixed_llrs(q, x_hat, sigma_steps * q.step)
        np.testing.assert_allclose(got, want, atol=2e-6, rtol=1e-4)


def _brute_float_llrs(x_hat: float, sigma: float, n: int = 400_001) -> np.ndarray:
    # fine Riemann sum of the Gaussian over the value line, bits of each sample's float32
    xs = np.linspace(x_hat - 9 * sigma, x_hat + 9 * sigma, n)
    w = np.exp(-0.5 * ((xs - x_hat) / sigma) ** 2)
    bits = (xs.astype(np.float32).view(np.uint32)[:, None] >> np.arange(31, -1, -1)) & 1
    p1 = (w[:, None] * bits).sum(0)
    p0 = w.sum() - p1
    return np.clip(np.log(np.maximum(p0, 1e-300) / np.maximum(p1, 1e-300)), -30, 30)


@pytest.mark.parametrize("x_hat, sigma", [(0.1234, 0.001), (-1.7, 0.05), (0.002, 0.01), (2.0, 0.3)])
def test_float32_llrs_match_a_fine_numerical_integral(x_hat: float, sigma: float) -> None:
    got = Quantizer("float32").llrs(np.array([[x_hat]]), sigma)[0]
    want = _brute_float_llrs(x_hat, sigma)
    informative = np.abs(want) < 25  # the integral's resolution limits the saturated ones
    np.testing.assert_allclose(got[informative], want[informative], atol=0.02)
    assert np.all(np.sign(got[~informative]) == np.sign(want[~informative]))


def test_float32_llr_magnitude_rises_with_significance() -> None:
    """The paper's rule: |LLR(b_i)| < |LLR(b_i+1)| towards the most significant bits."""
    llr = np.abs(Quantizer("float32").llrs(np.array([[0.8]]), 0.001)[0])
    mantissa = llr[9:]
    assert np.all(np.diff(mantissa) <= 1e-9)
    assert llr[:9].min() >= mantissa.max()


def test_bad_quantiser_settings() -> None:
    with pytest.raises(ConfigError):
        Quantizer("fixed", 40)
    with pytest.raises(ConfigError):
        Quantizer("fixed", 16, 1.0, 1.0)
    with pytest.raises(ConfigError):
        Quantizer("int8")
