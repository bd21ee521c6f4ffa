"""Rate-compatible mother codes and the joint ML kernel against tests/naive.py (also run with
NUMBA_DISABLE_JIT=1)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from codec.errors import ConfigError, InputError
from codec.ldpc.code import gf2_rank
from codec.ldpc.ml import (
    AMBIGUOUS,
    EXACT,
    INCONSISTENT,
    ML,
    NO_ESTIMATE,
    SKIPPED,
    MlParams,
    coset_box,
    decode_exact_ring,
    decode_ml,
)
from codec.ldpc.mother import RateCompatibleCode, irreducible_polynomial, stacks_to_full_rank
from codec.quantize import Quantizer
from codec.stream.syndromes import KEY_US_BASE, US_PER_CANDIDATE, key_us_rc
from tests import naive

pytestmark = pytest.mark.kernels


@pytest.mark.parametrize(
    "k, m, n",
    [(48, 32, 3), (48, 24, 4), (48, 16, 6), (48, 48, 2), (48, 12, 8), (96, 32, 4), (12, 4, 5)],
)
def test_every_set_of_slices_stacks_to_full_rank(k: int, m: int, n: int) -> None:
    code = RateCompatibleCode(k, m, n, seed=3)
    assert code.guaranteed and code.h.shape == (n * m, k)
    for j in range(1, n + 1):
        for sub in itertools.combinations(range(n), j):
            rows = np.concatenate([code.slices[i].h for i in sub])
            assert gf2_rank(rows) == min(j * m, k), (sub, j)
    assert stacks_to_full_rank(code.h, m)
    assert np.array_equal(code.h, RateCompatibleCode(k, m, n, seed=3).h)
    assert not np.array_equal(code.h, RateCompatibleCode(k, m, n, seed=4).h)


def _pmod(a: int, f: int) -> int:
    while a.bit_length() >= f.bit_length():
        a ^= f << (a.bit_length() - f.bit_length())
    return a


@pytest.mark.parametrize(
    ("k", "m", "n", "pins"),
    [
        (48, 32, 3, True),
        (48, 32, 2, True),
        (48, 32, 1, False),
        (48, 16, 2, False),
        (48, 16, 3, True),
    ],
)
def test_slices_pin_a_key_only_when_they_hold_k_rows(k: int, m: int, n: int, pins: bool) -> None:
    """With ``n m < k`` every slice in still leaves bits free: such a code never pins a key
    (the decoder then prices and searches its keys as ML keys, with LLRs)."""
    code = RateCompatibleCode(k, m, n, seed=1)
    assert code.guaranteed and code.pins == pins
    stacked = code.rank_table[(1 << code.slices_for_exact) - 1]  # the most it stacks
    assert (stacked == k) == pins and stacked == min(k, code.slices_for_exact * m)


def test_irreducible_polynomials_have_no_factor() -> None:
    for m in range(1, 15):  # trial division by every polynomial of degree 1 .. m / 2
        f = irreducible_polynomial(m)
        assert f.bit_length() - 1 == m
        assert all(_pmod(f, g) for g in range(2, 1 << (m // 2 + 1)))
    for m in (16, 24, 32, 48, 96):
        f = irreducible_polynomial(m)
        assert f.bit_length() - 1 == m and f & 1 and bin(f).count("1") % 2 == 1


def test_syndrome_is_the_dense_product_and_inputs_are_checked() -> None:
    code = RateCompatibleCode(48, 32, 3, seed=1)
    x = np.random.default_rng(0).integers(0, 2, (20, 48), dtype=np.uint8)
    for _i, sl in enumerate(code.slices):
        np.testing.assert_array_equal(sl.syndrome(x), naive.syndrome(sl.h, x))
    with pytest.raises(InputError):
        code.syndrome(0, x.astype(np.int64))
    with pytest.raises(InputError):
        code.syndrome(0, x[:, :40])
    for bad in ((0, 1, 1), (48, 49, 1), (48, 8, 9), (200, 8, 1)):
        with pytest.raises(ConfigError):
            RateCompatibleCode(*bad)


def _case(
    q: Quantizer, code: RateCompatibleCode, rng: np.random.Generator, sigma_steps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    truth = np.asarray(q.lo + rng.integers(0, 1 << q.bits, 3) * q.step, dtype=np.float64)
    bits = q.to_bits(truth[None])[0]
    z = np.stack([code.syndrome(i, bits[None])[0] for i in range(code.n)])
    est = truth + rng.normal(0, sigma_steps * q.step, 3)
    return bits, z, est, np.full(3, sigma_steps * q.step)


@pytest.mark.parametrize("nu", [0.0, 4.0])
def test_kernel_matches_exhaustive_ml_on_a_small_code(nu: float) -> None:
    q = Quantizer("fixed", 4, 0.0, 15.0)
    code = RateCompatibleCode(12, 3, 4, seed=2)
    rng = np.random.default_rng(5)
    unbounded = MlParams(cost_max=1e9, max_candidates=1 << 13, nu=nu, p_accept=0.9, z_max=1e9)
    seen = set()
    for _trial in range(60):
        _bits, z, est, sigma = _case(q, code, rng, sigma_steps=rng.choice([0.3, 1.0, 3.0]))
        have = rng.random(code.n) < 0.5
        rows = [code.slices[i].h for i in range(code.n) if have[i]]
        h = np.concatenate(rows) if rows else np.zeros((0, 12), np.uint8)
        zs = np.concatenate([z[i] for i in range(code.n) if have[i]]) if rows else np.zeros(0)
        best, post, size = naive.coset_ml(h, zs.astype(np.uint8), est, sigma, q, nu)
        llr = q.llrs(est[None], sigma[None])
        res = decode_ml(
            code,
            have[None],
            z[None],
            llr,
            est[None],
            sigma[None],
            np.array([[q.lo, q.step, 0.0]]),
            np.ones(1, bool),
            4,
            False,
            unbounded,
        )
        assert best is not None
        np.testing.assert_array_equal(res.bits[0], best)
        assert res.posterior[0] == pytest.approx(post, rel=1e-9, abs=1e-12)
        assert res.free[0] == int(np.log2(size))
        assert res.candidates[0] == size
        want = EXACT if size == 1 else (ML if post >= 0.9 else AMBIGUOUS)
        assert res.status[0] == want
        seen.add(want)
    assert seen == {EXACT, ML, AMBIGUOUS}


def test_enough_slices_give_the_exact_key_whatever_the_estimate() -> None:
    q = Quantizer("fixed", 16, -16.384, 16.384)
    code = RateCompatibleCode(48, 32, 3, seed=1)
    rng = np.random.default_rng(1)
    n = 200
    truth = rng.uniform(-3, 3, (n, 3))
    bits = q.to_bits(truth)
    z = np.stack([code.syndrome(i, bits) for i in range(3)], axis=1)
    have = np.zeros((n, 3), bool)
    for b in range(n):
        have[b, rng.choice(3, 2, replace=False)] = True
    est = truth + 5.0  # five metres off: useless
    sigma = np.full((n, 3), 0.01)
    quant = np.tile([q.lo, q.step, 0.0], (n, 1))
    res = decode_ml(
        code, have, z, q.llrs(est, sigma), est, sigma, quant, np.ones(n, bool), 16, False
    )
    assert (res.status == EXACT).all() and (res.free == 0).all()
    np.testing.assert_array_equal(res.bits, bits)
    # and with no estimate at all
    res = decode_ml(
        code, have, z, np.zeros((n, 48)), est, sigma, quant, np.zeros(n, bool), 16, False
    )
    np.testing.assert_array_equal(res.bits, bits)


@pytest.mark.parametrize("k, m, n", [(48, 32, 3), (48, 16, 4), (96, 32, 4)])
def test_ring_exact_decode_is_decode_ml_exact(k: int, m: int, n: int) -> None:
    """decode_exact_ring (the on-arrival decode: packed syndromes read in place from a
    decoder's ring) gives exactly the keys decode_ml calls EXACT, and skips the rest: too
    few slices, contradicting syndromes, keys already known."""
    code = RateCompatibleCode(k, m, n, seed=2)
    rng = np.random.default_rng(k + m + n)
    ring, keys, nbytes = 5, 40, -(-m // 8)
    bits = rng.integers(0, 2, (ring, keys, k), dtype=np.uint8)
    red = np.zeros((ring, n, keys, nbytes + 1), dtype=np.uint8)  # a spare byte, as the wire's
    for s in range(ring):
        for i in range(n):
            red[s, i, :, :nbytes] = np.packbits(code.syndrome(i, bits[s]), axis=1)
    red_have = rng.random((ring, n, keys)) < 0.6
    sent = red.copy()
    red[rng.random(red.shape) < 0.01] ^= 0x10  # a few contradicting syndromes
    known = rng.random((ring, keys)) < 0.2
    need = code.slices_for_exact
    slots = np.array([3, 0, 4], dtype=np.int64)
    ids = rng.permutation(keys)[:30].astype(np.int64)
    sl, ks, got, tried = decode_exact_ring(code, red, red_have, known, need, slots, ids)
    want = {}
    n_tried = 0
    for s in slots:
        for key in ids:
            if known[s, key] or red_have[s, :, key].sum() < need:
                continue
            n_tried += 1
            z = np.unpackbits(red[s, :, key], axis=1)[None, :, :m]
            res = decode_ml(
                code, red_have[s, :, key][None], z, np.zeros((1, k)), np.zeros((1, 3)),
                np.ones((1, 3)), np.array([[0.0, 1.0, 0.0]]), np.zeros(1, bool), k // 3, False,
            )  # fmt: skip
            if res.status[0] == EXACT:
                want[(int(s), int(key))] = res.bits[0]
    assert tried == n_tried and 0 < len(want) <= n_tried
    if need * m > k:  # stacked rows to spare: some flipped syndromes contradict the others
        assert len(want) < n_tried
    assert sorted(zip(sl.tolist(), ks.tolist())) == sorted(want)
    for s, key, row in zip(sl, ks, got):
        np.testing.assert_array_equal(row, want[(int(s), int(key))])
        # the key sent, unless a syndrome it was decoded from was flipped
        used = np.flatnonzero(red_have[s, :, key])[: code.max_slices]
        clean = (red[s, used, key, :nbytes] == sent[s, used, key, :nbytes]).all()
        if clean:
            np.testing.assert_array_equal(row, bits[s, key])
    with pytest.raises(InputError):
        decode_exact_ring(code, red, red_have, known, need, np.array([ring]), ids)
    with pytest.raises(InputError):
        decode_exact_ring(code, red[:, :, :-1], red_have, known, need, slots, ids)


def test_free_bits_without_estimate_are_rejected_and_contradictions_caught() -> None:
    q = Quantizer("fixed", 16, -16.384, 16.384)
    code = RateCompatibleCode(48, 32, 3, seed=1)
    bits = q.to_bits(np.array([[0.1, 0.2, 0.3]]))
    z = np.stack([code.syndrome(i, bits) for i in range(3)], axis=1)
    quant = np.array([[q.lo, q.step, 0.0]])
    one = np.array([[True, False, False]])
    args = (np.zeros((1, 48)), np.zeros((1, 3)), np.ones((1, 3)), quant)
    res = decode_ml(code, one, z, *args, np.zeros(1, bool), 16, False)
    assert res.status[0] == NO_ESTIMATE and res.free[0] == 16
    # one slice's syndrome flipped: with all three stacked (96 rows for 48 bits) no key fits
    bad = z.copy()
    bad[0, 2, 5] ^= 1
    for pair in ((0, 2), (1, 2)):
        have = np.zeros((1, 3), bool)
        have[0, list(pair)] = True
        res = decode_ml(code, have, bad, *args, np.ones(1, bool), 16, False)
        assert res.status[0] == INCONSISTENT


def test_good_estimate_recovers_one_slice_keys_and_wrong_accepts_are_rare() -> None:
    """m = 32 of k = 48: one slice leaves 16 bits free; an estimate within a few mm picks the
    right key, and the posterior threshold keeps wrong accepts rare on a poor one."""
    q = Quantizer("fixed", 16, -16.384, 16.384)
    code = RateCompatibleCode(48, 32, 3, seed=1)
    rng = np.random.default_rng(2)
    for sigma_m, want_ok in ((0.002, 0.99), (0.05, 0.5)):
        n = 400
        truth = q.round_trip(rng.uniform(-2, 2, (n, 3)))
        bits = q.to_bits(truth)
        z = np.stack([code.syndrome(i, bits) for i in range(3)], axis=1)
        est = truth + rng.normal(0, sigma_m, (n, 3))
        sigma = np.full((n, 3), sigma_m)
        have = np.zeros((n, 3), bool)
        have[:, 1] = True
        quant = np.tile([q.lo, q.step, 0.0], (n, 1))
        res = decode_ml(
            code, have, z, q.llrs(est, sigma), est, sigma, quant, np.ones(n, bool), 16, False
        )
        ok = res.ok
        right = (res.bits == bits).all(axis=1)
        assert ok.mean() >= want_ok
        assert (ok & ~right).sum() <= 0.005 * max(ok.sum(), 1) + 1


def test_a_budget_tries_keys_in_order_while_it_pays_for_their_worst_case() -> None:
    """The decoder's per-frame budget inside the kernel: each key costs key_us plus
    candidate_us a candidate scored, and a key is tried only while the budget still pays
    for its worst case (max_candidates + 1 candidates), so the spend never passes the budget
    and every key tried decodes exactly as without one."""
    q = Quantizer("fixed", 16, -16.384, 16.384)
    code = RateCompatibleCode(48, 32, 3, seed=1)
    rng = np.random.default_rng(4)
    n = 40
    truth = q.round_trip(rng.uniform(-2, 2, (n, 3)))
    bits = q.to_bits(truth)
    z = np.stack([code.syndrome(i, bits) for i in range(3)], axis=1)
    sigma = np.full((n, 3), 0.004)
    est = truth + rng.normal(0, 0.004, (n, 3))
    have = np.zeros((n, 3), bool)
    have[:, 1] = True  # one slice each: 16 bits free, an ML search
    have[:5] = True  # ... but the first five are pinned (exact)
    quant = np.tile([q.lo, q.step, 0.0], (n, 1))
    params = MlParams(max_candidates=64, p_accept=0.9)
    args = (code, have, z, q.llrs(est, sigma), est, sigma, quant, np.ones(n, bool), 16, False)
    free = decode_ml(*args, params)
    assert (free.status[:5] == EXACT).all() and (free.status[5:] == ML).all()
    assert 1 < free.candidates[5:].max() <= 64 and free.spent_us == 0.0
    # the decoder's time model: its worst case for a key is what the kernel may spend
    key_us, cand_us = KEY_US_BASE, US_PER_CANDIDATE
    worst = key_us_rc(64)
    # what each key costs when tried: an exact one scores no candidate
    cost = key_us + cand_us * np.where(free.status == EXACT, 0, free.candidates)
    for n_worst in (0, 3, 12, 40):
        budget = 5 * key_us + n_worst * worst
        res = decode_ml(*args, params, budget_us=budget, key_us=key_us, candidate_us=cand_us)
        tried = res.status != SKIPPED
        # a prefix: once a search is skipped every later one is (the same worst case)
        assert not (np.diff(tried.astype(int)) > 0).any()
        assert tried[: 5 + n_worst].all()  # at least what the worst cases allow
        assert res.spent_us == pytest.approx(cost[tried].sum()) and res.spent_us <= budget
        # the next key was skipped because its worst case did not fit
        nxt = int(tried.sum())
        if nxt < n:
            assert res.spent_us + worst > budget
        np.testing.assert_array_equal(res.bits[tried], free.bits[tried])
        np.testing.assert_array_equal(res.status[tried], free.status[tried])
        assert not res.ok[~tried].any()
    # searches that all run to their worst case: exactly what the budget pays for
    flat = MlParams(max_candidates=8, p_accept=0.9)
    wide = np.full((n, 3), 0.5)
    wargs = (code, have, z, q.llrs(est, wide), est, wide, quant, np.ones(n, bool), 16, False)
    assert (decode_ml(*wargs, flat).candidates[5:] == 9).all()  # every search overflows
    res = decode_ml(
        *wargs, flat, budget_us=5 * key_us + 7 * key_us_rc(8), key_us=key_us,
        candidate_us=cand_us,
    )  # fmt: skip
    assert (res.status != SKIPPED).sum() == 12
    with pytest.raises(InputError, match="budget_us"):
        decode_ml(*args, params, budget_us=-1.0)


def test_wrapped_angles_decode_across_the_turn() -> None:
    """A rotation value at 179.9 degrees estimated at -179.9: the wrapped error is 0.2."""
    q = Quantizer("fixed", 16, -180.0, 180.0)
    code = RateCompatibleCode(48, 32, 3, seed=1)
    truth = q.round_trip(np.array([[179.9, 10.0, -45.0]]))
    bits = q.to_bits(truth)
    z = np.stack([code.syndrome(i, bits) for i in range(3)], axis=1)
    est = np.array([[-179.9, 10.05, -45.02]])
    sigma = np.full((1, 3), 0.1)
    quant = np.array([[q.lo, q.step, 360.0]])
    have = np.array([[True, False, False]])
    llr = np.zeros((1, 48))  # no reliable bits at all: the search is over the whole coset
    res = decode_ml(
        code,
        have,
        z,
        llr,
        est,
        sigma,
        quant,
        np.ones(1, bool),
        16,
        False,
        MlParams(cost_max=1.0, max_candidates=1 << 17),
    )
    assert res.status[0] == ML
    np.testing.assert_array_equal(res.bits, bits)


def test_float32_keys_decode() -> None:
    q = Quantizer("float32")
    code = RateCompatibleCode(96, 64, 2, seed=1)
    rng = np.random.default_rng(3)
    n = 100
    truth = rng.uniform(-2, 2, (n, 3)).astype(np.float32).astype(np.float64)
    bits = q.to_bits(truth)
    z = np.stack([code.syndrome(i, bits) for i in range(2)], axis=1)
    est = truth + rng.normal(0, 1e-4, (n, 3))
    sigma = np.full((n, 3), 1e-4)
    have = np.zeros((n, 2), bool)
    have[:, 0] = True
    quant = np.zeros((n, 3))
    res = decode_ml(
        code, have, z, q.llrs(est, sigma), est, sigma, quant, np.ones(n, bool), 32, True
    )
    assert res.ok.mean() > 0.95
    assert ((res.bits == bits).all(axis=1) | ~res.ok).all()
    both = np.ones((n, 2), bool)
    res = decode_ml(
        code, both, z, q.llrs(est, sigma), est, sigma, quant, np.zeros(n, bool), 32, True
    )
    assert (res.status == EXACT).all()
    np.testing.assert_array_equal(res.bits, bits)


def test_inputs_are_checked() -> None:
    code = RateCompatibleCode(48, 32, 3, seed=1)
    ok = dict(
        have=np.ones((2, 3), bool),
        z=np.zeros((2, 3, 32), np.uint8),
        llr=np.zeros((2, 48)),
        est=np.zeros((2, 3)),
        sigma=np.ones((2, 3)),
        quant=np.tile([0.0, 1.0, 0.0], (2, 1)),
        usable=np.ones(2, bool),
    )
    for name, bad in (
        ("z", np.zeros((2, 3, 31), np.uint8)),
        ("llr", np.zeros((2, 47))),
        ("sigma", np.zeros((2, 3))),
        ("est", np.full((2, 3), np.nan)),
    ):
        with pytest.raises(InputError):
            decode_ml(code, **{**ok, name: bad}, value_bits=16, is_float=False)  # type: ignore[arg-type]
    with pytest.raises(InputError):
        decode_ml(code, **ok, value_bits=15, is_float=False)  # type: ignore[arg-type]


@pytest.mark.parametrize("k, m, n", [(48, 32, 3), (96, 32, 4), (48, 12, 8), (48, 20, 3)])
def test_packed_syndromes_are_every_slice_packed(k: int, m: int, n: int) -> None:
    """The encoder's one-call syndromes (every slice, packed as the wire carries them) are
    the dense products of each slice (tests/naive.py), packed MSB first."""
    code = RateCompatibleCode(k, m, n, seed=3)
    x = np.random.default_rng(k + m).integers(0, 2, (40, k), dtype=np.uint8)
    want = np.stack(
        [np.packbits(naive.syndrome(code.slices[i].h, x), axis=1) for i in range(n)], axis=1
    )
    np.testing.assert_array_equal(code.packed_syndromes(x), want)
    with pytest.raises(InputError):
        code.packed_syndromes(x * 2)
    with pytest.raises(InputError):
        code.packed_syndromes(x[:, :-1])


@pytest.mark.kernels
def test_coset_box_scores_every_coset_member_in_its_box() -> None:
    """coset_box on a small code (three 5-bit values, one or two 5-bit slices): every key
    with the slices' syndromes whose three values lie within the box about the estimate is
    among the candidates it scored, with the score the exhaustive search gives it (the
    Student-t log-likelihood), best first; none it keeps lies outside the coset."""
    q = Quantizer("fixed", 5, 0.0, 31.0)
    code = RateCompatibleCode(15, 5, 3, seed=4)
    rng = np.random.default_rng(8)
    every_x = ((np.arange(1 << 15)[:, None] >> np.arange(14, -1, -1)) & 1).astype(np.uint8)
    every_v = q.from_bits(every_x)
    params = MlParams(nu=4.0)
    checked = 0
    for _trial in range(40):
        _bits, z, est, sigma = _case(q, code, rng, sigma_steps=float(rng.choice([1.0, 2.0])))
        have = np.zeros(code.n, bool)
        have[rng.choice(code.n, int(rng.integers(1, 3)), replace=False)] = True
        h = np.concatenate([code.slices[i].h for i in range(code.n) if have[i]])
        zs = np.concatenate([z[i] for i in range(code.n) if have[i]]).astype(np.uint8)
        coset = np.all(naive.syndrome(h, every_x) == zs, axis=1)
        half = 2.0
        inside = coset & np.all(np.abs(every_v - est) <= half * sigma, axis=1)
        top = 1 << 10
        box = coset_box(
            code, np.ascontiguousarray(have[:, None]),
            np.ascontiguousarray(np.packbits(z[:, None, :], axis=2)),
            np.zeros(1, np.int64), np.zeros(1, np.int64), est[None], sigma[None],
            np.array([q.lo]), np.array([q.step]), np.ones(1, bool), 5, params,
            np.zeros((1, 2, 3)), np.zeros((1, 2)), np.zeros(1, np.int64), half, top, top,
        )  # fmt: skip
        n = int(box.n[0])
        assert box.cells[0] >= n > 0 and np.all(np.diff(box.s[0, :n]) <= 0)
        got = box.bits(code, np.zeros(n, np.int64), np.arange(n))
        idx = got.astype(np.int64) @ (1 << np.arange(14, -1, -1))
        assert coset[idx].all()
        d = (every_v[idx] - est) / sigma
        want = (-0.5 * 5.0 * np.log1p(d**2 / 4.0)).sum(axis=1)
        np.testing.assert_allclose(box.s[0, :n], want, rtol=1e-12, atol=1e-12)
        assert set(np.flatnonzero(inside)) <= set(idx.tolist())
        checked += int(inside.sum())
    assert checked > 40
