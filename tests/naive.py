"""Slow, obviously correct versions of the codec's numba kernels: the tests' oracles.

Only the tests import this module (stumpy's ``tests/naive.py`` pattern). Each function says
which kernel it stands for; none is tuned for speed, and each is written the plainest way
numpy allows, so that a kernel that agrees with it is right.

Oracle -> kernel (and the wrapper that calls it):

* :func:`syndrome` -> ``codec.ldpc._kernels._syndrome`` (``LdpcCode.syndrome``)
* :func:`ml_decode` -> ``codec.ldpc._kernels._decode_batch`` (``LdpcCode.decode``)
* :func:`gf2_rank` -> ``codec.ldpc.code.gf2_rank`` (``LdpcCode.rank``)
* :func:`bp_min_sum` -> ``codec.ldpc._kernels._bp_block`` (``LdpcCode.decode`` with OSD off)
* :func:`osd0` -> ``codec.ldpc._kernels._osd0`` and ``_osd0_w1`` (``LdpcCode.decode``'s OSD)
* :func:`coset_ml` -> ``codec.ldpc._ml_kernels._ml_decode_batch`` (``codec.ldpc.ml.decode_ml``)
* :func:`gray_llrs`, :func:`float32_llrs` -> ``codec._quantize_kernels`` (``Quantizer.llrs``)
* :func:`find_neighbours` then :func:`interpolate` -> ``codec._curve_kernels._interp``
  (``codec.curves.estimate_lost``); the same on a ring: :func:`ring_window` ->
  ``codec._curve_kernels._interp_ring`` (``codec.curves.RingCurves``)
* :func:`pack_values`, :func:`unpack_values` -> ``codec._quantize_kernels`` (``codec.stream.
  encoder``); :func:`finish_frame` -> ``codec.stream._frame_kernels._finish_frame``;
  :func:`bone_anchors`, :func:`broken_bones` -> ``_bone_anchors``, ``_broken_bones`` there
  (``codec.stream.syndromes``); :func:`joint_bones` -> ``codec.stream._joint_kernels.
  _joint_tree`` (``SyndromeDecoder._decode_joint``)
* :func:`forward_kinematics` -> ``codec._ik_kernels._fk`` (``codec.skeleton``)
* :func:`rotation_between` -> ``codec._ik_kernels._swing``; :func:`kabsch` -> the Procrustes
  step of ``codec._ik_kernels._ik``; :func:`inverse_kinematics` -> ``_ik`` itself
  (``codec.skeleton.inverse_kinematics``)
"""

from __future__ import annotations

from dataclasses import dataclass
from math import erf, sqrt

import numpy as np
from numpy.typing import NDArray

from codec._curve_kernels import (
    HOLD_REACH,
    HOLD_REACH_TURN,
    HOLD_SPEED,
    HOLD_SPEED_UNKNOWN,
    HOLD_TAU,
    HOLD_TURN,
    HOLD_TURN_UNKNOWN,
)
from codec.curves import _TINY, SIGMA_A, SIGMA_B, SIGMA_C, SIGMA_D, SIGMA_E, SIGMA_SCALE
from codec.quantize import LLR_CLIP, Quantizer
from codec.skeleton import IkPlan

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BitArray = NDArray[np.uint8]


# --- LDPC ----------------------------------------------------------------------------------
def syndrome(h: BitArray, x_k: BitArray) -> BitArray:
    """``z = H x mod 2`` by a dense integer product; ``x_k (B, k)`` -> ``(B, m)``."""
    return np.asarray((x_k.astype(np.int64) @ h.T.astype(np.int64)) % 2, dtype=np.uint8)


def ml_decode(h: BitArray, llr: FloatArray, z: BitArray) -> BitArray:
    """Exhaustive maximum-likelihood decoding of one block of a tiny code.

    Over every ``x`` in ``{0, 1}^k`` with ``H x = z``, the one maximising
    ``sum_i log P(x_i) = sum_i (1 - 2 x_i) llr_i / 2 + const``.
    """
    k = h.shape[1]
    if k > 20:
        raise ValueError(f"exhaustive decoding of k = {k} bits would take too long")
    every_x = (np.arange(1 << k)[:, None] >> np.arange(k)) & 1  # (2^k, k)
    fits = np.all(syndrome(h, every_x.astype(np.uint8)) == z, axis=1)
    if not fits.any():
        raise ValueError("no x satisfies H x = z")
    score = 0.5 * ((1 - 2 * every_x) * llr).sum(axis=1)
    score[~fits] = -np.inf
    return np.asarray(every_x[int(np.argmax(score))], dtype=np.uint8)


def gf2_rank(h: BitArray) -> int:
    """Rank over GF(2) of a matrix with a few rows: ``log2`` of the size of its row space."""
    m = h.shape[0]
    if m > 16:
        raise ValueError(f"enumerating the row space of {m} rows would take too long")
    combos = (np.arange(1 << m)[:, None] >> np.arange(m)) & 1  # every subset of rows
    space = {row.tobytes() for row in (combos @ h.astype(np.int64)) % 2}
    return len(space).bit_length() - 1


def coset_ml(
    h: BitArray,
    z: BitArray,
    est: FloatArray,
    sigma: FloatArray,
    q: Quantizer,
    nu: float,
    period: float = 0.0,
) -> tuple[BitArray | None, float, int]:
    """Exhaustive ML decoding of one key of ``k <= 20`` bits (three values of ``q``) from
    stacked syndrome rows ``h x = z``: the best key, its posterior and the coset's size.

    Every ``x`` in ``{0, 1}^k`` that has the syndromes is decoded to its three values and
    scored by ``sum log p((v - est) / sigma)``, ``p`` Gaussian (``nu = 0``) or Student-t with
    ``nu`` degrees of freedom; ``period`` wraps the error (angles). Stands for
    ``codec.ldpc._ml_kernels._ml_decode_batch`` (``codec.ldpc.ml.decode_ml``) with its
    search unbounded. ``(None, 0, 0)`` when no key has the syndromes.
    """
    k = h.shape[1]
    if k > 20:
        raise ValueError(f"exhaustive decoding of k = {k} bits would take too long")
    every_x = ((np.arange(1 << k)[:, None] >> np.arange(k - 1, -1, -1)) & 1).astype(np.uint8)
    fits = np.all(syndrome(h, every_x) == z, axis=1) if len(h) else np.ones(1 << k, bool)
    xs = every_x[fits]
    if not len(xs):
        return None, 0.0, 0
    vals = q.from_bits(xs)  # (N, 3)
    err = vals - est
    if period:
        err = err - period * np.floor(err / period + 0.5)
    d = err / sigma
    logp = -0.5 * d**2 if nu <= 0 else -0.5 * (nu + 1) * np.log1p(d**2 / nu)
    score = logp.sum(axis=1)
    best = int(np.argmax(score))
    post = float(1.0 / np.exp(score - score[best]).sum())
    return xs[best], post, len(xs)


def bp_min_sum(
    h: BitArray,
    llr: FloatArray,
    z: BitArray,
    max_iter: int,
    param: float = 0.75,
    offset: bool = False,
    patience: int = 0,
) -> tuple[BitArray, int, bool]:
    """Layered min-sum with the syndrome in the check signs, one block, written from the rule.

    Checks in row order; each check ``c`` sends every variable ``v`` the product of the signs
    of the other variables' messages (negated when ``z[c] = 1``; a message of exactly 0
    counts as positive) times their smallest magnitude, scaled by ``param`` (or less the
    offset ``param``, floored at 0); the posterior of ``v`` becomes its incoming message plus
    that. The block stops after the first check update whose hard decision satisfies ``z``
    (the prior's is tested first: 0 iterations), or after ``patience`` iterations without
    fewer unsatisfied checks. Returns ``(bits, iterations, ok)``.
    """
    m = h.shape[0]
    post = np.array(llr, dtype=np.float64)
    c2v = np.zeros(h.shape)

    def unsatisfied() -> int:
        return int(np.sum(syndrome(h, (post < 0).astype(np.uint8)[None])[0] != z))

    best = unsatisfied()
    since = 0
    it = 0
    while best and it < max_iter:
        it += 1
        for c in range(m):
            vs = np.nonzero(h[c])[0]
            q = post[vs] - c2v[c, vs]
            for i, v in enumerate(vs):
                others = np.delete(q, i)
                smallest = float(np.min(np.abs(others))) if others.size else 1e300
                mag = max(0.0, smallest - param) if offset else smallest * param
                negative = (int(z[c]) + int(np.sum(others < 0))) % 2 == 1
                c2v[c, v] = -mag if negative else mag
                post[v] = q[i] + c2v[c, v]
            if unsatisfied() == 0:
                return (post < 0).astype(np.uint8), it, True
        n_bad = unsatisfied()
        if n_bad < best:
            best, since = n_bad, 0
        else:
            since += 1
            if patience and since >= patience:
                break
    return (post < 0).astype(np.uint8), it, best == 0


def osd0(h: BitArray, llr: FloatArray, z: BitArray) -> BitArray | None:
    """Ordered-statistics decoding of order 0 by plain Gaussian elimination.

    The columns in order of increasing ``|llr|`` (stable: ties by column index); the first
    ones that are linearly independent over GF(2) are the pivots. Every other bit keeps its
    hard decision and the pivot bits are solved so that ``H x = z``. None when no solution.
    """
    m, k = h.shape
    hard = (np.asarray(llr) < 0).astype(np.uint8)
    order = np.argsort(np.abs(llr), kind="stable")
    pivots: list[int] = []
    for j in order:
        trial = pivots + [int(j)]
        if _rank(h[:, trial]) == len(trial):
            pivots = trial
        if len(pivots) == m:
            break
    rest = np.setdiff1d(np.arange(k), pivots)
    target = (z.astype(np.int64) + h[:, rest].astype(np.int64) @ hard[rest]) % 2
    sub = h[:, pivots]
    for xp in (np.arange(1 << len(pivots))[:, None] >> np.arange(len(pivots))) & 1:
        if np.array_equal(sub.astype(np.int64) @ xp % 2, target):
            x = hard.copy()
            x[pivots] = xp
            return x
    return None


def _rank(a: BitArray) -> int:
    """GF(2) rank by elimination on a copy."""
    a = np.array(a, dtype=np.uint8) % 2
    rank = 0
    for col in range(a.shape[1]):
        rows = np.nonzero(a[rank:, col])[0]
        if rows.size == 0:
            continue
        r = rank + int(rows[0])
        a[[rank, r]] = a[[r, rank]]
        for i in range(a.shape[0]):
            if i != rank and a[i, col]:
                a[i] ^= a[rank]
        rank += 1
        if rank == a.shape[0]:
            break
    return rank


# --- quantiser LLRs ------------------------------------------------------------------------
def _phi(x: float) -> float:
    return 0.5 * (1 + erf(x / sqrt(2)))


def gray_llrs(q: Quantizer, x_hat: float, sigma: float, clip: float = LLR_CLIP) -> FloatArray:
    """Per-bit LLRs ``(bits,)`` of a fixed-point value believed ``N(x_hat, sigma^2)``.

    Sums the Gaussian mass of every one of the ``2^bits`` code values (each owns the interval
    of half a step either side of its level; the two end values own the tails) into the bits
    of its Gray code.
    """
    n = 1 << q.bits
    levels = np.asarray(q.lo + np.arange(n) * q.step, dtype=np.float64)
    lo = np.concatenate([[-np.inf], levels[:-1] + q.step / 2])
    hi = np.concatenate([levels[1:] - q.step / 2, [np.inf]])
    mass = np.array([_phi((b - x_hat) / sigma) - _phi((a - x_hat) / sigma) for a, b in zip(lo, hi)])
    codes = q.to_codes(levels)
    out = []
    for j in range(q.bits - 1, -1, -1):
        one = ((codes >> j) & 1).astype(bool)
        p1, p0 = mass[one].sum(), mass[~one].sum()
        out.append(np.clip(np.log(max(p0, 1e-300) / max(p1, 1e-300)), -clip, clip))
    return np.array(out)


def float32_llrs(
    x_hat: float, sigma: float, clip: float = LLR_CLIP, n: int = 400_001
) -> FloatArray:
    """Per-bit LLRs ``(32,)`` of the float32 pattern of ``x ~ N(x_hat, sigma^2)``.

    A fine Riemann sum over ``x_hat +- 9 sigma``: each sample's weight goes to the bits of
    its float32 pattern. Its resolution limits LLRs beyond about 25.
    """
    xs = np.linspace(x_hat - 9 * sigma, x_hat + 9 * sigma, n)
    w = np.exp(-0.5 * ((xs - x_hat) / sigma) ** 2)
    bits = (xs.astype(np.float32).view(np.uint32)[:, None] >> np.arange(31, -1, -1)) & 1
    p1 = (w[:, None] * bits).sum(0)
    p0 = w.sum() - p1
    return np.asarray(np.clip(np.log(np.maximum(p0, 1e-300) / np.maximum(p1, 1e-300)), -clip, clip))


# --- lost-key interpolation (codec.curves) -------------------------------------------------
@dataclass
class Neighbours:
    """Frame offsets (relative to ``t``; 0 where absent) and values of the keys around ``t``.

    ``p2, p1`` are before ``t`` (negative offsets), ``n1, n2`` after; ``has_*`` flag presence.
    Values are ``(N, 3)``.
    """

    p2: IntArray
    p1: IntArray
    n1: IntArray
    n2: IntArray
    has_p2: NDArray[np.bool_]
    has_p1: NDArray[np.bool_]
    has_n1: NDArray[np.bool_]
    has_n2: NDArray[np.bool_]
    v_p2: FloatArray
    v_p1: FloatArray
    v_n1: FloatArray
    v_n2: FloatArray


def find_neighbours(
    have: NDArray[np.bool_], values: FloatArray, center: int, cols: IntArray
) -> Neighbours:
    """Nearest two known keys on each side of row ``center`` for the columns ``cols``.

    ``have (W, K)`` marks known keys in a window of frames, ``values (W, K, 3)``.
    """
    h = have[:, cols]
    before = h[:center][::-1]
    after = h[center + 1 :]
    cb = np.cumsum(before, axis=0, dtype=np.int64)
    ca = np.cumsum(after, axis=0, dtype=np.int64)
    n = len(cols)

    def pick(c: NDArray[np.integer], k: int) -> tuple[IntArray, NDArray[np.bool_]]:
        if c.shape[0] == 0:
            return np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool)
        ok = c[-1] >= k
        return np.argmax(c >= k, axis=0).astype(np.int64), ok

    i_p1, has_p1 = pick(cb, 1)
    i_p2, has_p2 = pick(cb, 2)
    i_n1, has_n1 = pick(ca, 1)
    i_n2, has_n2 = pick(ca, 2)
    p1, p2 = -(i_p1 + 1), -(i_p2 + 1)
    n1, n2 = i_n1 + 1, i_n2 + 1

    def val(off: IntArray, ok: NDArray[np.bool_]) -> FloatArray:
        rows = np.clip(center + off, 0, have.shape[0] - 1)
        v = values[rows, cols]
        return np.where(ok[:, None], v, np.nan)

    return Neighbours(
        p2,
        p1,
        n1,
        n2,
        has_p2,
        has_p1,
        has_n1,
        has_n2,
        val(p2, has_p2),
        val(p1, has_p1),
        val(n1, has_n1),
        val(n2, has_n2),
    )


def _unwrap_to(ref: FloatArray, v: FloatArray, period: float) -> FloatArray:
    return v - period * np.round((v - ref) / period)


def interpolate(
    nb: Neighbours, wrap: NDArray[np.bool_], floor: FloatArray | float, tu: float = 1.0
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Estimates ``(N, 3)``, their sigma ``(N, 3)``, and a mask of keys known on one side
    only (held). ``tu``: reference frames (1/30 s) in a frame, the unit of the model's gaps,
    distances and speeds.

    ``wrap (N,)`` marks angle keys (degrees): neighbours are unwrapped to the nearest turn
    before the curve is built. Keys with no neighbour on either side get NaN (the caller
    holds its last output).
    """
    per = 360.0
    w = wrap[:, None]
    p0 = nb.v_p1
    # (only unwrap against a key that exists: a one-sided key keeps its own value)
    p3 = np.where(w & nb.has_p1[:, None], _unwrap_to(p0, nb.v_n1, per), nb.v_n1)
    pm = np.where(w, _unwrap_to(p0, nb.v_p2, per), nb.v_p2)
    pn = np.where(w, _unwrap_to(p3, nb.v_n2, per), nb.v_n2)
    both = nb.has_p1 & nb.has_n1
    h = (nb.n1 - nb.p1).astype(np.float64)
    h_safe = np.where(both, h, 1.0)[:, None]
    chord = (p3 - p0) / h_safe
    m0 = np.where(nb.has_p2[:, None], (p3 - pm) / np.maximum(nb.n1 - nb.p2, 1)[:, None], chord)
    m1 = np.where(nb.has_n2[:, None], (pn - p0) / np.maximum(nb.n2 - nb.p1, 1)[:, None], chord)
    u = (-nb.p1 / np.where(both, h, 1.0))[:, None]  # t is at offset 0
    b1 = p0 + m0 * h_safe / 3
    b2 = p3 - m1 * h_safe / 3
    est = ((1 - u) ** 3) * p0 + 3 * (1 - u) ** 2 * u * b1 + 3 * (1 - u) * u**2 * b2 + u**3 * p3
    bend = np.abs(m1 - m0) * ((-nb.p1) * nb.n1 / np.where(both, h, 1.0))[:, None]
    near = np.minimum(-nb.p1, nb.n1).astype(np.float64)[:, None]
    speed = (np.linalg.norm(p3 - p0, axis=1) / np.where(both, h, 1.0))[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        model = (
            SIGMA_SCALE
            * np.exp(SIGMA_C)
            * np.maximum(bend + 0.5 * floor, _TINY) ** SIGMA_A
            * (np.where(both, h, 1.0)[:, None] * tu) ** SIGMA_B
            * (near * tu) ** SIGMA_D
            * np.maximum(speed / tu, _TINY) ** SIGMA_E
        )
    sigma = floor + model
    # one-sided: from the nearest key; the error grows with distance times the speed there
    # (of the two nearest keys on that side, else HOLD_SPEED_UNKNOWN) plus HOLD_SPEED (the
    # HOLD_TURN pair for angle keys)
    only_p = nb.has_p1 & ~nb.has_n1
    only_n = nb.has_n1 & ~nb.has_p1
    unknown = np.where(w, HOLD_TURN_UNKNOWN, HOLD_SPEED_UNKNOWN)
    extra = np.where(w, HOLD_TURN, HOLD_SPEED)
    pn_n = np.where(w, _unwrap_to(p3, nb.v_n2, per), nb.v_n2)
    with np.errstate(
        invalid="ignore"
    ):  # (signed, away from the side's next key; a reference frame)
        vel_p = (p0 - pm) / np.maximum(nb.p1 - nb.p2, 1)[:, None] / tu
        vel_n = (p3 - pn_n) / np.maximum(nb.n2 - nb.n1, 1)[:, None] / tu
    speed_p = np.nan_to_num(np.where(nb.has_p2[:, None], np.abs(vel_p), unknown))
    speed_n = np.nan_to_num(np.where(nb.has_n2[:, None], np.abs(vel_n), unknown))

    # ... and is carried on at that velocity, damped over HOLD_TAU reference frames, at most
    # HOLD_REACH (HOLD_REACH_TURN) from the key
    def go(vel: FloatArray, has: NDArray[np.bool_], d: FloatArray) -> FloatArray:
        step = vel * (HOLD_TAU * (1 - np.exp(-d / HOLD_TAU)))[:, None]
        step = np.where(has[:, None] & np.isfinite(vel), step, 0.0)
        reach = np.where(w, HOLD_REACH_TURN, HOLD_REACH)
        return np.clip(step, -reach, reach)

    # (reference frames)
    d_p: FloatArray = np.asarray(-nb.p1 * tu, dtype=np.float64)
    d_n: FloatArray = np.asarray(nb.n1 * tu, dtype=np.float64)
    est = np.where(only_p[:, None], p0 + go(vel_p, nb.has_p2, d_p), est)
    est = np.where(only_n[:, None], p3 + go(vel_n, nb.has_n2, d_n), est)
    sigma = np.where(only_p[:, None], floor + (speed_p + extra) * d_p[:, None], sigma)
    sigma = np.where(only_n[:, None], floor + (speed_n + extra) * d_n[:, None], sigma)
    est = np.where(w, ((est + 180.0) % 360.0) - 180.0, est)
    held = only_p | only_n
    return est, np.nan_to_num(sigma, nan=1.0), held


# --- kinematics ----------------------------------------------------------------------------
def forward_kinematics(
    rotations: FloatArray, translations: FloatArray, parents: tuple[int, ...]
) -> tuple[FloatArray, FloatArray]:
    """Global positions ``(F, J, 3)`` and rotations ``(F, J, 3, 3)``, joint by joint:
    ``G_j = G_p R_j`` and ``x_j = x_p + G_p t_j``."""
    pos = np.empty(translations.shape)
    glob = np.empty(rotations.shape)
    for j, p in enumerate(parents):
        if p < 0:
            pos[:, j] = translations[:, j]
            glob[:, j] = rotations[:, j]
        else:
            pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", glob[:, p], translations[:, j])
            glob[:, j] = glob[:, p] @ rotations[:, j]
    return pos, glob


def rotation_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotation taking direction ``a`` onto direction ``b`` (both ``(..., 3)``):
    Rodrigues' formula, a half turn where they are opposite."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-300)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    vx = _skew(v)
    eye = np.broadcast_to(np.eye(3), vx.shape)
    opposite = c < -1.0 + 1e-12
    k = 1.0 / np.where(opposite, 1.0, 1.0 + c)
    r = eye + vx + (vx @ vx) * k[..., None, None]
    if np.any(opposite):
        # a half turn about any axis perpendicular to a
        helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        axis = np.cross(a, helper)
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        half = 2.0 * axis[..., :, None] * axis[..., None, :] - eye
        r = np.where(opposite[..., None, None], half, r)
    return r


def _skew(v: FloatArray) -> FloatArray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def kabsch(src: FloatArray, dst: FloatArray, weights: FloatArray) -> FloatArray:
    """Best rotations ``R`` with ``R @ src_i ~ dst_i``; ``src (n, 3)``, ``dst (..., n, 3)``."""
    h = np.einsum("n,ni,...nj->...ij", weights, src, dst)  # sum w * src dst^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(h.shape[:-2] + (3,))
    fix[..., 2] = d
    return np.swapaxes(vt, -1, -2) @ (fix[..., :, None] * np.swapaxes(u, -1, -2))


def inverse_kinematics(
    positions: FloatArray, plan: IkPlan, root_rotation: FloatArray | None = None
) -> FloatArray:
    """Local rotations ``(F, J, 3, 3)`` from global positions ``(F, J, 3)`` by ``plan``.

    Joint by joint, parents first: a joint whose targets span a plane takes the weighted
    Kabsch fit of its target offsets onto the target directions (weights ``1 / |offset|``);
    one with a single target direction the smallest rotation from its parent's frame that
    points the offset at it; a joint without rotation or targets the identity.
    """
    sk = plan.skeleton
    f, j_count = positions.shape[:2]
    eye = np.broadcast_to(np.eye(3), (f, 3, 3))
    local = np.empty((f, j_count, 3, 3))
    glob = np.empty((f, j_count, 3, 3))
    for j, p in enumerate(sk.parents):
        targets = list(plan.targets[j])
        offs = plan.target_offsets[j]
        if p < 0 and root_rotation is not None:
            loc = root_rotation
        elif not sk.rotation_order(j) or not targets:
            loc = eye
        elif plan.planar[j]:
            d = positions[:, targets] - positions[:, j, None]  # (F, n, 3)
            g = kabsch(offs, d, 1.0 / np.maximum(np.linalg.norm(offs, axis=1), 1e-9))
            loc = g if p < 0 else np.swapaxes(glob[:, p], -1, -2) @ g
        else:
            d = positions[:, targets[0]] - positions[:, j]
            if p >= 0:
                d = np.einsum("fab,fa->fb", glob[:, p], d)  # into the parent's frame
            loc = rotation_between(np.broadcast_to(offs[0], d.shape), d)
        local[:, j] = loc
        glob[:, j] = loc if p < 0 else glob[:, p] @ loc
    return local


# --- the stream's per-frame bookkeeping (codec.stream) -------------------------------------
def ring_window(
    have: NDArray[np.bool_], values: FloatArray, frame_of: IntArray, t: int, back: int, ahead: int
) -> tuple[NDArray[np.bool_], FloatArray]:
    """The window of frames ``t - back .. t + ahead`` copied out of a decoder's ring (row
    ``f % R`` holds frame ``f`` when ``frame_of[f % R] == f``), as :func:`find_neighbours`
    takes it. Stands for the ring addressing of ``codec._curve_kernels._interp_ring``
    (``codec.curves.RingCurves``)."""
    frames = np.arange(t - back, t + ahead + 1)
    slots = frames % len(frame_of)
    valid = frame_of[slots] == frames
    return have[slots] & valid[:, None], values[slots]


def pack_values(
    keys: FloatArray, rot: NDArray[np.bool_], tq: Quantizer, aq: Quantizer, n_bytes: int, k: int
) -> tuple[BitArray, BitArray]:
    """Key values ``(K, 3)`` -> wire bytes ``(K, n_bytes)`` and the first ``k`` data bits;
    ROTATION keys (``rot``) with ``aq``. Stands for ``codec._quantize_kernels._pack_values``
    (``codec.stream.encoder.pack_values``)."""
    bits = np.zeros((keys.shape[0], n_bytes * 8), dtype=np.uint8)
    for mask, q in ((~rot, tq), (rot, aq)):
        if mask.any():
            b = q.to_bits(keys[mask])
            bits[mask, : b.shape[1]] = b
    return np.packbits(bits, axis=1), bits[:, :k]


def unpack_values(
    raw: BitArray, rot: NDArray[np.bool_], tq: Quantizer, aq: Quantizer
) -> FloatArray:
    """Inverse of :func:`pack_values`. Stands for ``codec._quantize_kernels._unpack_values``
    (``codec.stream.encoder.unpack_values``)."""
    bits = np.unpackbits(raw, axis=1)
    out = np.empty((raw.shape[0], 3))
    for mask, q in ((~rot, tq), (rot, aq)):
        if mask.any():
            out[mask] = q.from_bits(bits[mask, : 3 * q.bits])
    return out


def finish_frame(
    vals: FloatArray,
    status: NDArray[np.int8],
    have: NDArray[np.bool_],
    lost: IntArray,
    est: FloatArray,
    held: NDArray[np.bool_],
    fallback: FloatArray,
    key_joint: IntArray,
    parents: tuple[int, ...],
) -> tuple[FloatArray, NDArray[np.int8], NDArray[np.int8]]:
    """A frame's output keys, key status and joint status (JointStatus values: 2
    interpolated, 3 held). Stands for ``codec.stream._frame_kernels._finish_frame``."""
    keys = vals.copy()
    st = status.copy()
    still = ~have[lost]
    cols, e, h = lost[still], est[still].copy(), held[still]
    none = np.isnan(e).any(axis=1)
    e[none] = fallback[cols[none]]
    keys[cols] = e
    st[cols] = np.where(h | none, 3, 2)
    joint = np.full(len(parents), -1, dtype=np.int8)
    np.maximum.at(joint, key_joint, st)
    for j, p in enumerate(parents):
        if joint[j] < 0:
            joint[j] = joint[p] if p >= 0 else 3
    return keys, st, joint


def write_packet(
    vals: FloatArray,
    have: NDArray[np.bool_],
    status: NDArray[np.int8],
    guess: NDArray[np.bool_],
    slot: int,
    key_ids: IntArray,
    new_vals: FloatArray,
    got: int,
) -> tuple[int, int]:
    """A packet's keys (distinct ids) into a decoder's ring row, as fancy indexing writes
    them; a received key (``got`` 0) also replaces a guess of another value, and no key is
    a guess after a received one came. Returns the duplicates and the corrections. Stands
    for ``codec.stream._frame_kernels._write_keys``."""
    new = ~have[slot, key_ids]
    seen = ~new & (got == 0) & guess[slot, key_ids]
    fix = seen & (vals[slot, key_ids] != new_vals).any(axis=1)
    put = new | fix
    vals[slot, key_ids[put]] = new_vals[put]
    have[slot, key_ids[new]] = True
    status[slot, key_ids[put]] = got
    guess[slot, key_ids[seen]] = False
    return int((~new).sum()), int(fix.sum())


def broken_bones(
    keys: IntArray,
    ok: NDArray[np.bool_],
    values: FloatArray,
    known: NDArray[np.bool_],
    frame: FloatArray,
    child: IntArray,
    parent: IntArray,
    bone: FloatArray,
    tol: float,
) -> NDArray[np.bool_]:
    """Which keys decoded in one call (``ok``) break a rigid bone by more than ``tol``,
    with a joint known before the call or decoded in it (both ends, if decoded here, are
    marked). Stands for ``codec.stream._frame_kernels._broken_bones``."""
    row = np.full(len(known), -1, dtype=np.int64)
    row[keys[ok]] = np.flatnonzero(ok)
    cur = frame.copy()
    cur[keys[ok]] = values[ok]
    have = known.copy()
    have[keys[ok]] = True
    c, p, length = child, parent[child], bone[child]
    use = have[c] & have[p] & ((row[c] >= 0) | (row[p] >= 0))
    c, p, length = c[use], p[use], length[use]
    broken = np.abs(np.linalg.norm(cur[c] - cur[p], axis=1) - length) > tol
    bad = np.zeros(len(keys), dtype=bool)
    for r in (row[c[broken]], row[p[broken]]):
        bad[r[r >= 0]] = True
    return bad


def bone_anchors(
    keys: IntArray,
    known: NDArray[np.bool_],
    frame: FloatArray,
    parent: IntArray,
    bone: FloatArray,
    children: list[IntArray],
) -> tuple[FloatArray, FloatArray, IntArray]:
    """Up to two known joints a rigid bone away from each key: its parent, then children.
    Stands for ``codec.stream._frame_kernels._bone_anchors``."""
    n = len(keys)
    anc, alen = np.zeros((n, 2, 3)), np.zeros((n, 2))
    cnt = np.zeros(n, dtype=np.int64)
    for r, key in enumerate(keys):
        p = parent[key]
        if p >= 0 and known[p]:
            anc[r, 0], alen[r, 0], cnt[r] = frame[p], bone[key], 1
        for ch in children[key]:
            if cnt[r] == 2:
                break
            if known[ch]:
                anc[r, cnt[r]], alen[r, cnt[r]] = frame[ch], bone[ch]
                cnt[r] += 1
    return anc, alen, cnt


def joint_bones(
    cand: FloatArray,
    unary: FloatArray,
    cnt: NDArray[np.int64],
    parent: NDArray[np.int64],
    length: FloatArray,
    bone_sd: float,
    nu: float,
    other_logdens: float,
) -> tuple[NDArray[np.int64], FloatArray]:
    """``codec.stream._joint_kernels._joint_tree`` by enumerating every joint assignment of
    the nodes' states (candidates ``0 .. cnt[i] - 1`` and ``T`` = other, where its unary
    weight is finite): each node's most probable state and its marginal posterior."""
    import itertools

    n, t = cand.shape[0], cand.shape[1]
    states = [
        [a for a in range(cnt[i])] + ([t] if np.isfinite(unary[i, t]) else []) for i in range(n)
    ]
    marg = np.full((n, t + 1), -np.inf)
    for assign in itertools.product(*states):
        w = sum(unary[i, a] for i, a in enumerate(assign))
        for i, a in enumerate(assign):
            p = parent[i]
            if p < 0:
                continue
            b = assign[p]
            if a == t or b == t:
                w += other_logdens
            else:
                e = (np.linalg.norm(cand[i, a] - cand[p, b]) - length[i]) / bone_sd
                w += -0.5 * (nu + 1.0) * np.log1p(e * e / nu)
        for i, a in enumerate(assign):
            marg[i, a] = np.logaddexp(marg[i, a], w)
    best = np.argmax(marg, axis=1)
    tot = np.logaddexp.reduce(marg, axis=1)
    return best, np.exp(marg[np.arange(n), best] - tot)
