"""LDPC kernels against the oracles of tests/naive.py (also run with NUMBA_DISABLE_JIT=1)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from codec.errors import ConfigError, InputError
from codec.ldpc import LdpcCode, LdpcParams, Status
from codec.ldpc import _kernels as kernels
from codec.ldpc.code import build_parity_check, gf2_rank
from tests import naive

pytestmark = pytest.mark.kernels


def _four_cycles(h: np.ndarray) -> int:
    ov = h.astype(np.int64) @ h.T.astype(np.int64)
    np.fill_diagonal(ov, 0)
    return int((ov >= 2).sum() // 2)


@pytest.mark.parametrize(
    "k, m", [(48, 12), (48, 24), (48, 36), (48, 48), (96, 24), (96, 48), (96, 72), (96, 96)]
)
def test_parity_check_is_regular_deterministic_and_4_cycle_free_where_possible(
    k: int, m: int
) -> None:
    p = LdpcParams(k, m, seed=7)
    h = build_parity_check(p)
    assert np.array_equal(h, build_parity_check(LdpcParams(k, m, seed=7)))
    assert not np.array_equal(h, build_parity_check(LdpcParams(k, m, seed=8)))
    assert (h.sum(axis=0) == 3).all()
    rows = h.sum(axis=1)
    assert rows.max() - rows.min() <= 2
    # a 4-cycle-free graph needs every column's 3 row pairs to be distinct: 3k <= C(m, 2)
    if 3 * k <= m * (m - 1) // 2 // 2:
        assert _four_cycles(h) == 0


def test_params_are_checked() -> None:
    with pytest.raises(ConfigError):
        LdpcParams(48, 60)
    with pytest.raises(ConfigError):
        LdpcParams(48, 8, check_bits=8)


@pytest.mark.parametrize("check_bits", [0, 4])
def test_syndrome_matches_dense_product(check_bits: int) -> None:
    code = LdpcCode(LdpcParams(96, 48, check_bits=check_bits))
    x = np.random.default_rng(0).integers(0, 2, size=(50, 96), dtype=np.uint8)
    np.testing.assert_array_equal(code.syndrome(x), naive.syndrome(code.h, x))
    np.testing.assert_array_equal(code.syndrome(x[0]), naive.syndrome(code.h, x[:1]))
    assert code.syndrome(x[:0]).shape == (0, 48)


@pytest.mark.parametrize("k, m, check_bits", [(12, 6, 0), (12, 8, 2), (10, 10, 0), (16, 4, 1)])
def test_rank_matches_the_row_space_size(k: int, m: int, check_bits: int) -> None:
    for seed in range(1, 6):
        code = LdpcCode(LdpcParams(k, m, seed=seed, check_bits=check_bits))
        sparse = code.h[: code.params.m_sparse]
        assert code.rank == naive.gf2_rank(sparse)
        assert gf2_rank(code.h) == naive.gf2_rank(code.h)


@pytest.mark.parametrize("method", ["min-sum", "offset-min-sum", "sum-product"])
def test_decoder_agrees_with_exhaustive_ml_on_a_tiny_code(method: str) -> None:
    rng = np.random.default_rng(5)
    # OSD-first off: this test is about BP itself
    code = LdpcCode(LdpcParams(12, 6, seed=3), method=method, max_iter=50, osd_first_margin=-1)
    agree = bp_converged = bp_agree = 0
    trials = 120
    for _ in range(trials):
        x = rng.integers(0, 2, 12).astype(np.uint8)
        # a noisy prior: right sign mostly, reliabilities random
        llr = (1 - 2 * x.astype(np.float64)) * rng.uniform(0.2, 4.0, 12)
        flip = rng.random(12) < 0.05
        llr[flip] *= -1
        z = code.syndrome(x)[0]
        res = code.decode(llr[None], z[None])
        if res.ok[0]:
            assert np.array_equal(naive.syndrome(code.h, res.bits)[0], z), "must satisfy H x = z"
        ml = naive.ml_decode(code.h, llr, z)
        same = bool(res.ok[0] and np.array_equal(res.bits[0], ml))
        agree += same
        if res.status[0] == Status.BP:
            bp_converged += 1
            bp_agree += same
    # BP + OSD-0 is not ML, but where BP converges on a tiny code it lands on the ML answer,
    # and over all blocks it mostly does
    assert bp_converged >= trials // 2
    assert bp_agree >= 0.97 * bp_converged, (bp_agree, bp_converged)
    assert agree >= 0.8 * trials, agree


def test_erasure_prior_is_solved_exactly_by_osd() -> None:
    """High bits known, low bits unknown: the situation an interpolated estimate creates."""
    rng = np.random.default_rng(9)
    code = LdpcCode(LdpcParams(96, 48, seed=1), max_iter=20)
    x = rng.integers(0, 2, size=(200, 96), dtype=np.uint8)
    llr = (1 - 2 * x.astype(np.float64)) * 20.0
    erased = np.zeros(96, dtype=bool)
    for axis in range(3):  # the 10 lowest bits of each 32-bit value erased: 30 unknowns
        erased[axis * 32 + 22 : axis * 32 + 32] = True
    llr[:, erased] = 0.0
    res = code.decode(llr, code.syndrome(x))
    exact = np.all(res.bits == x, axis=1)
    assert exact.mean() >= 0.97
    assert np.all(res.ok[exact])


def test_osd_always_satisfies_a_consistent_syndrome() -> None:
    rng = np.random.default_rng(2)
    code = LdpcCode(LdpcParams(48, 24, seed=4), max_iter=1)
    x = rng.integers(0, 2, size=(100, 48), dtype=np.uint8)
    llr = rng.normal(size=(100, 48))  # a useless prior: BP fails, OSD must still solve H x = z
    z = code.syndrome(x)
    res = code.decode(llr, z)
    assert np.all(res.ok)
    np.testing.assert_array_equal(naive.syndrome(code.h, res.bits), z)


def test_check_bits_reject_wrong_decodes() -> None:
    rng = np.random.default_rng(3)
    code = LdpcCode(LdpcParams(48, 20, seed=2, check_bits=8), max_iter=10)
    x = rng.integers(0, 2, size=(400, 48), dtype=np.uint8)
    llr = rng.normal(size=(400, 48))  # hopeless prior: most decodes are wrong
    res = code.decode(llr, code.syndrome(x))
    wrong = ~np.all(res.bits == x, axis=1)
    accepted_wrong = wrong & res.ok
    assert wrong.sum() > 300
    assert (res.status[wrong] == Status.REJECTED).mean() > 0.95
    assert accepted_wrong.sum() <= 0.02 * wrong.sum()


_BITS_48 = np.zeros((2, 48), dtype=np.uint8)
_Z_24 = np.zeros((2, 24), dtype=np.uint8)


@pytest.mark.parametrize(
    "call, message",
    [
        (
            lambda c: c.syndrome(_BITS_48.astype(np.int64)),
            "x_k must be uint8 0/1 bits, got dtype int64",
        ),
        (lambda c: c.syndrome(_BITS_48.astype(bool)), "x_k must be uint8 0/1 bits, got dtype bool"),
        (lambda c: c.syndrome(_BITS_48[:, :47]), r"x_k must have shape \(B, 48\), got \(2, 47\)"),
        (lambda c: c.syndrome(np.zeros((2, 2, 48), np.uint8)), r"x_k must have shape \(B, 48\)"),
        (lambda c: c.syndrome(_BITS_48 + 2), "x_k must hold only 0 and 1, got a 2"),
        (lambda c: c.decode(np.zeros((2, 48)), np.zeros((3, 24), np.uint8)), "2 blocks, z_m has 3"),
        (lambda c: c.decode(np.zeros((2, 47)), _Z_24), r"llr_k must have shape \(B, 48\)"),
        (lambda c: c.decode(np.zeros((2, 2, 48)), _Z_24), r"llr_k must have shape \(B, 48\)"),
        (lambda c: c.decode(np.full((2, 48), np.nan), _Z_24), "llr_k must be finite"),
        (lambda c: c.decode(np.full((2, 48), -np.inf), _Z_24), "llr_k must be finite"),
        (lambda c: c.decode(np.zeros((2, 48), complex), _Z_24), "llr_k must hold real numbers"),
        (lambda c: c.decode(np.zeros((2, 48)), _Z_24.astype(np.int8)), "z_m must be uint8"),
        (lambda c: c.decode(np.zeros((2, 48)), _Z_24 + 2), "z_m must hold only 0 and 1"),
    ],
)
def test_inputs_are_checked_before_the_kernel_runs(
    call: Callable[[LdpcCode], object], message: str
) -> None:
    code = LdpcCode(LdpcParams(48, 24))
    with pytest.raises(InputError, match=message):
        call(code)


def test_any_real_llr_dtype_and_a_single_block_are_accepted() -> None:
    code = LdpcCode(LdpcParams(48, 24))
    x = np.random.default_rng(1).integers(0, 2, 48, dtype=np.uint8)
    llr = (1 - 2 * x.astype(np.int32)) * 5
    priors: list[NDArray[Any]] = [llr, llr.astype(np.float32), llr.astype(np.float64)]
    for prior in priors:
        res = code.decode(prior, code.syndrome(x)[0])
        assert res.ok[0] and np.array_equal(res.bits[0], x)


def test_bad_decoder_settings() -> None:
    with pytest.raises(ConfigError):
        LdpcCode(LdpcParams(48, 24), method="magic")
    with pytest.raises(ConfigError):
        LdpcCode(LdpcParams(48, 24), max_iter=0)


@pytest.mark.parametrize("method", ["min-sum", "offset-min-sum"])
@pytest.mark.parametrize("patience", [0, 3])
@pytest.mark.parametrize("k, m", [(16, 8), (24, 12), (48, 18), (96, 96)])
def test_bp_matches_the_layered_min_sum_oracle(method: str, patience: int, k: int, m: int) -> None:
    """Bits, iteration count and success agree exactly with naive.bp_min_sum, stalls included."""
    rng = np.random.default_rng(k + m + patience)
    code = LdpcCode(
        LdpcParams(k, m, seed=2),
        method=method,
        max_iter=12,
        osd=False,
        patience=patience,
        osd_first_margin=-1,
    )
    n = 6 if k == 96 else 25
    x = rng.integers(0, 2, size=(n, k), dtype=np.uint8)
    llr = (1 - 2 * x.astype(np.float64)) * rng.uniform(0.3, 4.0, (n, k))
    llr[rng.random((n, k)) < 0.08] *= -1  # some wrong signs: BP has work to do
    llr[0] = 0.0  # a prior that says nothing: stalls or runs to the cap
    z = code.syndrome(x)
    res = code.decode(llr, z)
    converged = 0
    for b in range(n):
        bits, its, ok = naive.bp_min_sum(
            code.h, llr[b], z[b], 12, code.method_param, method == "offset-min-sum", patience
        )
        assert res.iterations[b] == its, b
        assert bool(res.status[b] == Status.BP) == ok, b
        np.testing.assert_array_equal(res.bits[b], bits)
        converged += ok
    assert converged < n  # the hopeless block 0 at least fails
    if method == "min-sum":
        assert converged > 0


@pytest.mark.parametrize("k, m", [(16, 8), (20, 12), (24, 10)])
def test_osd_matches_the_elimination_oracle(k: int, m: int) -> None:
    rng = np.random.default_rng(k * m)
    code = LdpcCode(LdpcParams(k, m, seed=3))
    ws_words, ws_idx = kernels._osd_workspace(m, k, code.cols.shape[1])
    for _ in range(40):
        x = rng.integers(0, 2, k, dtype=np.uint8)
        llr = (1 - 2 * x.astype(np.float64)) * rng.choice([0.0, 0.5, 3.0, 30.0], k)
        llr[rng.random(k) < 0.1] *= -1
        z = code.syndrome(x)[0]
        rel, hard = np.abs(llr), (llr < 0).astype(np.uint8)
        want = naive.osd0(code.h, llr, z)
        one_word = np.zeros(k, dtype=np.uint8)
        ok1 = kernels._osd0_w1(
            code._chk_ptr_u,
            code.cols[:, 0].copy(),
            rel,
            hard,
            z,
            one_word,
            ws_words[0, :, 0],
            ws_words[1, :, 0],
            ws_idx[0],
            ws_idx[1],
            ws_idx[3:],
        )
        general = np.zeros(k, dtype=np.uint8)
        ok2 = kernels._osd0(
            code._chk_ptr_u, code._chk_var_u, code.cols, rel, hard, z, general, ws_words, ws_idx
        )
        assert ok1 == ok2 == (want is not None)
        if want is not None:
            np.testing.assert_array_equal(one_word, want)
            np.testing.assert_array_equal(general, want)


def test_stable_order_is_a_stable_argsort() -> None:
    rng = np.random.default_rng(4)
    bounds = np.zeros((2, kernels._ORDER_BUCKETS + 1), dtype=np.int64)
    for _ in range(200):
        k = int(rng.integers(1, 120))
        rel = np.abs(
            rng.choice([0.0, 0.25, 1.0, 30.0, 80.0], k) + rng.normal(0, rng.choice([0, 1, 10]), k)
        )
        rel[rng.random(k) < 0.3] = 0.0
        order = np.empty(k, dtype=np.int64)
        kernels._stable_order(rel, order, bounds)
        np.testing.assert_array_equal(order, np.argsort(rel, kind="stable"))
