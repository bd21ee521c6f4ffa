"""Numba kernels of the joint ML syndrome decoder. Private: arrays and scalars in, results
written into the ``*_out`` arrays. :class:`codec.ldpc.ml.MlDecoder` checks the inputs.

Per set of slices (a bit mask; every set is solved once, when the code is built, by
:func:`_build_tables`): a map from the stacked syndromes to one key that has them (``G``),
the stacked rows' rank, and a basis of their null space (``N``). Per key: the key ``x0`` of
its syndromes, a check that ``x0`` has them all (else they contradict each other), then,
if bits stay free, the coset ``x0 + span(N)`` is searched: ``N`` is reduced on the bits the
estimate is surest of (so those are the coset's free coordinates), the candidate that agrees
with the estimate's hard decision on them is the start, and every set of them flipped whose
prior cost (the sum of their ``|llr|``) is at most ``cost_max`` is a candidate, each scored by
the log-likelihood of its three decoded values under the estimate (Gaussian, or Student-t
with ``nu`` degrees of freedom), times the likelihood of its distances to the key's anchors
(known joints a rigid bone away: the skeleton's bone lengths as side information). The best
candidate's posterior is its likelihood over the sum over the candidates enumerated.

Rows and keys are bit-packed: bit ``p`` of a key is bit ``p % 64`` of word ``p // 64``, in the
order of :attr:`codec.ldpc.mother.RateCompatibleCode.perm` (each value LSB first, so that
its code is a shift and a mask).
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import jit

EXACT = 0  # the slices leave no bit free: the key is exact
ML = 1  # bits were free; the best candidate's posterior passed the threshold
AMBIGUOUS = 2  # posterior under the threshold, or more plausible candidates than allowed
NO_ESTIMATE = 3  # bits are free and there is no estimate to choose among them
INCONSISTENT = 4  # the syndromes contradict each other (no key has them all)
IMPLAUSIBLE = 5  # the best candidate lies further than z_max sigmas from the estimate
SKIPPED = 6  # not tried: the call's budget could not pay for its worst case

_ONE = np.uint64(1)


@jit
def _bit(x, j):
    return (x[j >> 6] >> np.uint64(j & 63)) & _ONE


@jit
def _field(x, lo, n):
    """Bits ``lo .. lo + n - 1`` of the packed key ``x`` (``n <= 32``), ``lo`` the LSB."""
    w = lo >> 6
    sh = lo & 63
    v = x[w] >> np.uint64(sh)
    if sh + n > 64:
        v |= x[w + 1] << np.uint64(64 - sh)
    return v & ((_ONE << np.uint64(n)) - _ONE)


@jit
def _parity(w):
    w ^= w >> np.uint64(32)
    w ^= w >> np.uint64(16)
    w ^= w >> np.uint64(8)
    w ^= w >> np.uint64(4)
    w ^= w >> np.uint64(2)
    w ^= w >> np.uint64(1)
    return w & _ONE


@jit
def _log_density(d, nu):
    if nu <= 0.0:
        return -0.5 * d * d
    return -0.5 * (nu + 1.0) * math.log1p(d * d / nu)


@jit
def _score(
    x,
    vbits,
    is_float,
    est,
    sig,
    lo,
    step,
    period,
    nu,
    anc,
    alen,
    n_anc,
    bone_sd,
    vals,
    buf_u,
    buf_f,
):
    """Log-likelihood of key ``x``'s three values, and the largest ``|error| / sigma``.

    With ``n_anc`` anchors (known joints at a rigid distance ``alen`` from this one: its
    parent or a child), each adds the likelihood of the candidate's distance to it, with
    spread ``bone_sd``."""
    total = 0.0
    worst = 0.0
    for v in range(3):
        code = _field(x, v * vbits, vbits)
        if is_float:
            e = int((code >> np.uint64(23)) & np.uint64(0xFF))
            if e == 255:  # NaN or infinity: no value at all
                return -np.inf, np.inf
            buf_u[0] = np.uint32(code)
            vals[v] = float(buf_f[0])
            d = (vals[v] - est[v]) / sig[v]
            # the probability of a float32 pattern is the density times its ulp
            total += _log_density(d, nu) + (max(e, 1) - 150) * math.log(2.0) - math.log(sig[v])
        else:
            q = code
            shift = np.uint64(1)
            while shift < np.uint64(vbits):  # Gray -> binary
                q ^= q >> shift
                shift <<= _ONE
            vals[v] = lo + float(q) * step
            dd = float(q) - (est[v] - lo) / step
            if period > 0.0:
                dd -= period * math.floor(dd / period + 0.5)
            d = dd * step / sig[v]
            total += _log_density(d, nu)
        worst = max(worst, abs(d))
    for a in range(n_anc):
        dx = vals[0] - anc[a, 0]
        dy = vals[1] - anc[a, 1]
        dz = vals[2] - anc[a, 2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        total += _log_density((dist - alen[a]) / bone_sd, nu)
    return total, worst


@jit
def _slice_mask(have, b, max_slices):
    """The slices of key ``b`` that are stacked: the first ``max_slices`` that arrived."""
    mask = 0
    used = 0
    for i in range(have.shape[0]):
        if have[i, b] and used < max_slices:
            mask |= 1 << i
            used += 1
    return mask


@jit
def _particular(rows, m, g_table, red, b, mask, x):
    """Write into ``x`` the key of stacked set ``mask`` whose syndromes are key ``b``'s
    (``red[i, b]``); returns whether it has them all (else they contradict each other)."""
    x[0] = 0
    x[1] = 0
    r = 0
    n_slices = red.shape[0]
    for i in range(n_slices):
        if (mask >> i) & 1:
            for t in range(m):
                if (red[i, b, t >> 3] >> (7 - (t & 7))) & 1:
                    x[0] ^= g_table[mask, r, 0]
                    x[1] ^= g_table[mask, r, 1]
                r += 1
    for i in range(n_slices):
        if (mask >> i) & 1:
            for t in range(m):
                row = i * m + t
                par = _parity(rows[row, 0] & x[0]) ^ _parity(rows[row, 1] & x[1])
                if par != np.uint64((red[i, b, t >> 3] >> (7 - (t & 7))) & 1):
                    return False
    return True


@jit
def _load_basis(null_table, mask, f, basis):
    """The first ``f`` rows of ``basis``: the null space of stacked set ``mask`` (none
    stacked: the unit vectors)."""
    for t in range(f):
        if mask:
            basis[t, 0] = null_table[mask, t, 0]
            basis[t, 1] = null_table[mask, t, 1]
        else:
            basis[t, 0] = 0
            basis[t, 1] = 0
            basis[t, t >> 6] = _ONE << np.uint64(t & 63)


@jit
def _keep_top(o, s, x, vals, top_x, top_v, top_s, top_n):
    """Keep candidate ``x`` (values ``vals``, score ``s``) among key ``o``'s best
    ``top_s.shape[1]`` so far, sorted best first."""
    cap = top_s.shape[1]
    if cap == 0 or s == -np.inf:
        return
    n = top_n[o]
    if n == cap and s <= top_s[o, n - 1]:
        return
    p = n if n < cap else cap - 1
    while p > 0 and top_s[o, p - 1] < s:
        top_s[o, p] = top_s[o, p - 1]
        top_x[o, p, 0] = top_x[o, p - 1, 0]
        top_x[o, p, 1] = top_x[o, p - 1, 1]
        for a in range(3):
            top_v[o, p, a] = top_v[o, p - 1, a]
        p -= 1
    top_s[o, p] = s
    top_x[o, p, 0] = x[0]
    top_x[o, p, 1] = x[1]
    for a in range(3):
        top_v[o, p, a] = vals[a]
    if n < cap:
        top_n[o] = n + 1


@jit
def _popcount(v):
    n = 0
    while v:
        v &= v - 1
        n += 1
    return n


@jit
def _reduce(a, r, cols, tr, tw, piv):
    """Gauss-Jordan elimination over GF(2) of the first ``r`` rows of ``a (., 2)`` (96-bit
    rows in two words), visiting the columns in the order ``cols``; the first ``tw`` words of
    each row of ``tr`` follow the row operations (which original rows each row combines).
    Writes each pivot row's column into ``piv`` and returns the rank."""
    rank = 0
    for oi in range(cols.shape[0]):
        if rank == r:
            break
        c = cols[oi]
        w, sh = c >> 6, np.uint64(c & 63)
        p = -1
        for i in range(rank, r):
            if (a[i, w] >> sh) & _ONE:
                p = i
                break
        if p < 0:
            continue
        for q in range(2):
            tmp = a[p, q]
            a[p, q] = a[rank, q]
            a[rank, q] = tmp
        for q in range(tw):
            tmp = tr[p, q]
            tr[p, q] = tr[rank, q]
            tr[rank, q] = tmp
        for i in range(r):
            if i != rank and (a[i, w] >> sh) & _ONE:
                a[i, 0] ^= a[rank, 0]
                a[i, 1] ^= a[rank, 1]
                for q in range(tw):
                    tr[i, q] ^= tr[rank, q]
        piv[rank] = c
        rank += 1
    return rank


@jit
def _build_tables(rows, m, n, max_slices, g_out, rank_out, null_out):
    """For every set of at most ``max_slices`` slices (mask ``s``): ``g_out[s, r]``, the key
    bits a 1 in stacked syndrome bit ``r`` contributes to a solution; ``rank_out[s]``; and
    ``null_out[s, :k - rank]``, a null-space basis of the stacked rows."""
    k = null_out.shape[1]
    r_max = g_out.shape[1]
    tw = (r_max + 63) // 64
    a = np.zeros((r_max, 2), dtype=np.uint64)
    tr = np.zeros((r_max, tw), dtype=np.uint64)  # which stacked rows each row combines
    pivot_col = np.zeros(r_max, dtype=np.int64)
    is_pivot = np.zeros(k, dtype=np.bool_)
    cols = np.arange(k)  # natural column order: the pivots are the lowest bits they can be
    for s in range(1, 1 << n):
        if _popcount(s) > max_slices:
            continue
        r = 0
        for i in range(n):
            if (s >> i) & 1:
                for t in range(m):
                    a[r, 0] = rows[i * m + t, 0]
                    a[r, 1] = rows[i * m + t, 1]
                    for q in range(tw):
                        tr[r, q] = 0
                    tr[r, r >> 6] = _ONE << np.uint64(r & 63)
                    r += 1
        rank = _reduce(a, r, cols, tr, tw, pivot_col)
        is_pivot[:] = False
        for i in range(rank):
            is_pivot[pivot_col[i]] = True
        rank_out[s] = rank
        # x[pivot_col[i]] = (row combination tr[i]) . z, the free bits at 0
        for j in range(r):
            g_out[s, j, 0] = 0
            g_out[s, j, 1] = 0
            for i in range(rank):
                if (tr[i, j >> 6] >> np.uint64(j & 63)) & _ONE:
                    c = pivot_col[i]
                    g_out[s, j, c >> 6] |= _ONE << np.uint64(c & 63)
        f = 0
        for c in range(k):
            if is_pivot[c]:
                continue
            null_out[s, f, 0] = 0
            null_out[s, f, 1] = 0
            null_out[s, f, c >> 6] |= _ONE << np.uint64(c & 63)
            w, sh = c >> 6, np.uint64(c & 63)
            for i in range(rank):
                if (a[i, w] >> sh) & _ONE:
                    pc = pivot_col[i]
                    null_out[s, f, pc >> 6] |= _ONE << np.uint64(pc & 63)
            f += 1


@jit
def _ml_decode_batch(
    rows,
    m,
    g_table,
    rank_table,
    null_table,
    have,
    red,
    sel,
    keyq,
    llr,
    est,
    sigma,
    lo,
    step,
    period,
    vbits,
    is_float,
    usable,
    anchors,
    anchor_len,
    n_anchor,
    bone_sd,
    max_slices,
    cost_max,
    max_cand,
    nu,
    p_accept,
    z_max,
    budget_us,
    key_us,
    candidate_us,
    bits_out,
    status_out,
    post_out,
    free_out,
    cand_out,
    spent_out,
):
    """Decode the keys ``b = sel[o]`` (output row ``o``) of a batch from the slices
    ``have[:, b]`` marks (``red[i, b]``: slice ``i``'s ``m`` syndrome bits, packed MSB first;
    the first ``max_slices`` of them are used) and the estimate ``llr[b]``, ``est[b]``,
    ``sigma[b]`` (``usable[b]``), with the quantiser ``lo``, ``step``, ``period`` of entry
    ``keyq[b]`` and the anchors ``anchors[o]``; see the module docstring.

    Each key costs ``key_us`` plus ``candidate_us`` a candidate scored (a time model, so the
    spend is the same on any machine); a key is tried only if ``budget_us`` still pays for
    its worst case (``max_cand + 1`` candidates where bits are free and it has an
    estimate), else it is SKIPPED, so the call never spends more than the budget and a
    key tried is decoded as it would be without one. ``spent_out[0]``: what it spent."""
    n_keys = sel.shape[0]
    k = llr.shape[1]
    basis = np.zeros((k, 2), dtype=np.uint64)
    piv = np.zeros(k, dtype=np.int64)
    no_track = np.zeros((1, 1), dtype=np.uint64)  # the null space's reduction tracks nothing
    cost = np.zeros(k)
    pick = np.zeros(k + 1, dtype=np.int64)
    x = np.zeros(2, dtype=np.uint64)
    best_x = np.zeros(2, dtype=np.uint64)
    buf_u = np.zeros(1, dtype=np.uint32)
    buf_f = buf_u.view(np.float32)
    vals = np.zeros(3)
    spent = 0.0
    for o in range(n_keys):
        b = sel[o]
        qi = keyq[b]
        mask = _slice_mask(have, b, max_slices)
        f = k - rank_table[mask] if mask else k
        free_out[o] = f
        cand_out[o] = 0
        post_out[o] = 0.0
        need_us = key_us
        if f > 0 and usable[b]:
            need_us += candidate_us * (max_cand + 1)
        if spent + need_us > budget_us:
            status_out[o] = SKIPPED
            continue
        spent += key_us
        # one key with these syndromes, and whether it has them all
        if not _particular(rows, m, g_table, red, b, mask, x):
            status_out[o] = INCONSISTENT
            continue
        if f == 0:
            status_out[o] = EXACT
            post_out[o] = 1.0
            cand_out[o] = 1
            for j in range(k):
                bits_out[o, j] = _bit(x, j)
            continue
        if not usable[b]:
            status_out[o] = NO_ESTIMATE
            continue
        # the null space reduced on the most reliable bits: those become its coordinates
        _load_basis(null_table, mask, f, basis)
        order = np.argsort(-np.abs(llr[b]))
        rank = _reduce(basis, f, order, no_track, 0, piv)
        for t in range(rank):
            cost[t] = abs(llr[b, piv[t]])
        # start where the coordinates agree with the estimate's hard decision
        for t in range(f):
            c = piv[t]
            want = _ONE if llr[b, c] < 0.0 else np.uint64(0)
            if _bit(x, c) != want:
                x[0] ^= basis[t, 0]
                x[1] ^= basis[t, 1]
        # coordinates sorted by cost (the rows are reduced, so any order of flips works)
        srt = np.argsort(cost[:f])
        sorted_cost = cost[:f][srt]
        # depth-first over the sets of coordinates to flip, cheapest first, cost <= cost_max
        s, worst = _score(
            x,
            vbits,
            is_float,
            est[b],
            sigma[b],
            lo[qi],
            step[qi],
            period[qi],
            nu,
            anchors[o],
            anchor_len[o],
            n_anchor[o],
            bone_sd,
            vals,
            buf_u,
            buf_f,
        )
        best, best_worst, lse, count = s, worst, s, 1
        best_x[0] = x[0]
        best_x[1] = x[1]
        depth = 0
        start = 0
        acc = 0.0
        overflow = False
        while True:
            if start < f and acc + sorted_cost[start] <= cost_max:
                j = srt[start]
                pick[depth] = start
                depth += 1
                acc += sorted_cost[start]
                x[0] ^= basis[j, 0]
                x[1] ^= basis[j, 1]
                start += 1
                s, worst = _score(
                    x,
                    vbits,
                    is_float,
                    est[b],
                    sigma[b],
                    lo[qi],
                    step[qi],
                    period[qi],
                    nu,
                    anchors[o],
                    anchor_len[o],
                    n_anchor[o],
                    bone_sd,
                    vals,
                    buf_u,
                    buf_f,
                )
                count += 1
                if s > best:
                    best, best_worst = s, worst
                    best_x[0] = x[0]
                    best_x[1] = x[1]
                if s > -np.inf:
                    # log(e^lse + e^s) from the larger, whose exp(0) is exactly 1.0: the
                    # same numbers as hi + log(exp(lse - hi) + exp(s - hi)), one exp fewer
                    if s > lse:
                        lse = s + math.log(math.exp(lse - s) + 1.0)
                    else:
                        lse = lse + math.log(1.0 + math.exp(s - lse))
                if count > max_cand:
                    overflow = True
                    break
                continue
            if depth == 0:
                break
            depth -= 1
            back = pick[depth]
            acc -= sorted_cost[back]
            j = srt[back]
            x[0] ^= basis[j, 0]
            x[1] ^= basis[j, 1]
            start = back + 1
        cand_out[o] = count
        spent += candidate_us * count
        for j in range(k):
            bits_out[o, j] = _bit(best_x, j)
        if overflow or best == -np.inf:
            status_out[o] = AMBIGUOUS
            continue
        post = math.exp(best - lse)
        post_out[o] = post
        if post < p_accept:
            status_out[o] = AMBIGUOUS
        elif best_worst > z_max:
            status_out[o] = IMPLAUSIBLE
        else:
            status_out[o] = ML
    spent_out[0] = spent


@jit
def _exact_decode_ring(
    rows, m, g_table, rank_table, max_slices, perm, red, red_have, known, need, slots, key_ids,
    slot_out, key_out, bits_out,
):  # fmt: skip
    """The keys ``key_ids`` of every ring slot in ``slots`` that are not ``known`` and whose
    slices that arrived (``red_have[s, :, key]``, at least ``need`` of them) pin them down:
    each is the XOR of the precomputed solution rows (``g_table``) its syndrome bits select,
    checked against every stacked row, as :func:`_ml_decode_batch` decodes an EXACT key.
    ``red[s, i, key]``: slice ``i``'s syndromes, packed MSB first (as the wire carries them).
    Writes the slot, key and bits (key order, through ``perm``) of each exact key; returns
    ``(keys tried, keys written)``."""
    n_slices = red_have.shape[1]
    k = perm.shape[0]
    x = np.zeros(2, dtype=np.uint64)
    tried = 0
    n = 0
    for si in range(slots.shape[0]):
        s = slots[si]
        for key in key_ids:
            if known[s, key]:
                continue
            cnt = 0
            for i in range(n_slices):
                if red_have[s, i, key]:
                    cnt += 1
            if cnt < need:
                continue
            tried += 1
            mask = 0
            used = 0
            for i in range(n_slices):
                if red_have[s, i, key] and used < max_slices:
                    mask |= 1 << i
                    used += 1
            if k - rank_table[mask] != 0:
                continue
            x[0] = 0
            x[1] = 0
            r = 0
            for i in range(n_slices):
                if (mask >> i) & 1:
                    for t in range(m):
                        if (red[s, i, key, t >> 3] >> (7 - (t & 7))) & 1:
                            x[0] ^= g_table[mask, r, 0]
                            x[1] ^= g_table[mask, r, 1]
                        r += 1
            consistent = True
            for i in range(n_slices):
                if (mask >> i) & 1:
                    for t in range(m):
                        row = i * m + t
                        par = _parity(rows[row, 0] & x[0]) ^ _parity(rows[row, 1] & x[1])
                        if par != np.uint64((red[s, i, key, t >> 3] >> (7 - (t & 7))) & 1):
                            consistent = False
            if not consistent:
                continue
            slot_out[n] = s
            key_out[n] = key
            for j in range(k):
                bits_out[n, j] = _bit(x, perm[j])
            n += 1
    return tried, n


@jit
def _packed_syndromes(bits, col_bytes, out):
    """Every slice's syndromes of keys ``bits (B, k)`` (0/1, key order) into ``out (B,
    n * ceil(m / 8))``, packed MSB first as the wire carries them: the XOR of the packed
    syndromes of the key's set bits (``col_bytes[j]``: those of key bit ``j`` alone)."""
    k = bits.shape[1]
    nb = col_bytes.shape[1]
    for b in range(bits.shape[0]):
        for q in range(nb):
            out[b, q] = 0
        for j in range(k):
            if bits[b, j]:
                for q in range(nb):
                    out[b, q] ^= col_bytes[j, q]


@jit
def _coset_box_batch(
    rows,
    m,
    g_table,
    rank_table,
    null_table,
    have,
    red,
    sel,
    keyq,
    est,
    sigma,
    lo,
    step,
    vbits,
    usable,
    anchors,
    anchor_len,
    n_anchor,
    bone_sd,
    max_slices,
    nu,
    half_width,
    reach,
    max_cells,
    top_x,
    top_v,
    top_s,
    top_n,
    lse_out,
    cells_out,
):
    """Every member of key ``b = sel[o]``'s coset whose values could lie within
    ``half_width`` sigmas (and at least ``reach``) of its estimate, scored as
    ``_ml_decode_batch`` scores them (its anchors included); the best ``top_s.shape[1]``
    kept, best first, and the log of the sum over all of them (``lse_out``). Fixed-point
    keys without a wrap only (``step`` > 0).

    Where the search of ``_ml_decode_batch`` walks flips of the coset's cheapest
    coordinates (a poor estimate's truth may need a costlier one), this walks the box: the
    null space is reduced on the values' top bits first (each value's highest bits, in
    turn), so a member is fixed by those pivot bits, and the members are the products of
    each value's pivot patterns over the codes in its range (at most ``max_cells``
    members: those nearest the estimate). ``cells_out[o]``: members scored (0: not
    searched: no free bit, no estimate, inconsistent slices)."""
    k = 3 * vbits
    basis = np.zeros((k, 2), dtype=np.uint64)
    piv = np.zeros(k, dtype=np.int64)
    no_track = np.zeros((1, 1), dtype=np.uint64)
    order = np.empty(k, dtype=np.int64)
    for lev in range(vbits):  # each value's MSB, then the next bit of each, ...
        for v in range(3):
            order[lev * 3 + v] = v * vbits + vbits - 1 - lev
    x0 = np.zeros(2, dtype=np.uint64)
    x = np.zeros(2, dtype=np.uint64)
    buf_u = np.zeros(1, dtype=np.uint32)
    buf_f = buf_u.view(np.float32)
    vals = np.zeros(3)
    seen = np.zeros(1 << vbits, dtype=np.bool_)
    pats = np.zeros((3, max_cells), dtype=np.int64)
    n_pat = np.zeros(3, dtype=np.int64)
    which = np.zeros(k, dtype=np.int64)  # pivot t: its value and its bit in the pattern
    slot = np.zeros(k, dtype=np.int64)
    cnt_v = np.zeros(3, dtype=np.int64)
    idx = np.zeros(3, dtype=np.int64)
    for o in range(sel.shape[0]):
        b = sel[o]
        qi = keyq[b]
        top_n[o] = 0
        lse_out[o] = -np.inf
        cells_out[o] = 0
        mask = _slice_mask(have, b, max_slices)
        f = k - rank_table[mask] if mask else k
        if f == 0 or not usable[b] or step[qi] <= 0.0:
            continue
        if not _particular(rows, m, g_table, red, b, mask, x0):
            continue
        _load_basis(null_table, mask, f, basis)
        rank = _reduce(basis, f, order, no_track, 0, piv)
        for v in range(3):
            cnt_v[v] = 0
        for t in range(rank):
            v = piv[t] // vbits
            which[t] = v
            slot[t] = cnt_v[v]
            cnt_v[v] += 1
        # each value's pivot patterns over the codes in its range, nearest the estimate
        # first (a pattern is constant over aligned runs of 2^(its lowest pivot bit) codes:
        # one visit a run); where their product is over max_cells, each value's farthest
        # patterns go first, the value with the most patterns first
        total = 1
        for v in range(3):
            n_pat[v] = 0
            low = vbits
            for t in range(rank):
                if which[t] == v:
                    low = min(low, piv[t] - v * vbits)
            w = max(half_width * sigma[b, v], reach)
            q_lo = int(math.floor((est[b, v] - w - lo[qi]) / step[qi]))
            q_hi = int(math.ceil((est[b, v] + w - lo[qi]) / step[qi]))
            q_mid = int(math.floor((est[b, v] - lo[qi]) / step[qi] + 0.5))
            top_q = (1 << vbits) - 1
            q_lo, q_hi = max(0, q_lo), min(top_q, q_hi)
            q_mid = min(max(q_mid, q_lo), q_hi)
            if q_hi < q_lo:
                total = 0
                break
            r_lo, r_hi, r_mid = q_lo >> low, q_hi >> low, q_mid >> low
            # (at most 8 runs a pattern kept: a low pivot bit repeats its patterns)
            for j in range(min(2 * (r_hi - r_lo) + 1, 8 * max_cells)):
                run = r_mid + (j + 1) // 2 if j % 2 else r_mid - j // 2
                if run < r_lo or run > r_hi:
                    continue
                q = run << low
                g = q ^ (q >> 1)
                pat = 0
                for t in range(rank):
                    if which[t] == v and (g >> (piv[t] - v * vbits)) & 1:
                        pat |= 1 << slot[t]
                if not seen[pat]:
                    if n_pat[v] == max_cells:
                        break
                    seen[pat] = True
                    pats[v, n_pat[v]] = pat
                    n_pat[v] += 1
            for i in range(n_pat[v]):
                seen[pats[v, i]] = False
        if total == 0:
            continue
        while n_pat[0] * n_pat[1] * n_pat[2] > max_cells:
            v = 0
            for u in range(1, 3):
                if n_pat[u] > n_pat[v]:
                    v = u
            n_pat[v] -= 1
        total = n_pat[0] * n_pat[1] * n_pat[2]
        lse = -np.inf
        for v in range(3):
            idx[v] = 0
        for _c in range(total):
            x[0] = x0[0]
            x[1] = x0[1]
            for t in range(rank):
                v = which[t]
                want = (pats[v, idx[v]] >> slot[t]) & 1
                if ((x[piv[t] >> 6] >> np.uint64(piv[t] & 63)) & _ONE) != np.uint64(want):
                    x[0] ^= basis[t, 0]
                    x[1] ^= basis[t, 1]
            s, _ = _score(
                x, vbits, False, est[b], sigma[b], lo[qi], step[qi], 0.0, nu, anchors[o],
                anchor_len[o], n_anchor[o], bone_sd, vals, buf_u, buf_f,
            )  # fmt: skip
            if s > -np.inf:
                lse = _lse_pair(lse, s)
                _keep_top(o, s, x, vals, top_x, top_v, top_s, top_n)
            for v in range(3):  # the next product of patterns
                idx[v] += 1
                if idx[v] < n_pat[v]:
                    break
                idx[v] = 0
        lse_out[o] = lse
        cells_out[o] = total


@jit
def _lse_pair(a, b):
    """log(e^a + e^b), a possibly -inf."""
    if a == -np.inf:
        return b
    if a > b:
        return a + math.log1p(math.exp(b - a))
    return b + math.log1p(math.exp(a - b))
