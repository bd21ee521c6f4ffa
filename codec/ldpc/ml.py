"""Joint ML decoding of a key from every syndrome slice of it that arrived (typed wrapper
around :mod:`codec.ldpc._ml_kernels`).

The slices of a :class:`~codec.ldpc.mother.RateCompatibleCode` that arrived are stacked and
solved over GF(2). When they leave no bit free the key is exact. Otherwise the coset (every
key with those syndromes) is enumerated where the estimate makes it small, each candidate
scored by the likelihood of its three values under the estimate, and the best one kept if
its posterior reaches ``p_accept`` (the 6-sigma rule it replaces passed anything on a flat
prior). With free bits and no estimate the key is rejected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from . import _ml_kernels as kernels
from .mother import RateCompatibleCode

EXACT, ML, AMBIGUOUS = kernels.EXACT, kernels.ML, kernels.AMBIGUOUS
NO_ESTIMATE, INCONSISTENT, IMPLAUSIBLE, SKIPPED = (
    kernels.NO_ESTIMATE,
    kernels.INCONSISTENT,
    kernels.IMPLAUSIBLE,
    kernels.SKIPPED,
)


@dataclass(frozen=True)
class MlParams:
    """How far the decoder searches and what it accepts.

    Parameters
    ----------
    cost_max : enumerate free-bit flips whose prior cost (sum of ``|llr|``) is at most this
        (nats: candidates beyond it carry under ``e^-cost_max`` of the prior's weight)
    max_candidates : more candidates than this within ``cost_max``: ambiguous, rejected
    nu : Student-t degrees of freedom of the value likelihood (0: Gaussian); heavy tails
        keep the posterior honest when the estimate's error model is off
    p_accept : least posterior of the best candidate
    z_max : the best candidate may lie at most this many sigmas from the estimate
    bone_sd : spread of a candidate's distance to an anchor around the bone's length (the
        values' unit: quantisation and rounding, a couple of steps)
    """

    cost_max: float = 30.0
    max_candidates: int = 1024
    nu: float = 4.0
    p_accept: float = 0.99
    z_max: float = 12.0
    bone_sd: float = 0.002


@dataclass
class MlResult:
    bits: NDArray[np.uint8]  # (B, k) the decoded keys (the best candidate where rejected)
    status: NDArray[np.int8]  # (B,) EXACT, ML, AMBIGUOUS, NO_ESTIMATE, INCONSISTENT, ...
    posterior: NDArray[np.float64]  # (B,)
    free: NDArray[np.int32]  # (B,) bits the slices left free
    candidates: NDArray[np.int32]  # (B,) candidates scored
    spent_us: float = 0.0  # what the keys tried cost, in the caller's time model

    @property
    def ok(self) -> NDArray[np.bool_]:
        return np.asarray(self.status <= ML)


def decode_ml(
    code: RateCompatibleCode,
    have: NDArray[np.bool_],
    z: NDArray[np.uint8],
    llr: NDArray[np.float64],
    est: NDArray[np.float64],
    sigma: NDArray[np.float64],
    quant: NDArray[np.float64],
    usable: NDArray[np.bool_],
    value_bits: int,
    is_float: bool,
    params: MlParams = MlParams(),
    anchors: NDArray[np.float64] | None = None,
    anchor_len: NDArray[np.float64] | None = None,
    n_anchor: NDArray[np.int64] | None = None,
    budget_us: float = math.inf,
    key_us: float = 0.0,
    candidate_us: float = 0.0,
) -> MlResult:
    """Decode ``B`` keys jointly from the slices that arrived.

    Parameters
    ----------
    code : the mother code
    have : ``(B, n)`` bool, which slices of each key arrived
    z : ``(B, n, m)`` uint8 0/1 syndromes (read where ``have`` is set)
    llr : ``(B, k)`` finite bit LLRs of the estimate (pivot order and the search's costs)
    est, sigma : ``(B, 3)`` the estimate and its expected error, in the values' unit
    quant : ``(B, 3)`` per key ``lo``, ``step`` and ``period`` of its fixed-point quantiser
        (in the values' unit; ``period`` 0 for values that do not wrap; ignored for float32)
    usable : ``(B,)`` bool, whether the key has an estimate at all
    value_bits : bits per value (``k / 3``)
    is_float : the values are float32 patterns, not Gray-coded fixed point
    params : the search and its acceptance
    anchors, anchor_len, n_anchor : ``(B, 2, 3)``, ``(B, 2)``, ``(B,)``: up to two known
        points per key at a known distance from it (a rigid bone to a known joint); each
        candidate's distance to them is scored with spread ``params.bone_sd``
    budget_us, key_us, candidate_us : the keys are tried in order while ``budget_us`` pays
        for a key's worst case, at ``key_us`` a key and ``candidate_us`` a candidate scored
        (``max_candidates + 1`` where bits are free); the rest are SKIPPED. The keys tried
        decode as without a budget, and ``spent_us`` is what they cost
    """
    b = have.shape[0] if np.ndim(have) == 2 else -1
    k, m, n = code.k, code.m, code.n
    shapes = {
        "have": (np.shape(have), (b, n)),
        "z": (np.shape(z), (b, n, m)),
        "llr": (np.shape(llr), (b, k)),
        "est": (np.shape(est), (b, 3)),
        "sigma": (np.shape(sigma), (b, 3)),
        "quant": (np.shape(quant), (b, 3)),
        "usable": (np.shape(usable), (b,)),
    }
    for name, (got, want) in shapes.items():
        if got != want:
            raise InputError(f"{name} must have shape {want}, got {got}")
    if anchors is None or anchor_len is None or n_anchor is None:
        anchors, anchor_len = np.zeros((b, 2, 3)), np.zeros((b, 2))
        n_anchor = np.zeros(b, dtype=np.int64)
    if np.shape(anchors) != (b, 2, 3) or np.shape(anchor_len) != (b, 2):
        raise InputError(f"anchors must be ({b}, 2, 3) and anchor_len ({b}, 2)")
    if np.shape(n_anchor) != (b,) or not ((n_anchor >= 0) & (n_anchor <= 2)).all():
        raise InputError(f"n_anchor must be ({b},) in [0, 2]")
    if not (np.isfinite(anchors).all() and np.isfinite(anchor_len).all()):
        raise InputError("anchors must be finite")
    if 3 * value_bits != k:
        raise InputError(f"3 values of {value_bits} bits are not the code's k = {k}")
    if not (budget_us >= 0 and key_us >= 0 and candidate_us >= 0):
        raise InputError("budget_us, key_us and candidate_us must be >= 0")
    llr_a = np.empty((b, k))  # in the kernels' bit order (see RateCompatibleCode.perm)
    llr_a[:, code.perm] = llr
    est_a = np.ascontiguousarray(est, dtype=np.float64)
    sig_a = np.ascontiguousarray(sigma, dtype=np.float64)
    q = np.ascontiguousarray(quant, dtype=np.float64)
    finite = np.isfinite(llr_a).all() and np.isfinite(est_a[usable]).all()
    if not finite or not (np.isfinite(sig_a[usable]).all() and (sig_a[usable] > 0).all()):
        raise InputError("llr, est and sigma must be finite (sigma > 0) where usable")
    # keys without an estimate get harmless numbers (the kernel rejects them when bits stay
    # free, and never scores them otherwise)
    est_a = np.where(usable[:, None], est_a, 0.0)
    sig_a = np.where(usable[:, None], sig_a, 1.0)
    step = np.where(q[:, 1] > 0, q[:, 1], 1.0)
    period = np.where(q[:, 1] > 0, q[:, 2] / step, 0.0)
    every = np.arange(b, dtype=np.int64)
    return decode_ml_prepared(
        code,
        np.ascontiguousarray(np.asarray(have, dtype=np.bool_).T),
        np.ascontiguousarray(np.packbits(np.asarray(z, dtype=np.uint8), axis=2).transpose(1, 0, 2)),
        every,
        every,
        llr_a,
        est_a,
        sig_a,
        np.ascontiguousarray(q[:, 0]),
        step,
        period,
        np.ascontiguousarray(usable, dtype=np.bool_),
        value_bits,
        is_float,
        params,
        np.ascontiguousarray(anchors, dtype=np.float64),
        np.ascontiguousarray(anchor_len, dtype=np.float64),
        np.ascontiguousarray(n_anchor, dtype=np.int64),
        budget_us,
        key_us,
        candidate_us,
    )


def decode_ml_prepared(
    code: RateCompatibleCode,
    have: NDArray[np.bool_],
    red: NDArray[np.uint8],
    sel: NDArray[np.int64],
    keyq: NDArray[np.int64],
    llr_a: NDArray[np.float64],
    est: NDArray[np.float64],
    sigma: NDArray[np.float64],
    lo: NDArray[np.float64],
    step: NDArray[np.float64],
    period: NDArray[np.float64],
    usable: NDArray[np.bool_],
    value_bits: int,
    is_float: bool,
    params: MlParams,
    anchors: NDArray[np.float64],
    anchor_len: NDArray[np.float64],
    n_anchor: NDArray[np.int64],
    budget_us: float = math.inf,
    key_us: float = 0.0,
    candidate_us: float = 0.0,
) -> MlResult:
    """:func:`decode_ml` of the keys ``sel`` of a batch laid out once (the decoder's hot
    path: every anchor pass of a frame reads the same arrays), on inputs it has checked:
    C-contiguous arrays of the kernel's dtypes; ``have (n, L)`` and ``red (n, L, bytes)``
    the slices as the wire carries them (packed, MSB first); per key of the batch ``llr_a
    (L, k)`` in the kernel's bit order (column ``perm[j]`` is key bit ``j``), ``est`` and
    ``sigma (L, 3)`` (0 and 1 where not ``usable (L,)``) and ``keyq (L,)``, its entry of the
    quantiser tables ``lo``, ``step`` (> 0) and ``period`` (in steps); per key decoded
    (``sel (B,)``) its anchors. ``budget_us``: the keys are tried in ``sel``'s order while
    the budget pays for a key's worst case (``key_us`` a key, ``candidate_us`` a candidate:
    the caller's time model); the rest are SKIPPED."""
    b, k = len(sel), code.k
    bits = np.zeros((b, k), dtype=np.uint8)
    status = np.zeros(b, dtype=np.int8)
    post = np.zeros(b)
    free = np.zeros(b, dtype=np.int32)
    cand = np.zeros(b, dtype=np.int32)
    spent = np.zeros(1)
    kernels._ml_decode_batch(
        code.rows, code.m, code.g_table, code.rank_table, code.null_table, have, red, sel,
        keyq, llr_a, est, sigma, lo, step, period, value_bits, bool(is_float), usable, anchors,
        anchor_len, n_anchor, float(params.bone_sd), code.max_slices, float(params.cost_max),
        int(params.max_candidates), float(params.nu), float(params.p_accept),
        float(params.z_max), float(budget_us), float(key_us), float(candidate_us), bits, status,
        post, free, cand, spent,
    )  # fmt: skip
    bits = np.ascontiguousarray(bits[:, code.perm])
    return MlResult(bits, status, post, free, cand, float(spent[0]))


def decode_exact_ring(
    code: RateCompatibleCode,
    red: NDArray[np.uint8],
    red_have: NDArray[np.bool_],
    known: NDArray[np.bool_],
    need: int,
    slots: NDArray[np.int64],
    key_ids: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.uint8], int]:
    """The exact keys among ``key_ids`` of the ring slots ``slots``: a decoder's ring of
    packed syndromes ``red (R, n, K, bytes)`` with ``red_have (R, n, K)`` and ``known (R,
    K)`` (keys already had, skipped); a key with at least ``need`` slices is tried. Returns
    the slot, key and ``(E, k)`` bits of each key the slices pin down (as :func:`decode_ml`
    decodes it with ``EXACT``), and how many keys were tried. One kernel call."""
    r, n, keys = np.shape(red_have)
    nbytes = -(-code.m // 8)
    if n != code.n or np.shape(red)[:3] != (r, n, keys) or np.shape(red)[3] < nbytes:
        raise InputError(f"red {np.shape(red)} and red_have {np.shape(red_have)} do not fit")
    if np.shape(known) != (r, keys):
        raise InputError(f"known must have shape ({r}, {keys}), got {np.shape(known)}")
    sl = np.ascontiguousarray(slots, dtype=np.int64)
    ids = np.ascontiguousarray(key_ids, dtype=np.int64)
    if ((sl < 0) | (sl >= r)).any() or ((ids < 0) | (ids >= keys)).any():
        raise InputError("slots and key_ids must index the ring")
    cap = len(sl) * len(ids)
    slot_out = np.empty(cap, dtype=np.int64)
    key_out = np.empty(cap, dtype=np.int64)
    bits = np.empty((cap, code.k), dtype=np.uint8)
    tried, got = kernels._exact_decode_ring(
        code.rows, code.m, code.g_table, code.rank_table, code.max_slices, code.perm,
        red, red_have, known, int(need), sl, ids, slot_out, key_out, bits,
    )  # fmt: skip
    return slot_out[:got], key_out[:got], bits[:got], int(tried)


def warm_up(code: RateCompatibleCode, value_bits: int, is_float: bool) -> None:
    """Compile (or load from cache) the kernel, so the first real frame pays nothing."""
    x = np.zeros((2, code.k), dtype=np.uint8)
    z = np.stack([code.syndrome(i, x) for i in range(code.n)], axis=1)
    have = np.zeros((2, code.n), dtype=bool)
    have[:, 0] = True
    llr = np.full((2, code.k), 5.0)
    est = np.zeros((2, 3))
    quant = np.tile([0.0, 1.0, 0.0], (2, 1))
    decode_ml(
        code,
        have,
        z,
        llr,
        est,
        np.ones((2, 3)),
        quant,
        np.ones(2, dtype=bool),
        value_bits,
        is_float,
    )
    # and the on-arrival exact decode (decode_exact_ring)
    r = np.zeros((1, code.n, 1, -(-code.m // 8)), dtype=np.uint8)
    rh = np.ones((1, code.n, 1), dtype=bool)
    one = np.zeros(1, dtype=np.int64)
    decode_exact_ring(code, r, rh, np.zeros((1, 1), dtype=bool), code.n, one, one)


# coset_box walks each value's codes: at most this many bits a value
MAX_BOX_BITS = 16


@dataclass
class BoxCandidates:
    """:func:`coset_box`'s answer, per key of the batch: its best candidates (``x (B, T,
    2)`` packed in the kernel's bit order, ``v (B, T, 3)`` values, ``s (B, T)`` scores, best
    first; ``n (B,)`` of them), the log of the sum over every member scored (``lse``), and
    how many it scored (``cells``: 0 where it did not search)."""

    x: NDArray[np.uint64]
    v: NDArray[np.float64]
    s: NDArray[np.float64]
    n: NDArray[np.int64]
    lse: NDArray[np.float64]
    cells: NDArray[np.int64]

    def bits(
        self, code: RateCompatibleCode, rows: NDArray[np.int64], pick: NDArray[np.int64]
    ) -> NDArray[np.uint8]:
        """The key bits (code order, as MlResult.bits) of candidate ``pick[i]`` of key
        ``rows[i]``."""
        x = self.x[rows, pick]
        j = np.arange(code.k)
        b = (x[:, j >> 6] >> (j & 63).astype(np.uint64)) & np.uint64(1)
        return np.ascontiguousarray(b.astype(np.uint8)[:, code.perm])


def coset_box(
    code: RateCompatibleCode,
    have: NDArray[np.bool_],
    red: NDArray[np.uint8],
    sel: NDArray[np.int64],
    keyq: NDArray[np.int64],
    est: NDArray[np.float64],
    sigma: NDArray[np.float64],
    lo: NDArray[np.float64],
    step: NDArray[np.float64],
    usable: NDArray[np.bool_],
    value_bits: int,
    params: MlParams,
    anchors: NDArray[np.float64],
    anchor_len: NDArray[np.float64],
    n_anchor: NDArray[np.int64],
    half_width: float,
    max_cells: int,
    top: int,
    reach: float = 0.0,
) -> BoxCandidates:
    """The coset members of keys ``sel`` whose values may lie within ``half_width``
    sigmas of their estimates (at most ``max_cells`` a key, else none), scored as
    :func:`decode_ml_prepared` scores candidates; its inputs laid out as there (fixed-point
    values of at most MAX_BOX_BITS bits, no wrap). The ``top`` best of each are kept."""
    if not 1 <= value_bits <= MAX_BOX_BITS:
        raise InputError(f"coset_box takes values of 1 to {MAX_BOX_BITS} bits, got {value_bits}")
    b = len(sel)
    out = BoxCandidates(
        np.zeros((b, top, 2), dtype=np.uint64),
        np.zeros((b, top, 3)),
        np.full((b, top), -np.inf),
        np.zeros(b, dtype=np.int64),
        np.full(b, -np.inf),
        np.zeros(b, dtype=np.int64),
    )
    kernels._coset_box_batch(
        code.rows, code.m, code.g_table, code.rank_table, code.null_table, have, red, sel,
        keyq, est, sigma, lo, step, value_bits, usable, anchors, anchor_len, n_anchor,
        float(params.bone_sd), code.max_slices, float(params.nu), float(half_width),
        float(reach), int(max_cells), out.x, out.v, out.s, out.n, out.lse, out.cells,
    )  # fmt: skip
    return out
