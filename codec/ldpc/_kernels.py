"""Numba kernels for syndrome coding. Private: arrays and scalars in, arrays out.

The Tanner graph is given twice, as flat index arrays:

* by check: ``chk_ptr (m+1,)``, ``chk_var (E,)``: the variables of check ``c`` are
  ``chk_var[chk_ptr[c]:chk_ptr[c+1]]``; edge ``e`` is the position in this array;
* by variable: ``var_ptr (k+1,)``, ``var_edge (E,)``: the edges of variable ``v``.

Bits are ``uint8`` 0/1. LLRs are ``log P(0) / P(1)``.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import jit

METHOD_NORMALISED_MIN_SUM = 0
METHOD_OFFSET_MIN_SUM = 1
METHOD_SUM_PRODUCT = 2
_LLR_CAP = 60.0


@jit
def _syndrome(chk_ptr, chk_var, bits):  # "u1[:, :](i4[:], i4[:], u1[:, :])"
    """z = H x mod 2 for every row of ``bits (B, k)``; returns ``(B, m)``."""
    b_count = bits.shape[0]
    m = chk_ptr.shape[0] - 1
    out = np.zeros((b_count, m), dtype=np.uint8)
    for b in range(b_count):
        for c in range(m):
            s = 0
            for e in range(chk_ptr[c], chk_ptr[c + 1]):
                s ^= bits[b, chk_var[e]]
            out[b, c] = s
    return out


@jit
def _bp_decode(chk_ptr, chk_var, var_ptr, var_edge, llr, z, max_iter, method, param,
               bits_out, post_out, iters_out, ok_out):
    """Batched belief propagation with the syndrome fixed (flooding schedule).

    The check-to-variable message of check ``c`` is negated when ``z[c] = 1``, so the decoder
    searches for ``x`` with ``H x = z`` closest to the prior ``llr``. Each block stops at its
    first iteration whose hard decision satisfies the syndrome.

    Parameters
    ----------
    llr : (B, k) float64 prior LLRs; z : (B, m) uint8 syndromes
    method : 0 normalised min-sum (``param`` = scale), 1 offset min-sum (``param`` = offset),
        2 sum-product
    bits_out (B, k) uint8, post_out (B, k) float64, iters_out (B,) int32, ok_out (B,) bool
    """
    b_count, k = llr.shape
    m = chk_ptr.shape[0] - 1
    n_edges = chk_var.shape[0]
    v2c = np.empty(n_edges)
    c2v = np.empty(n_edges)
    for b in range(b_count):
        for e in range(n_edges):
            c2v[e] = 0.0
        for e in range(n_edges):
            v2c[e] = llr[b, chk_var[e]]
        ok = False
        it = 0
        while it < max_iter:
            it += 1
            # check nodes
            for c in range(m):
                start, stop = chk_ptr[c], chk_ptr[c + 1]
                sign = -1.0 if z[b, c] else 1.0
                if method == METHOD_SUM_PRODUCT:
                    prod = 1.0
                    for e in range(start, stop):
                        t = np.tanh(0.5 * max(-_LLR_CAP, min(_LLR_CAP, v2c[e])))
                        if t == 0.0:
                            t = 1e-300
                        prod *= t
                    for e in range(start, stop):
                        t = np.tanh(0.5 * max(-_LLR_CAP, min(_LLR_CAP, v2c[e])))
                        if t == 0.0:
                            t = 1e-300
                        r = prod / t
                        r = max(-0.999999999999, min(0.999999999999, r))
                        c2v[e] = sign * 2.0 * np.arctanh(r)
                else:
                    min1 = 1e300
                    min2 = 1e300
                    arg1 = -1
                    sgn = sign
                    for e in range(start, stop):
                        a = v2c[e]
                        if a < 0:
                            sgn = -sgn
                            a = -a
                        if a < min1:
                            min2 = min1
                            min1 = a
                            arg1 = e
                        elif a < min2:
                            min2 = a
                    for e in range(start, stop):
                        mag = min2 if e == arg1 else min1
                        if method == METHOD_NORMALISED_MIN_SUM:
                            mag *= param
                        else:
                            mag = max(0.0, mag - param)
                        s = sgn
                        if v2c[e] < 0:
                            s = -s
                        c2v[e] = s * mag
            # variable nodes and the hard decision
            for v in range(k):
                total = llr[b, v]
                for i in range(var_ptr[v], var_ptr[v + 1]):
                    total += c2v[var_edge[i]]
                post_out[b, v] = total
                bits_out[b, v] = 1 if total < 0 else 0
                for i in range(var_ptr[v], var_ptr[v + 1]):
                    e = var_edge[i]
                    v2c[e] = total - c2v[e]
            ok = True
            for c in range(m):
                s = 0
                for e in range(chk_ptr[c], chk_ptr[c + 1]):
                    s ^= bits_out[b, chk_var[e]]
                if s != z[b, c]:
                    ok = False
                    break
            if ok:
                break
        iters_out[b] = it
        ok_out[b] = ok


@jit
def _osd0(chk_ptr, chk_var, k, reliability, hard, z, bits_out):
    """Ordered-statistics decoding, order 0, for one block; returns True on success.

    Columns of H are sorted from least to most reliable; Gauss-Jordan elimination over GF(2)
    (rows bit-packed in 64-bit words) picks pivots among the least reliable bits. Every other
    bit keeps its hard decision, and the pivots are solved so that ``H x = z`` holds exactly.
    Fails only if the syndrome is inconsistent with H's row space.
    """
    m = chk_ptr.shape[0] - 1
    n_words = (k + 63) // 64
    order = np.argsort(reliability, kind="mergesort")
    pos = np.empty(k, dtype=np.int64)
    for i in range(k):
        pos[order[i]] = i
    rows = np.zeros((m, n_words), dtype=np.uint64)
    rhs = np.zeros(m, dtype=np.uint8)
    for c in range(m):
        rhs[c] = z[c]
        for e in range(chk_ptr[c], chk_ptr[c + 1]):
            p = pos[chk_var[e]]
            rows[c, p >> 6] ^= np.uint64(1) << np.uint64(p & 63)
    pivot_col = np.full(m, -1, dtype=np.int64)
    rank = 0
    for col in range(k):
        if rank == m:
            break
        w = col >> 6
        bit = np.uint64(1) << np.uint64(col & 63)
        sel = -1
        for r in range(rank, m):
            if rows[r, w] & bit:
                sel = r
                break
        if sel < 0:
            continue
        if sel != rank:
            for i in range(n_words):
                tmp = rows[sel, i]
                rows[sel, i] = rows[rank, i]
                rows[rank, i] = tmp
            t8 = rhs[sel]
            rhs[sel] = rhs[rank]
            rhs[rank] = t8
        for r in range(m):
            if r != rank and rows[r, w] & bit:
                for i in range(n_words):
                    rows[r, i] ^= rows[rank, i]
                rhs[r] ^= rhs[rank]
        pivot_col[rank] = col
        rank += 1
    # x in sorted order: non-pivots keep the hard decision
    xs = np.empty(k, dtype=np.uint8)
    is_pivot = np.zeros(k, dtype=np.uint8)
    for r in range(rank):
        is_pivot[pivot_col[r]] = 1
    for i in range(k):
        xs[i] = hard[order[i]]
    for r in range(rank):
        acc = rhs[r]
        for i in range(k):
            if not is_pivot[i] and (rows[r, i >> 6] >> np.uint64(i & 63)) & np.uint64(1):
                acc ^= xs[i]
        xs[pivot_col[r]] = acc
    # rows beyond the rank are all-zero in H: their syndrome bits must be zero too
    for r in range(rank, m):
        if rhs[r]:
            return False
    for i in range(k):
        bits_out[order[i]] = xs[i]
    return True


@jit
def _phi(x):
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


@jit
def _llr(p0, p1, clip):
    if p1 <= 0.0 and p0 <= 0.0:
        return 0.0
    if p1 <= 0.0:
        return clip
    if p0 <= 0.0:
        return -clip
    return max(-clip, min(clip, math.log(p0 / p1)))


@jit
def _gray_llrs(x_hat, sigma, n_bits, clip, out):
    """Exact per-bit LLRs of Gray-coded ``n_bits`` integers under N(x_hat, sigma^2).

    ``x_hat`` and ``sigma`` are in quantisation steps; the integer is ``round(x)`` clipped to
    ``[0, 2^n_bits - 1]`` (mass beyond the ends lumps onto them). Bit ``j`` (from the LSB) of
    the Gray code is constant on runs of ``L = 2^(j+1)`` integers: run ``r`` covers
    ``[2^j + r L, 2^j + (r+1) L)`` and holds ones for even ``r`` (the MSB: runs ``[r L, (r+1) L)``
    with ``L = 2^(n-1)``, ones for odd ``r``). The bit's probability is the Gaussian mass of
    its one-runs. When ``L <= sigma / 4`` and the range's ends carry no mass, the smoothed
    square wave is flat to within ``exp(-2 pi^2 * 4) ~ 1e-34`` and the LLR is 0; near the ends
    every run is summed (cost grows with sigma there). Output ``(N, n_bits)``, MSB first.
    """
    n = x_hat.shape[0]
    top = (1 << n_bits) - 1
    for i in range(n):
        mu = x_hat[i]
        s = max(sigma[i], 1e-9)
        lo_q = max(0, int(math.floor(mu - 9.0 * s)))
        hi_q = min(top, int(math.ceil(mu + 9.0 * s)))
        if lo_q > hi_q:  # estimate far outside the range: all mass at one end
            lo_q = hi_q = 0 if mu < 0 else top
        # the flat-run shortcut holds on the open line only; where the range's ends carry
        # mass (clipping lumps onto 0 and top), every run is summed
        interior = mu - 9.0 * s > 0.5 and mu + 9.0 * s < top - 0.5
        for j in range(n_bits):
            if j == n_bits - 1:
                run, phase, one_parity = 1 << j, 0, 1
            else:
                run, phase, one_parity = 1 << (j + 1), 1 << j, 0
            if interior and run <= 0.25 * s:
                out[i, n_bits - 1 - j] = 0.0
                continue
            p0 = 0.0
            p1 = 0.0
            for r in range((lo_q - phase) // run, (hi_q - phase) // run + 1):
                ql = max(phase + r * run, lo_q)
                qh = min(phase + (r + 1) * run - 1, hi_q)
                if ql > qh:
                    continue
                lo_x = -1e300 if ql == 0 else ql - 0.5
                hi_x = 1e300 if qh == top else qh + 0.5
                mass = _phi((hi_x - mu) / s) - _phi((lo_x - mu) / s)
                if (r & 1) == one_parity:
                    p1 += mass
                else:
                    p0 += mass
            out[i, n_bits - 1 - j] = _llr(p0, p1, clip)


_F32_MAX_BITS = 0x7F7FFFFF


@jit
def _f32_of(u):
    a = np.empty(1, dtype=np.uint32)
    a[0] = u
    return float(a.view(np.float32)[0])


@jit
def _u_of(x):
    a = np.empty(1, dtype=np.float32)
    a[0] = x
    return int(a.view(np.uint32)[0])


@jit
def _side_mass(lo, hi, sign, mu, s):
    """Gaussian mass of the values ``sign * a`` for ``a in [lo, hi]``."""
    if sign > 0:
        return _phi((hi - mu) / s) - _phi((lo - mu) / s)
    return _phi((-lo - mu) / s) - _phi((-hi - mu) / s)


@jit
def _side_pdf(a, sign, mu, s):
    x = (sign * a - mu) / s
    return math.exp(-0.5 * x * x) / (s * math.sqrt(2.0 * math.pi))


@jit
def _runs_exact(u_lo, u_hi, run, a_lo, a_hi, sign, mu, s):
    """Masses (bit 0, bit 1) over the runs of ``run`` patterns between two float32 patterns."""
    p0 = 0.0
    p1 = 0.0
    for r in range(u_lo // run, u_hi // run + 1):
        v_lo = max(_f32_of(r * run), a_lo)
        top_u = (r + 1) * run
        v_hi = min(_f32_of(top_u) if top_u <= _F32_MAX_BITS else 3.5e38, a_hi)
        if v_hi <= v_lo:
            continue
        m = _side_mass(v_lo, v_hi, sign, mu, s)
        if r & 1:
            p1 += m
        else:
            p0 += m
    return p0, p1


@jit
def _magnitude_bit_masses(a_lo, a_hi, sign, mu, s, j):
    """Gaussian mass of values ``sign * a``, ``a in [a_lo, a_hi]``, where bit ``j`` of the
    float32 pattern of ``a`` is 0 and 1.

    Exponent bits (j >= 23) change once per binade: summed run by run (<= 256 runs). A mantissa
    bit is a square wave of period ``2 w`` inside each binade (``w = 2^j`` ulps). Binade by
    binade, up to 64 runs are summed exactly; past that (``w < 0.3 sigma``) the aligned middle
    uses the Euler-Maclaurin form of the alternating sum, ``(M +- D) / 2`` with
    ``D = -(w/2) (g(end) - g(start))``, whose error is third order in ``w / sigma``.
    """
    p0 = 0.0
    p1 = 0.0
    if a_hi <= a_lo:
        return p0, p1
    run = 1 << j
    u_top = min(_u_of(a_hi), _F32_MAX_BITS)
    if j >= 23:
        return _runs_exact(_u_of(a_lo), u_top, run, a_lo, a_hi, sign, mu, s)
    u = np.int64(_u_of(a_lo))
    while u <= u_top:
        e = u >> np.int64(23)
        u_b0 = e << np.int64(23)  # first pattern of this binade
        u_b1 = np.int64(min(u_b0 + (1 << 23) - 1, u_top))
        lo = max(_f32_of(u), a_lo)
        hi = min(_f32_of(u_b1 + 1) if u_b1 + 1 <= _F32_MAX_BITS else 3.5e38, a_hi)
        ulp = _f32_of(u_b0 + 1) - _f32_of(u_b0)
        w = run * ulp
        if (hi - lo) <= 64.0 * w:
            q0, q1 = _runs_exact(u, u_b1, run, lo, hi, sign, mu, s)
            p0 += q0
            p1 += q1
        else:
            # whole periods [P0, P1) aligned to the binade; partial periods at both ends exact
            base = _f32_of(u_b0)
            k0 = int(math.ceil((lo - base) / (2.0 * w)))
            k1 = int(math.floor((hi - base) / (2.0 * w)))
            P0 = base + k0 * 2.0 * w
            P1 = base + k1 * 2.0 * w
            q0, q1 = _runs_exact(u, u_b0 + k0 * 2 * run, run, lo, P0, sign, mu, s)
            p0 += q0
            p1 += q1
            q0, q1 = _runs_exact(u_b0 + k1 * 2 * run, u_b1, run, P1, hi, sign, mu, s)
            p0 += q0
            p1 += q1
            m = _side_mass(P0, P1, sign, mu, s)
            d = -0.5 * w * (_side_pdf(P1, sign, mu, s) - _side_pdf(P0, sign, mu, s))
            # each period starts with a run where the bit is 0 (even run index)
            p0 += 0.5 * (m + d)
            p1 += 0.5 * (m - d)
        u = np.int64(u_b1 + 1)
    return p0, p1


@jit
def _float32_llrs(x_hat, sigma, clip, out):
    """Exact per-bit LLRs of the float32 bit pattern of ``x ~ N(x_hat, sigma^2)``.

    Bit 31 is the sign; bits 30..0 follow the magnitude, whose pattern is monotonic in the
    value. The derivation is the Gray one's (Gaussian mass of the runs where a bit is 1),
    and it yields the paper's rule that |LLR| rises with significance. ``out (N, 32)`` is MSB
    first.
    """
    n = x_hat.shape[0]
    for i in range(n):
        mu = x_hat[i]
        s = max(sigma[i], 1e-30)
        lo = mu - 9.0 * s
        hi = mu + 9.0 * s
        p_neg = _phi(-mu / s)
        out[i, 0] = _llr(1.0 - p_neg, p_neg, clip)
        for j in range(31):
            p0 = 0.0
            p1 = 0.0
            if hi > 0.0:  # positive side: a in [max(lo, 0), hi]
                q0, q1 = _magnitude_bit_masses(max(lo, 0.0), hi, 1.0, mu, s, j)
                p0 += q0
                p1 += q1
            if lo < 0.0:  # negative side: a in [max(-hi, 0), -lo]
                q0, q1 = _magnitude_bit_masses(max(-hi, 0.0), -lo, -1.0, mu, s, j)
                p0 += q0
                p1 += q1
            out[i, 31 - j] = _llr(p0, p1, clip)
