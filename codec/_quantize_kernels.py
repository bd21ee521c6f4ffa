"""Numba kernels of :mod:`codec.quantize`: per-bit LLRs of a value believed Gaussian (exact,
but where a wide estimate reaches an end of the fixed-point range: see MAX_GRID).

Private: arrays and scalars in, results written into ``out``. LLRs are ``log P(0) / P(1)``,
clipped to ``+-clip``. :class:`codec.quantize.Quantizer` checks the inputs and calls these.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit

# the most CDF evaluations a value's LLRs take where its estimate's mass reaches an end of
# the range (the exact grid of every integer in 9 sigma was 65,536 at a sigma of 3 m:
# 5 ms a key)
MAX_GRID = 128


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
    """Per-bit LLRs of Gray-coded ``n_bits`` integers under N(x_hat, sigma^2) (exact but
    where a wide window reaches an end of the range: see MAX_GRID).

    ``x_hat`` and ``sigma`` are in quantisation steps; the integer is ``round(x)`` clipped to
    ``[0, 2^n_bits - 1]`` (mass beyond the ends lumps onto them). Bit ``j`` (from the LSB) of
    the Gray code is constant on runs of ``L = 2^(j+1)`` integers: run ``r`` covers
    ``[2^j + r L, 2^j + (r+1) L)`` and holds ones for even ``r`` (the MSB: runs ``[r L, (r+1) L)``
    with ``L = 2^(n-1)``, ones for odd ``r``). The bit's probability is the Gaussian mass of
    its one-runs. When ``L <= sigma / 4`` and the range's ends carry no mass, the smoothed
    square wave is flat to within ``exp(-2 pi^2 * 4) ~ 1e-34`` and the LLR is 0. Every run
    boundary of the bits summed is a multiple of ``2^j0`` (``j0`` the finest of them), so the
    normal CDF is evaluated once per grid point and shared by all bits. Where the range's
    ends carry no mass, :func:`_gray_interior` computes the same LLRs with a few times fewer
    transcendental calls. Output ``(N, n_bits)``, MSB first.
    """
    cdf = np.empty(256)
    for i in range(x_hat.shape[0]):
        cdf = _gray_one(x_hat[i], sigma[i], n_bits, clip, out, i, cdf)


@jit
def _gray_llrs_of_values(values, sigma, lo, step, n_bits, clip, out):
    """:func:`_gray_llrs` of values (and their sigma) in the quantiser's unit: ``(v - lo) /
    step`` and ``max(sigma / step, 1e-6)`` steps, as ``Quantizer.llrs`` computes them."""
    cdf = np.empty(256)
    for i in range(values.shape[0]):
        mu = (values[i] - lo) / step
        cdf = _gray_one(mu, max(sigma[i] / step, 1e-6), n_bits, clip, out, i, cdf)


@jit
def _gray_one(mu, sigma_i, n_bits, clip, out, i, cdf):
    """Row ``i`` of :func:`_gray_llrs`; ``cdf`` is scratch, returned (grown if it was short)."""
    top = (1 << n_bits) - 1
    s = max(sigma_i, 1e-9)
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
        _gray_interior(mu, s, n_bits, j0, clip, out, i)
        return cdf
    # mass at an end of the range: the grid's cells are at most MAX_GRID, so a wide sigma
    # (a long outage's, or a narrow range a peer's config chose) costs no more than that.
    # Bits finer than a cell have as many ones as zeros in every cell but the two end
    # values' (all their bits below the MSB are 0): half the mass between the ends, exact
    # for a density flat across a cell (against tests/naive.py's sum over every value up
    # to about 0.15 off in LLR: 0.152 the worst a review found, an estimate 4.3 sigma past
    # an end, where the density falls 30 % across a cell; a window inside the range is exact)
    while ((hi_q - lo_q + 1) >> j0) > MAX_GRID:
        j0 += 1
    if j0:
        mid = _phi((top - 0.5 - mu) / s) - _phi((0.5 - mu) / s)
        p1 = 0.5 * max(mid, 0.0)
        for j in range(j0):
            out[i, n_bits - 1 - j] = _llr(1.0 - p1, p1, clip)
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
    return cdf


@jit
def _gray_interior(mu, s, n_bits, j0, clip, out, i):
    """Bits ``j0 ..`` of :func:`_gray_one` where no mass reaches the range's ends (within
    9 sigma), so the bit pattern may be taken as periodic on the whole line. Bit ``j`` below
    the MSB is a square wave of period ``P = 2^(j+2)`` in the value, one on ``[x0, x0 + P/2)``
    (``x0 = 2^j - 1/2``: each integer owns half a step either side), whose Gaussian-smoothed
    mean is the Fourier series ``P(1) = 1/2 + (2/pi) sum_odd n (1/n) exp(-2 pi^2 n^2 s^2 /
    P^2) sin(2 pi n (mu - x0) / P)``; while a run is at most 2 sigma long, terms past n = 7
    are under ``exp(-49 pi^2 / 8) ~ 1e-26`` of the first and are left off (one exp and one
    sin a term). Longer runs sum the Gaussian mass of the one-runs within 9 sigma, as
    :func:`_gray_one` does, with a CDF at each run boundary in the window only (a few per
    bit, and none for bits that are constant there). The old grid needed 144-288 CDFs per
    value at any sigma over 4 steps; this needs about 35 calls, for the same LLRs to within
    1e-12."""
    w_lo = mu - 9.0 * s
    w_hi = mu + 9.0 * s
    c_lo = _phi(-9.0)
    c_hi = _phi(9.0)
    for j in range(j0, n_bits):
        col = n_bits - 1 - j
        if j == n_bits - 1:  # the MSB: one on [2^(n-1) - 1/2, the top]
            b = float(1 << j) - 0.5
            p1 = c_hi - _phi((b - mu) / s)
            p0 = _phi((b - mu) / s) - c_lo
            out[i, col] = _llr(p0, p1, clip)
            continue
        run = float(1 << (j + 1))
        x0 = float(1 << j) - 0.5
        if run <= 2.0 * s:
            period = 2.0 * run
            a = 2.0 * math.pi * math.pi * s * s / (period * period)
            w = 2.0 * math.pi * (mu - x0) / period
            acc = 0.0
            n = 1
            while n <= 7:
                f = math.exp(-a * n * n)
                if f < 1e-30:
                    break
                acc += f / n * math.sin(n * w)
                n += 2
            p1 = 0.5 + 2.0 / math.pi * acc
            p0 = 0.5 - 2.0 / math.pi * acc
        else:
            p0 = 0.0
            p1 = 0.0
            r = int(math.floor((w_lo - x0) / run))
            left = w_lo
            c_left = c_lo
            while left < w_hi:
                edge = x0 + (r + 1) * run
                if edge >= w_hi:
                    right, c_right = w_hi, c_hi
                else:
                    right, c_right = edge, _phi((edge - mu) / s)
                if (r & 1) == 0:
                    p1 += c_right - c_left
                else:
                    p0 += c_right - c_left
                left, c_left = right, c_right
                r += 1
        out[i, col] = _llr(p0, p1, clip)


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
def _edge(b, sign, mu, s):
    """The normal CDF term of boundary ``b`` in :func:`_side_mass` (so that neighbouring
    runs, which share a boundary, evaluate it once: the same numbers, half the erfc)."""
    if sign > 0:
        return _phi((b - mu) / s)
    return _phi((-b - mu) / s)


@jit
def _runs_exact(u_lo, u_hi, run, a_lo, a_hi, sign, mu, s):
    """Masses (bit 0, bit 1) over the runs of ``run`` patterns between two float32 patterns."""
    p0 = 0.0
    p1 = 0.0
    prev_b = math.nan  # the last run's upper boundary and its CDF term
    prev_e = 0.0
    for r in range(u_lo // run, u_hi // run + 1):
        v_lo = max(_f32_of(r * run), a_lo)
        top_u = (r + 1) * run
        v_hi = min(_f32_of(top_u) if top_u <= _F32_MAX_BITS else 3.5e38, a_hi)
        if v_hi <= v_lo:
            continue
        e_lo = prev_e if v_lo == prev_b else _edge(v_lo, sign, mu, s)
        e_hi = _edge(v_hi, sign, mu, s)
        prev_b, prev_e = v_hi, e_hi
        m = e_hi - e_lo if sign > 0 else e_lo - e_hi  # = _side_mass(v_lo, v_hi, ...)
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
        prev_b = math.nan  # the last run's upper boundary and its CDF term (see _edge)
        prev_e = 0.0
        for i in range(n_runs):
            r = r_first + i
            v_lo = max(_f32_of(r * run), lo)
            v_hi = min(_f32_of((r + 1) * run) if (r + 1) * run <= _F32_MAX_BITS else 3.5e38, hi)
            if v_hi > v_lo:
                e_lo = prev_e if v_lo == prev_b else _edge(v_lo, sign, mu, s)
                e_hi = _edge(v_hi, sign, mu, s)
                prev_b, prev_e = v_hi, e_hi
                run_mass[i] = e_hi - e_lo if sign > 0 else e_lo - e_hi
            else:
                run_mass[i] = 0.0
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
def _code_of(v, is_float32, lo, hi, step, f32):
    """The integer code of value ``v`` (Gray code of fixed point, or the float32 pattern);
    ``f32`` is a 1-element float32 scratch array. Matches ``Quantizer.to_codes``."""
    if is_float32:
        f32[0] = v
        return np.uint32(f32.view(np.uint32)[0])
    if v != v:  # NaN (only a forged packet's): code 0, as numpy's cast gives
        return np.uint32(0)
    q = np.uint32(np.rint((min(max(v, lo), hi) - lo) / step))
    return q ^ (q >> np.uint32(1))


@jit
def _value_of(code, is_float32, n_bits, lo, step, u32):
    """Inverse of :func:`_code_of` (``u32``: a 1-element uint32 scratch array). Matches
    ``Quantizer.from_codes``."""
    if is_float32:
        u32[0] = code
        return np.float64(u32.view(np.float32)[0])
    q = np.uint32(code)
    shift = 1
    while shift < n_bits:  # Gray -> binary: prefix XOR
        q ^= q >> np.uint32(shift)
        shift <<= 1
    return lo + np.float64(q) * step


@jit
def _pack_values(keys, is_rot, quant, raw, bits):
    """Key values ``(K, 3)`` -> wire bytes ``raw (K, B)`` (each value's bits MSB first, the
    three values back to back, zero padded) and the first ``bits.shape[1]`` of those bits.
    ``quant`` rows (translation, rotation): is_float32, n_bits, lo, hi, step."""
    f32 = np.empty(1, dtype=np.float32)
    n_key = bits.shape[1]
    for i in range(keys.shape[0]):
        qi = 1 if is_rot[i] else 0
        is_f, nb = quant[qi, 0] != 0.0, int(quant[qi, 1])
        lo, hi, step = quant[qi, 2], quant[qi, 3], quant[qi, 4]
        raw[i] = 0
        bits[i] = 0
        for a in range(3):
            code = _code_of(keys[i, a], is_f, lo, hi, step, f32)
            for b in range(nb):
                p = a * nb + b
                bit = (code >> np.uint32(nb - 1 - b)) & np.uint32(1)
                if bit:
                    raw[i, p >> 3] |= np.uint8(0x80 >> (p & 7))
                    if p < n_key:
                        bits[i, p] = 1


@jit
def _unpack_values(raw, is_rot, quant, out):
    """Inverse of :func:`_pack_values`: wire bytes ``raw (N, B)`` of keys whose kinds are
    ``is_rot (N,)`` -> values ``out (N, 3)``."""
    u32 = np.empty(1, dtype=np.uint32)
    for i in range(raw.shape[0]):
        qi = 1 if is_rot[i] else 0
        is_f, nb = quant[qi, 0] != 0.0, int(quant[qi, 1])
        lo, step = quant[qi, 2], quant[qi, 4]
        for a in range(3):
            code = np.uint32(0)
            for b in range(nb):
                p = a * nb + b
                bit = (raw[i, p >> 3] >> (7 - (p & 7))) & 1
                code = (code << np.uint32(1)) | np.uint32(bit)
            out[i, a] = _value_of(code, is_f, nb, lo, step, u32)


@jit
def _bad_llr_inputs(x, s):
    """0 if every ``x`` is finite and every ``s`` finite and >= 0; else 1 (x) or 2 (s)."""
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return 1
    for i in range(s.shape[0]):
        if not 0.0 <= s[i] < math.inf:
            return 2
    return 0


@jit
def _values_of_bits(bits, is_float32, n_bits, lo, step, out):
    """``bits (N, n * n_bits)`` (0/1, MSB first per value) -> values ``out (N, n)``; matches
    the numpy path of ``Quantizer.from_bits`` for bits that are 0 or 1."""
    u32 = np.empty(1, dtype=np.uint32)
    for i in range(bits.shape[0]):
        for a in range(out.shape[1]):
            code = np.uint32(0)
            for b in range(n_bits):
                code = (code << np.uint32(1)) | np.uint32(bits[i, a * n_bits + b] & 1)
            out[i, a] = _value_of(code, is_float32, n_bits, lo, step, u32)
