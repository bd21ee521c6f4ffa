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
def _unsatisfied(chk_ptr, chk_var, bits, zb):
    """Number of checks whose parity differs from the syndrome."""
    m = chk_ptr.shape[0] - 1
    n = 0
    for c in range(m):
        acc = 0
        for e in range(chk_ptr[c], chk_ptr[c + 1]):
            acc ^= bits[chk_var[e]]
        if acc != zb[c]:
            n += 1
    return n


@jit
def _bp_decode(
    chk_ptr,
    chk_var,
    var_ptr,
    var_edge,
    llr,
    z,
    max_iter,
    method,
    param,
    patience,
    bits_out,
    post_out,
    iters_out,
    ok_out,
):
    """Batched belief propagation with the syndrome fixed, layered (check-serial) schedule.

    The check-to-variable message of check ``c`` is negated when ``z[c] = 1``, so the decoder
    searches for ``x`` with ``H x = z`` closest to the prior ``llr``. Checks are processed one
    after another and each updates the posteriors at once (a layered schedule converges in
    about half the iterations of flooding). A block stops at the first iteration whose hard
    decision satisfies the syndrome; the prior's own hard decision is tested first
    (``iters_out = 0`` when it already fits). With ``patience > 0`` a block whose count of
    unsatisfied checks has not improved for ``patience`` iterations is given up early: on an
    erasure-like prior BP stalls, and the OSD fallback is the one that will solve it.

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
    c2v = np.empty(n_edges)
    q = np.empty(n_edges)  # variable-to-check messages of the current check
    for b in range(b_count):
        post = post_out[b]
        bits = bits_out[b]
        zb = z[b]
        for v in range(k):
            post[v] = llr[b, v]
            bits[v] = 1 if post[v] < 0 else 0
        for e in range(n_edges):
            c2v[e] = 0.0
        best = _unsatisfied(chk_ptr, chk_var, bits, zb)
        ok = best == 0
        since_best = 0
        it = 0
        while not ok and it < max_iter:
            it += 1
            for c in range(m):
                start, stop = chk_ptr[c], chk_ptr[c + 1]
                sign = -1.0 if zb[c] else 1.0
                for e in range(start, stop):
                    q[e] = post[chk_var[e]] - c2v[e]
                if method == METHOD_SUM_PRODUCT:
                    prod = sign
                    for e in range(start, stop):
                        t = math.tanh(0.5 * max(-_LLR_CAP, min(_LLR_CAP, q[e])))
                        if t == 0.0:
                            t = 1e-300
                        q[e] = t  # reuse the slot for tanh(q / 2)
                        prod *= t
                    for e in range(start, stop):
                        r = max(-0.999999999999, min(0.999999999999, prod / q[e]))
                        c2v[e] = 2.0 * math.atanh(r)
                        v = chk_var[e]
                        post[v] = (
                            2.0 * math.atanh(max(-0.999999999999, min(0.999999999999, q[e])))
                            + c2v[e]
                        )
                else:
                    min1 = 1e300
                    min2 = 1e300
                    arg1 = -1
                    sgn = sign
                    for e in range(start, stop):
                        a = q[e]
                        if a < 0:
                            sgn = -sgn
                            a = -a
                        if a < min1:
                            min2 = min1
                            min1 = a
                            arg1 = e
                        elif a < min2:
                            min2 = a
                    if method == METHOD_NORMALISED_MIN_SUM:
                        min1 *= param
                        min2 *= param
                    else:
                        min1 = max(0.0, min1 - param)
                        min2 = max(0.0, min2 - param)
                    for e in range(start, stop):
                        mag = min2 if e == arg1 else min1
                        c2v[e] = -sgn * mag if q[e] < 0 else sgn * mag
                        post[chk_var[e]] = q[e] + c2v[e]
            for v in range(k):
                bits[v] = 1 if post[v] < 0 else 0
            n_bad = _unsatisfied(chk_ptr, chk_var, bits, zb)
            ok = n_bad == 0
            if n_bad < best:
                best = n_bad
                since_best = 0
            else:
                since_best += 1
                if patience > 0 and since_best >= patience:
                    break
        iters_out[b] = it
        ok_out[b] = ok


@jit
def _reduce(v, cv, basis, comb, pivot_row, rank):
    """Reduce the bit-packed vector ``v`` against the first ``rank`` basis vectors (each
    clears its pivot row), accumulating in ``cv`` which pivot columns were combined."""
    one = np.uint64(1)
    for t in range(rank):
        p = pivot_row[t]
        if (v[p >> 6] >> np.uint64(p & 63)) & one:
            for w in range(v.shape[0]):
                v[w] ^= basis[t, w]
                cv[w] ^= comb[t, w]


@jit
def _osd0(chk_ptr, chk_var, cols, reliability, hard, z, bits_out):
    """Ordered-statistics decoding, order 0, for one block; returns True on success.

    ``cols (k, W)`` holds H's columns bit-packed (check ``c`` is bit ``c % 64`` of word
    ``c // 64``). Columns are taken from least to most reliable and reduced against the basis
    found so far (incremental Gaussian elimination over GF(2), tracking which columns each
    basis vector combines); it stops as soon as the basis spans every check. The remaining
    bits keep their hard decisions and the basis columns are solved so that ``H x = z`` holds
    exactly. Fails only if ``z`` is outside H's column space.
    """
    k, n_words = cols.shape
    m = chk_ptr.shape[0] - 1
    order = np.argsort(reliability)
    basis = np.zeros((m, n_words), dtype=np.uint64)
    comb = np.zeros((m, n_words), dtype=np.uint64)  # basis t = XOR of pivot columns in comb[t]
    pivot_row = np.empty(m, dtype=np.int64)
    pivot_var = np.empty(m, dtype=np.int64)
    is_pivot = np.zeros(k, dtype=np.uint8)
    v = np.empty(n_words, dtype=np.uint64)
    cv = np.empty(n_words, dtype=np.uint64)
    one = np.uint64(1)
    rank = 0
    for idx in range(k):
        if rank == m:
            break
        j = order[idx]
        for w in range(n_words):
            v[w] = cols[j, w]
            cv[w] = 0
        cv[rank >> 6] = one << np.uint64(rank & 63)
        _reduce(v, cv, basis, comb, pivot_row, rank)
        low = -1
        for w in range(n_words):
            if v[w]:
                x = v[w]
                bit = 0
                while not (x >> np.uint64(bit)) & one:
                    bit += 1
                low = w * 64 + bit
                break
        if low < 0:
            continue  # dependent on the columns already chosen
        for w in range(n_words):
            basis[rank, w] = v[w]
            comb[rank, w] = cv[w]
        pivot_row[rank] = low
        pivot_var[rank] = j
        is_pivot[j] = 1
        rank += 1
    # syndrome left for the pivot columns once every other bit keeps its hard decision
    for w in range(n_words):
        v[w] = 0
        cv[w] = 0
    for c in range(m):
        acc = z[c]
        for e in range(chk_ptr[c], chk_ptr[c + 1]):
            var = chk_var[e]
            if not is_pivot[var]:
                acc ^= hard[var]
        if acc:
            v[c >> 6] |= one << np.uint64(c & 63)
    _reduce(v, cv, basis, comb, pivot_row, rank)
    for w in range(n_words):
        if v[w]:
            return False
    for var in range(k):
        bits_out[var] = hard[var]
    for t in range(rank):
        bits_out[pivot_var[t]] = (cv[t >> 6] >> np.uint64(t & 63)) & one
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
    square wave is flat to within ``exp(-2 pi^2 * 4) ~ 1e-34`` and the LLR is 0. Every run
    boundary of the bits summed is a multiple of ``2^j0`` (``j0`` the finest of them), so the
    normal CDF is evaluated once per grid point and shared by all bits. Output
    ``(N, n_bits)``, MSB first.
    """
    n = x_hat.shape[0]
    top = (1 << n_bits) - 1
    cdf = np.empty(1 << 17)
    for i in range(n):
        mu = x_hat[i]
        s = max(sigma[i], 1e-9)
        lo_q = max(0, int(math.floor(mu - 9.0 * s)))
        hi_q = min(top, int(math.ceil(mu + 9.0 * s)))
        if lo_q > hi_q:  # estimate far outside the range: all mass at one end
            lo_q = hi_q = 0 if mu < 0 else top
        interior = mu - 9.0 * s > 0.5 and mu + 9.0 * s < top - 0.5
        # finest bit that is not flat
        j0 = 0
        if interior:
            while j0 < n_bits - 1 and (1 << (j0 + 1)) <= 0.25 * s:
                j0 += 1
        for j in range(j0):
            out[i, n_bits - 1 - j] = 0.0
        g = 1 << j0
        k_lo = lo_q // g
        k_hi = (hi_q + 1 + g - 1) // g
        n_grid = k_hi - k_lo + 1
        if n_grid > cdf.shape[0]:
            cdf = np.empty(n_grid)
        for k in range(n_grid):
            q = (k_lo + k) * g  # boundary between integers q - 1 and q
            if q <= 0:
                cdf[k] = 0.0
            elif q > top:
                cdf[k] = 1.0
            else:
                cdf[k] = _phi((q - 0.5 - mu) / s)
        for j in range(j0, n_bits):
            if j == n_bits - 1:
                run, phase, one_parity = 1 << j, 0, 1
            else:
                run, phase, one_parity = 1 << (j + 1), 1 << j, 0
            p0 = 0.0
            p1 = 0.0
            for r in range((k_lo * g - phase) // run, (k_hi * g - phase) // run + 1):
                a = phase + r * run
                b = a + run
                ka = max(a // g - k_lo, 0)
                kb = min(b // g - k_lo, n_grid - 1)
                if kb <= ka:
                    continue
                mass = cdf[kb] - cdf[ka]
                if (r & 1) == one_parity:
                    p1 += mass
                else:
                    p0 += mass
            out[i, n_bits - 1 - j] = _llr(p0, p1, clip)


_F32_MAX_BITS = 0x7F7FFFFF


@jit
def _f32_of(u):
    """The value of the (non-negative) float32 bit pattern ``u``, without a buffer."""
    e = int(u >> 23)
    m = int(u & 0x7FFFFF)
    if e == 0:
        return math.ldexp(float(m), -149)
    if e >= 255:
        return 3.5e38
    return math.ldexp(1.0 + m / 8388608.0, e - 127)


@jit
def _u_of(x):
    """The bit pattern of ``x`` (>= 0) rounded to float32, without a buffer."""
    f = float(np.float32(x))
    if f <= 0.0:
        return 0
    if f > 3.4028234663852886e38:
        return 0x7F800000
    mant, ex = math.frexp(f)  # f = mant * 2**ex, mant in [0.5, 1)
    e = ex + 126
    if e <= 0:
        return int(math.ldexp(f, 149) + 0.5)
    return (e << 23) | int((mant * 2.0 - 1.0) * 8388608.0 + 0.5)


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
def _side_bit_masses(a_lo, a_hi, sign, mu, s, p0, p1, run_mass):
    """Add to ``p0[j]``, ``p1[j]`` (j = 0..30) the Gaussian mass of the values ``sign * a``,
    ``a in [a_lo, a_hi]``, where bit ``j`` of the float32 pattern of ``a`` is 0 or 1.

    One pass over the binades the range covers:

    * a binade narrower than s/64 has a flat density across it: its exponent bits take its
      whole mass, each mantissa bit half of it (the runs tile the binade evenly);
    * otherwise the finest mantissa bit with runs of at least 0.28 sigma is summed run by run
      and every coarser bit is a union of those runs (no further erfc); finer bits, whose runs
      are under 0.3 sigma, use the Euler-Maclaurin form of the alternating sum over whole
      periods, with the partial periods at the ends summed exactly; bits with runs under
      sigma / 64 split evenly (an LLR error below 0.02).
    """
    if a_hi <= a_lo:
        return
    # the ~100 binades below 1e-13 sigma hold under 1e-13 of the mass together: lump them
    a_floor = 1e-13 * s
    if a_lo < a_floor:
        m_tiny = _side_mass(a_lo, min(a_floor, a_hi), sign, mu, s)
        for j in range(31):
            p0[j] += 0.5 * m_tiny
            p1[j] += 0.5 * m_tiny
        a_lo = a_floor
        if a_hi <= a_lo:
            return
    u = np.int64(_u_of(a_lo))
    u_top = np.int64(min(_u_of(a_hi), _F32_MAX_BITS))
    while u <= u_top:
        e = u >> np.int64(23)
        u_b0 = e << np.int64(23)
        u_b1 = np.int64(min(u_b0 + (1 << 23) - 1, u_top))
        lo = max(_f32_of(u), a_lo)
        hi = min(_f32_of(u_b1 + 1) if u_b1 + 1 <= _F32_MAX_BITS else 3.5e38, a_hi)
        u = np.int64(u_b1 + 1)
        if hi <= lo:
            continue
        m_b = _side_mass(lo, hi, sign, mu, s)
        for j in range(23, 31):
            if (e >> (j - 23)) & 1:
                p1[j] += m_b
            else:
                p0[j] += m_b
        if m_b < 1e-300:
            continue
        ulp = _f32_of(u_b0 + 1) - _f32_of(u_b0)
        if (hi - lo) < s / 64.0 or m_b < 1e-13:
            for j in range(23):
                p0[j] += 0.5 * m_b
                p1[j] += 0.5 * m_b
            continue
        # finest bit summed exactly: at most 64 runs across [lo, hi]
        # (runs of at least 0.28 sigma: at most 64 across the 18-sigma window)
        j0 = 0
        while j0 < 22 and (1 << j0) * ulp < 0.28 * s and (hi - lo) > 2.0 * (1 << j0) * ulp:
            j0 += 1
        run = np.int64(1) << np.int64(j0)
        r_first = _u_of(lo) // run
        r_last = min(_u_of(hi), u_b1) // run
        n_runs = int(r_last - r_first + 1)
        for i in range(n_runs):
            r = r_first + i
            v_lo = max(_f32_of(r * run), lo)
            v_hi = min(_f32_of((r + 1) * run) if (r + 1) * run <= _F32_MAX_BITS else 3.5e38, hi)
            run_mass[i] = _side_mass(v_lo, v_hi, sign, mu, s) if v_hi > v_lo else 0.0
        for j in range(j0, 23):
            sh = j - j0
            for i in range(n_runs):
                if ((r_first + i) >> sh) & 1:
                    p1[j] += run_mass[i]
                else:
                    p0[j] += run_mass[i]
        # finer bits: whole periods by Euler-Maclaurin, partial periods exactly
        base = _f32_of(u_b0)
        for j in range(j0 - 1, -1, -1):
            w = (1 << j) * ulp
            if w <= s / 64.0:
                # the boundary term is below w |dg| / 2 < 0.004 of probability (an LLR error
                # under 0.02): split evenly, and every finer bit likewise
                for jj in range(j + 1):
                    p0[jj] += 0.5 * m_b
                    p1[jj] += 0.5 * m_b
                break
            k0 = int(math.ceil((lo - base) / (2.0 * w)))
            k1 = int(math.floor((hi - base) / (2.0 * w)))
            if k1 <= k0:
                q0, q1 = _runs_exact(
                    _u_of(lo), min(_u_of(hi), u_b1), np.int64(1) << np.int64(j), lo, hi, sign, mu, s
                )
                p0[j] += q0
                p1[j] += q1
                continue
            P0 = base + k0 * 2.0 * w
            P1 = base + k1 * 2.0 * w
            rj = np.int64(1) << np.int64(j)
            q0, q1 = _runs_exact(_u_of(lo), u_b0 + k0 * 2 * rj, rj, lo, P0, sign, mu, s)
            p0[j] += q0
            p1[j] += q1
            q0, q1 = _runs_exact(u_b0 + k1 * 2 * rj, min(_u_of(hi), u_b1), rj, P1, hi, sign, mu, s)
            p0[j] += q0
            p1[j] += q1
            m = _side_mass(P0, P1, sign, mu, s)
            d = -0.5 * w * (_side_pdf(P1, sign, mu, s) - _side_pdf(P0, sign, mu, s))
            p0[j] += 0.5 * (m + d)
            p1[j] += 0.5 * (m - d)


@jit
def _float32_llrs(x_hat, sigma, clip, out):
    """Exact per-bit LLRs of the float32 bit pattern of ``x ~ N(x_hat, sigma^2)``.

    Bit 31 is the sign; bits 30..0 follow the magnitude, whose pattern is monotonic in the
    value. The derivation is the Gray one's (Gaussian mass of the runs where a bit is 1), and
    it yields the paper's rule that |LLR| rises with significance. ``out (N, 32)`` is MSB
    first. Runs finer than sigma/4 are summed in closed form (see ``_side_bit_masses``).
    """
    n = x_hat.shape[0]
    p0 = np.empty(31)
    p1 = np.empty(31)
    run_mass = np.empty(80)  # scratch for _side_bit_masses (at most 66 runs per binade)
    for i in range(n):
        mu = x_hat[i]
        s = max(sigma[i], 1e-30)
        lo = mu - 9.0 * s
        hi = mu + 9.0 * s
        p_neg = _phi(-mu / s)
        out[i, 0] = _llr(1.0 - p_neg, p_neg, clip)
        p0[:] = 0.0
        p1[:] = 0.0
        if hi > 0.0:
            _side_bit_masses(max(lo, 0.0), hi, 1.0, mu, s, p0, p1, run_mass)
        if lo < 0.0:
            _side_bit_masses(max(-hi, 0.0), -lo, -1.0, mu, s, p0, p1, run_mass)
        for j in range(31):
            out[i, 31 - j] = _llr(p0[j], p1[j], clip)


@jit
def _decode_batch(
    chk_ptr,
    chk_var,
    var_ptr,
    var_edge,
    cols,
    dense_ptr,
    dense_var,
    llr,
    z,
    max_iter,
    method,
    param,
    patience,
    use_osd,
    osd_first_margin,
    bits_out,
    status_out,
    iters_out,
):
    """BP, then OSD-0 where BP fails, then the dense check rows, for every block: one call.

    With ``osd_first_margin >= 0`` and at most 64 sparse checks, a block with at most
    ``m_sparse - osd_first_margin`` unsure bits (``|LLR| < 1``) tries OSD-0 first and keeps its
    answer if the check rows agree.

    ``z (B, m)`` holds the sparse syndrome followed by the check-row bits; ``dense_ptr`` and
    ``dense_var`` list the check rows like ``chk_ptr``/``chk_var``. ``status_out`` takes the
    values of :class:`codec.ldpc.code.Status` (0 BP, 1 OSD, 2 failed, 3 rejected).
    """
    b_count, k = llr.shape
    m_sparse = chk_ptr.shape[0] - 1
    n_check = dense_ptr.shape[0] - 1
    post = np.empty((1, k))
    ok = np.zeros(1, dtype=np.bool_)
    it1 = np.zeros(1, dtype=np.int32)
    rel = np.empty(k)
    hard = np.empty(k, dtype=np.uint8)
    for b in range(b_count):
        zs = z[b : b + 1, :m_sparse]
        for v in range(k):
            rel[v] = abs(llr[b, v])
            hard[v] = 1 if llr[b, v] < 0 else 0
        status_out[b] = 2
        iters_out[b] = 0
        # Erasure-like prior (fewer unsure bits than checks): OSD-0 alone solves it exactly
        # and costs less than BP iterations that would stall; BP runs only if it fails.
        if use_osd and osd_first_margin >= 0:
            unsure = 0
            for v in range(k):
                if rel[v] < 1.0:
                    unsure += 1
            # only where the elimination fits one 64-bit word per column (m <= 64): there it
            # costs a few microseconds, less than the BP iterations an erasure-like prior
            # stalls in; a longer syndrome (the paper's m = k = 96) lets BP converge quickly
            if cols.shape[1] == 1 and unsure + osd_first_margin <= m_sparse:
                if _osd0(chk_ptr, chk_var, cols, rel, hard, zs[0], bits_out[b]):
                    if _check_rows_ok(dense_ptr, dense_var, bits_out[b], z[b], m_sparse, n_check):
                        status_out[b] = 1
                        continue
        _bp_decode(
            chk_ptr,
            chk_var,
            var_ptr,
            var_edge,
            llr[b : b + 1],
            zs,
            max_iter,
            method,
            param,
            patience,
            bits_out[b : b + 1],
            post,
            it1,
            ok,
        )
        iters_out[b] = it1[0]
        if ok[0]:
            status_out[b] = 0
        elif use_osd and _osd0(chk_ptr, chk_var, cols, rel, hard, zs[0], bits_out[b]):
            status_out[b] = 1
        if status_out[b] <= 1 and not _check_rows_ok(
            dense_ptr, dense_var, bits_out[b], z[b], m_sparse, n_check
        ):
            status_out[b] = 3


@jit
def _check_rows_ok(dense_ptr, dense_var, bits, zb, m_sparse, n_check):
    for c in range(n_check):
        acc = 0
        for e in range(dense_ptr[c], dense_ptr[c + 1]):
            acc ^= bits[dense_var[e]]
        if acc != zb[m_sparse + c]:
            return False
    return True
