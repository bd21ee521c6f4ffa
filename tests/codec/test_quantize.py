"""Quantisation, and the exact LLR kernels against the brute-force sums of tests/naive.py."""

from __future__ import annotations

import numpy as np
import pytest

from codec import _quantize_kernels
from codec.errors import ConfigError, InputError
from codec.quantize import LLR_CLIP, Quantizer
from tests import naive

pytestmark = pytest.mark.kernels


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


def _window_reaches_an_end(q: Quantizer, x_hat: float, sigma: float) -> bool:
    """Whether the estimate's 9-sigma window spans more than MAX_GRID steps and crosses an
    end of the range: the kernel's bounded (not exact) case."""
    mu, s = (x_hat - q.lo) / q.step, sigma / q.step
    top = (1 << q.bits) - 1
    inside = min(top, np.ceil(mu + 9 * s)) - max(0, np.floor(mu - 9 * s)) + 1
    crosses = not (mu - 9 * s > 0.5 and mu + 9 * s < top - 0.5)
    return bool(crosses and inside > _quantize_kernels.MAX_GRID)


@pytest.mark.parametrize("bits, sigma_steps", [(10, 0.1), (10, 0.7), (10, 3.0), (10, 40.0),
                                               (10, 300.0), (12, 25.0), (12, 3000.0)])  # fmt: skip
def test_gray_llrs_match_brute_force(bits: int, sigma_steps: float) -> None:
    """Exact where the estimate's window stays inside the range (the Fourier and run sums)
    or is narrow; within 0.2 where a window of more than MAX_GRID steps crosses an end
    (its bits finer than a grid cell taken as balanced within each cell)."""
    q = Quantizer("fixed", bits, -1.0, 1.0)
    rng = np.random.default_rng(int(sigma_steps * 10) + bits)
    seen = set()
    for x_hat in np.concatenate([rng.uniform(-1.1, 1.1, 6), rng.uniform(-0.3, 0.3, 3)]):
        sigma = sigma_steps * q.step
        got = q.llrs(np.array([[x_hat]]), sigma)[0]
        want = naive.gray_llrs(q, x_hat, sigma)
        bounded = _window_reaches_an_end(q, x_hat, sigma)
        seen.add(bounded)
        if bounded:
            np.testing.assert_allclose(got, want, atol=0.2)
        else:
            np.testing.assert_allclose(got, want, atol=2e-6, rtol=1e-4)
    # each case meets the regimes it can: the bounded one where a window is wide enough, the
    # exact one where some estimate's window fits inside the range
    assert (True in seen) == (sigma_steps * 18 > _quantize_kernels.MAX_GRID)
    if sigma_steps * 9 < 0.3 * (1 << bits):  # (the estimates within 0.3 of the middle)
        assert False in seen


def test_bounded_llrs_near_an_end_stay_close() -> None:
    """The bounded case at its worst: an estimate a few sigma past an end of the range with
    a window just over MAX_GRID cells, where the density falls by about 30 % across a cell
    (0.152 off in an LLR of about 12, found by a review); a scan past both ends stays under
    0.2."""
    q = Quantizer("fixed", 10, -1.0, 1.0)
    sigma = 27.2368 * q.step
    got = q.llrs(np.array([[1.22799265]]), sigma)[0]
    want = naive.gray_llrs(q, 1.22799265, sigma)
    assert 0.1 < np.abs(got - want).max() < 0.2
    worst = 0.0
    for s_steps in (15.0, 27.2368, 60.0):
        for x in np.linspace(0.9, 1.4, 41):
            for v in (x, -x):
                d = q.llrs(np.array([[v]]), s_steps * q.step)[0]
                worst = max(worst, float(np.abs(d - naive.gray_llrs(q, v, s_steps * q.step)).max()))
    assert worst < 0.2


@pytest.mark.parametrize("x_hat, sigma", [(0.1234, 0.001), (-1.7, 0.05), (0.002, 0.01), (2.0, 0.3)])
def test_float32_llrs_match_a_fine_numerical_integral(x_hat: float, sigma: float) -> None:
    got = Quantizer("float32").llrs(np.array([[x_hat]]), sigma)[0]
    want = naive.float32_llrs(x_hat, sigma)
    informative = np.abs(want) < 25  # the integral's resolution limits the saturated ones
    np.testing.assert_allclose(got[informative], want[informative], atol=0.02)
    assert np.all(np.sign(got[~informative]) == np.sign(want[~informative]))


def test_a_certain_value_gives_saturated_llrs_of_its_own_bits() -> None:
    # (fixed point only: the float32 kernel assumes sigma well above the float32 resolution
    # at x_hat, see Quantizer.llrs)
    q = Quantizer("fixed", 12, -1.0, 1.0)
    v = np.array([[-0.75 + 0.3 * q.step, 0.1234, 0.5]])  # not on a rounding boundary
    sign = 1.0 - 2.0 * q.to_bits(v)
    np.testing.assert_array_equal(q.llrs(v, 0.0), LLR_CLIP * sign)
    np.testing.assert_array_equal(q.llrs(v, 0.0, clip=3.0), 3.0 * sign)


def test_llrs_keep_the_leading_shape_and_broadcast_sigma() -> None:
    q = Quantizer("fixed", 10, -1.0, 1.0)
    x = np.random.default_rng(4).uniform(-1, 1, (4, 5, 3))
    sigma = np.array([0.01, 0.02, 0.05])
    out = q.llrs(x, sigma)
    assert out.shape == (4, 5, 30)
    np.testing.assert_array_equal(out[2, 3, 10:20], q.llrs(x[2, 3, 1:2], sigma[1]))
    np.testing.assert_array_equal(
        q.llrs(x.astype(np.float32), 0.01), q.llrs(x.astype(np.float32).astype(np.float64), 0.01)
    )


@pytest.mark.parametrize(
    "x_hat, sigma, message",
    [
        (np.array([[0.1, np.nan, 0.2]]), 0.1, "x_hat must be finite"),
        (np.array([[0.1, np.inf, 0.2]]), 0.1, "x_hat must be finite"),
        (np.array([[0.1, 0.2, 0.3]]), np.array([0.1, np.nan, 0.1]), "sigma must be finite"),
        (np.array([[0.1, 0.2, 0.3]]), -0.1, "sigma must be finite and >= 0"),
        (np.array([[0.1, 0.2, 0.3]]), np.array([0.1, 0.1]), "does not broadcast"),
        (np.array([["a", "b", "c"]]), 0.1, "x_hat must hold real numbers, got dtype <U1"),
        (np.array([[1j, 0, 0]]), 0.1, "x_hat must hold real numbers, got dtype complex128"),
        (np.array([[0.1, 0.2, 0.3]]), "0.1", "sigma must hold real numbers"),
        (np.float64(0.3), 0.1, "x_hat must have shape"),
    ],
)
@pytest.mark.parametrize("kind", ["fixed", "float32"])
def test_llr_inputs_are_checked_before_the_kernel_runs(
    kind: str, x_hat: np.ndarray, sigma: object, message: str
) -> None:
    with pytest.raises(InputError, match=message):
        Quantizer(kind).llrs(x_hat, sigma)  # type: ignore[arg-type]


def test_llr_clip_must_be_positive() -> None:
    with pytest.raises(InputError, match="clip must be positive"):
        Quantizer().llrs(np.zeros((1, 3)), 0.1, clip=0.0)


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
