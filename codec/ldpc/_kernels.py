"""Numba kernels for syndrome coding. Private: arrays and scalars in, arrays out.

The Tanner graph is given twice, as flat index arrays (CSR):

* by check: ``chk_ptr (m+1,)``, ``chk_var (E,)``: the variables of check ``c`` are
  ``chk_var[chk_ptr[c]:chk_ptr[c+1]]``; edge ``e`` is the position in this array;
* by variable: ``var_ptr (k+1,)``, ``var_chk (E,)``: the checks of variable ``v`` are
  ``var_chk[var_ptr[v]:var_ptr[v+1]]``.

The decoder's index arrays are ``uint32``: numba then indexes without the negative-index
wrap-around test, which costs as much as the min-sum arithmetic itself (5.5 against 3.0 ns
per edge and iteration measured on the bench's H). ``_syndrome`` takes any integer type.

Bits are ``uint8`` 0/1. LLRs are ``log P(0) / P(1)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.cpython.unsafe.numbers import trailing_zeros

from .._jit import jit

METHOD_NORMALISED_MIN_SUM = 0
METHOD_OFFSET_MIN_SUM = 1
METHOD_SUM_PRODUCT = 2
_LLR_CAP = 60.0
_FLOAT_MAX = 1.7976931348623157e308
BAD_SYNDROME = 1  # _decode_batch's return codes
BAD_LLR = 2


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
def _parities(chk_ptr, chk_var, hard, zb, par):
    """``par[c] = 1`` where check ``c``'s parity on ``hard`` differs from ``zb``; returns the
    count."""
    m = chk_ptr.shape[0] - 1
    n = 0
    for c in range(m):
        acc = zb[c]
        for e in range(chk_ptr[c], chk_ptr[c + 1]):
            acc ^= hard[chk_var[e]]
        par[c] = acc
        n += acc
    return n


@jit
def _flip(v, var_ptr, var_chk, par, n_bad):
    """Variable ``v``'s hard decision changed: toggle its checks' parities; returns ``n_bad``."""
    for j in range(var_ptr[v], var_ptr[v + 1]):
        c = var_chk[j]
        n_bad += 1 - 2 * np.int64(par[c])
        par[c] ^= 1
    return n_bad


@jit
def _bp_block(
    chk_ptr,
    chk_var,
    var_ptr,
    var_chk,
    llr,
    zb,
    max_iter,
    method,
    param,
    patience,
    post,
    c2v,
    q,
    par,
    hard,
):
    """Belief propagation with the syndrome fixed, layered (check-serial) schedule, one block.

    The check-to-variable message of check ``c`` is negated when ``zb[c] = 1``, so the decoder
    searches for ``x`` with ``H x = z`` closest to the prior ``llr``. Checks are processed one
    after another and each updates the posteriors at once (a layered schedule converges in
    about half the iterations of flooding).

    Early stop: the parity of every check on the current hard decision is kept up to date
    (``par``, and their count of unsatisfied ones), toggled only when a posterior changes
    sign, so the test "does the hard decision satisfy the syndrome" costs nothing per
    iteration and the block stops at the first check update after which it holds, even in
    the middle of an iteration. The prior's own hard decision is tested first (0 iterations
    when it already fits). With ``patience > 0`` a block whose count of unsatisfied checks has
    not improved for ``patience`` iterations is given up early: on an erasure-like prior BP
    stalls, and the OSD fallback is the one that will solve it.

    ``post (k,)``, ``c2v (E,)``, ``q (E,)``, ``par (m,)`` are the caller's workspace (nothing
    is allocated here); ``hard (k,)`` receives the hard decision. Returns
    ``(iterations, ok)``; ``iterations`` counts the one the block stopped in.

    The min-sum check update has no data-dependent branch (``min``/``max`` and selects): the
    signs and minima of BP messages are close to random, and a mispredicted branch per edge
    cost more than the arithmetic.
    """
    k = llr.shape[0]
    m = chk_ptr.shape[0] - 1
    for v in range(k):
        post[v] = llr[v]
        hard[v] = llr[v] < 0.0
    for e in range(chk_var.shape[0]):
        c2v[e] = 0.0
    n_bad = _parities(chk_ptr, chk_var, hard, zb, par)
    best = n_bad
    since_best = 0
    it = 0
    while n_bad and it < max_iter:
        it += 1
        for c in range(m):
            start, stop = chk_ptr[c], chk_ptr[c + 1]
            if method == METHOD_SUM_PRODUCT:
                prod = -1.0 if zb[c] else 1.0
                for e in range(start, stop):
                    t = math.tanh(0.5 * max(-_LLR_CAP, min(_LLR_CAP, post[chk_var[e]] - c2v[e])))
                    if t == 0.0:
                        t = 1e-300
                    q[e] = t  # tanh(q / 2)
                    prod *= t
                for e in range(start, stop):
                    r = max(-0.999999999999, min(0.999999999999, prod / q[e]))
                    c2v[e] = 2.0 * math.atanh(r)
                    v = chk_var[e]
                    p = 2.0 * math.atanh(max(-0.999999999999, min(0.999999999999, q[e]))) + c2v[e]
                    post[v] = p
                    if (p < 0.0) != hard[v]:
                        hard[v] ^= 1
                        n_bad = _flip(v, var_ptr, var_chk, par, n_bad)
            else:
                # two smallest magnitudes, the first edge of the smallest, and the parity of
                # the negative messages (the syndrome bit included), in two interleaved
                # chains (even and odd edges) merged at the end: half the dependency
                # latency. Exact: on a tie min2 = min1, so which edge is arg1 changes nothing.
                m1a = 1e300
                m2a = 1e300
                m1b = 1e300
                m2b = 1e300
                arga = start
                argb = start
                neg = zb[c] != 0
                e = start
                while e + 1 < stop:
                    qa = post[chk_var[e]] - c2v[e]
                    qb = post[chk_var[e + 1]] - c2v[e + 1]
                    q[e] = qa
                    q[e + 1] = qb
                    aa = abs(qa)
                    ab = abs(qb)
                    neg ^= (qa < 0.0) ^ (qb < 0.0)
                    arga = e if aa < m1a else arga
                    m2a = min(m2a, max(m1a, aa))
                    m1a = min(m1a, aa)
                    argb = e + 1 if ab < m1b else argb
                    m2b = min(m2b, max(m1b, ab))
                    m1b = min(m1b, ab)
                    e += 2
                if e < stop:
                    qa = post[chk_var[e]] - c2v[e]
                    q[e] = qa
                    aa = abs(qa)
                    neg ^= qa < 0.0
                    arga = e if aa < m1a else arga
                    m2a = min(m2a, max(m1a, aa))
                    m1a = min(m1a, aa)
                min2 = min(max(m1a, m1b), min(m2a, m2b))
                arg1 = argb if m1b < m1a else arga
                min1 = min(m1a, m1b)
                if method == METHOD_NORMALISED_MIN_SUM:
                    min1 *= param
                    min2 *= param
                else:
                    min1 = max(0.0, min1 - param)
                    min2 = max(0.0, min2 - param)
                for e in range(start, stop):
                    qe = q[e]
                    mag = min2 if e == arg1 else min1
                    r = -mag if neg ^ (qe < 0.0) else mag
                    c2v[e] = r
                    v = chk_var[e]
                    p = qe + r
                    post[v] = p
                    if (p < 0.0) != hard[v]:  # rare after the first iteration
                        hard[v] ^= 1
                        n_bad = _flip(v, var_ptr, var_chk, par, n_bad)
            if n_bad == 0:
                break
        if n_bad < best:
            best = n_bad
            since_best = 0
        else:
            since_best += 1
            if patience > 0 and since_best >= patience:
                break
    return it, n_bad == 0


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
def _osd0(chk_ptr, chk_var, cols, reliability, hard, z, bits_out, ws_words, ws_idx):
    """Ordered-statistics decoding, order 0, for one block; returns True on success.

    ``cols (k, W)`` holds H's columns bit-packed (check ``c`` is bit ``c % 64`` of word
    ``c // 64``). Columns are taken from least to most reliable and reduced against the basis
    found so far (incremental Gaussian elimination over GF(2), tracking which columns each
    basis vector combines); it stops as soon as the basis spans every check. The remaining
    bits keep their hard decisions and the basis columns are solved so that ``H x = z`` holds
    exactly. Fails only if ``z`` is outside H's column space.

    Workspace from :func:`_osd_workspace` (nothing is allocated here but the sort order).
    """
    k, n_words = cols.shape
    m = chk_ptr.shape[0] - 1
    order = np.argsort(reliability, kind="mergesort")  # stable: ties keep column order
    basis = ws_words[0]  # (m, W); basis t = XOR of the pivot columns in comb[t]
    comb = ws_words[1]
    v = ws_words[2, 0]
    cv = ws_words[3, 0]
    pivot_row = ws_idx[0]
    pivot_var = ws_idx[1]
    is_pivot = ws_idx[2]
    for j in range(k):
        is_pivot[j] = 0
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


_ORDER_BUCKETS = 64  # reliabilities |LLR| in [0, 32) in steps of 0.5; larger ones share the last


@jit
def _stable_order(rel, order, bounds):
    """``order`` = the stable ascending argsort of ``rel >= 0`` (what ``np.argsort(kind="stable")``
    gives), by a counting pass over monotone buckets then insertion within each bucket.

    Priors put most bits in a few buckets of equal values (erasures at 0, certain bits at
    the clip) or spread them out, and both cases cost O(k) here against ~0.8 us for numba's
    merge sort on k = 96. ``bounds (2, _ORDER_BUCKETS + 1)`` int64 workspace.
    """
    k = rel.shape[0]
    nb = _ORDER_BUCKETS
    for i in range(nb + 1):
        bounds[0, i] = 0
    for v in range(k):
        bounds[0, min(nb - 1, int(rel[v] * 2.0)) + 1] += 1
    for i in range(nb):
        bounds[0, i + 1] += bounds[0, i]
    for i in range(nb + 1):
        bounds[1, i] = bounds[0, i]  # row 0: bucket starts; row 1: next free slot
    for v in range(k):
        a = rel[v]
        b = min(nb - 1, int(a * 2.0))
        j = bounds[1, b]
        bounds[1, b] = j + 1
        lo = bounds[0, b]
        while j > lo and rel[order[j - 1]] > a:  # strictly greater: equal keys stay in order
            order[j] = order[j - 1]
            j -= 1
        order[j] = v


if getattr(numba.config, "DISABLE_JIT", 0):

    def _low_bit(x):
        """Index of the lowest set bit of a nonzero integer (the JIT-off stand-in)."""
        return (int(x) & -int(x)).bit_length() - 1

else:
    # one tzcnt instruction; a float conversion and frexp cost ~10 ns per call, which made
    # them the larger part of a 64-bit-word OSD
    _low_bit = trailing_zeros  # type: ignore[assignment]


@jit
def _osd0_w1(chk_ptr, cols, reliability, hard, z, bits_out, basis, comb, pivot_var, order, bounds):
    """:func:`_osd0` where every column fits one 64-bit word (at most 64 sparse checks).

    Same pivot columns, same answer, in registers. The basis is indexed by pivot row: the
    vector stored at row ``p`` has ``p`` as its lowest set bit, so a column is reduced by
    XORing the vector of its lowest pivot-row bit until none is left (an XOR only adds bits
    above the one it clears), and a new vector is stored without touching the others: a few
    XORs per column instead of a test per basis vector. ``cols (k,)`` are the packed columns;
    ``basis``, ``comb`` ``(>= m,)`` uint64, ``pivot_var``, ``order`` ``(>= k,)`` int64 and
    ``bounds`` (see :func:`_stable_order`) are workspace.
    """
    k = cols.shape[0]
    m = chk_ptr.shape[0] - 1
    _stable_order(reliability, order, bounds)  # stable: ties keep column order
    one = np.uint64(1)
    zero = np.uint64(0)
    pivots = zero  # mask of the pivot rows
    rank = 0
    for idx in range(k):
        if rank == m:
            break
        j = order[idx]
        v = cols[j]
        cv = one << np.uint64(rank)  # comb[p] bit t: the vector at row p includes pivot t
        w = v & pivots
        while w:
            p = _low_bit(w)
            v ^= basis[p]
            cv ^= comb[p]
            w = v & pivots
        if v == zero:
            continue  # dependent on the columns already chosen
        p = _low_bit(v)
        basis[p] = v
        comb[p] = cv
        pivots |= one << np.uint64(p)
        pivot_var[rank] = j
        rank += 1
    # syndrome left for the pivot columns once every other bit keeps its hard decision
    s = zero
    for c in range(m):
        s |= np.uint64(z[c]) << np.uint64(c)
    for j in range(k):
        s ^= cols[j] * np.uint64(hard[j])  # branch-free select
    for t in range(rank):
        j = pivot_var[t]
        s ^= cols[j] * np.uint64(hard[j])  # back out: the pivot bits are solved for
    acc = zero
    w = s & pivots
    while w:
        p = _low_bit(w)
        s ^= basis[p]
        acc ^= comb[p]
        w = s & pivots
    if s != zero:
        return False
    for j in range(k):
        bits_out[j] = hard[j]
    for t in range(rank):
        bits_out[pivot_var[t]] = (acc >> np.uint64(t)) & one
    return True


@jit
def _osd_workspace(m, k, n_words):
    """Arrays :func:`_osd0` and :func:`_osd0_w1` work in: ``(4, max(m, 1), W)`` uint64 and
    ``(5, max(m, k, _ORDER_BUCKETS + 1))`` int64 (rows 3 and 4: :func:`_stable_order`'s)."""
    return (
        np.zeros((4, max(m, 1), n_words), dtype=np.uint64),
        np.zeros((5, max(m, k, _ORDER_BUCKETS + 1)), dtype=np.int64),
    )


@jit
def _osd(chk_ptr, chk_var, cols, rel, hard, zs, bits, ws_words, ws_idx):
    """OSD-0 by the one-word path where the columns fit a word, else the general one."""
    if cols.shape[1] == 1:
        return _osd0_w1(
            chk_ptr,
            cols[:, 0],
            rel,
            hard,
            zs,
            bits,
            ws_words[0, :, 0],
            ws_words[1, :, 0],
            ws_idx[0],
            ws_idx[1],
            ws_idx[3:],
        )
    return _osd0(chk_ptr, chk_var, cols, rel, hard, zs, bits, ws_words, ws_idx)


@jit
def _decode_batch(
    chk_ptr,
    chk_var,
    var_ptr,
    var_chk,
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
    values of :class:`codec.ldpc.code.Status` (0 BP, 1 OSD, 2 failed, 3 rejected). Every
    workspace is allocated once per call, not per block.

    The inputs are checked here, before any block is decoded (a numpy pass in the wrapper
    cost more than the decode of a small batch): returns 0, or :data:`BAD_SYNDROME` when a
    ``z`` value is not 0/1, or :data:`BAD_LLR` when an LLR is not finite (in that order).
    """
    b_count, k = llr.shape
    for b in range(b_count):
        for c in range(z.shape[1]):
            if z[b, c] > 1:
                return BAD_SYNDROME
    for b in range(b_count):
        for v in range(k):
            if not abs(llr[b, v]) <= _FLOAT_MAX:  # NaN fails every comparison
                return BAD_LLR
    m_sparse = chk_ptr.shape[0] - 1
    n_check = dense_ptr.shape[0] - 1
    n_edges = chk_var.shape[0]
    post = np.empty(k)
    c2v = np.empty(n_edges)
    q = np.empty(n_edges)
    par = np.empty(max(m_sparse, 1), dtype=np.uint8)
    rel = np.empty(k)
    hard = np.empty(k, dtype=np.uint8)
    osd_bits = np.empty(k, dtype=np.uint8)
    ws_words, ws_idx = _osd_workspace(m_sparse, k, cols.shape[1])
    for b in range(b_count):
        zs = z[b, :m_sparse]
        bits = bits_out[b]
        unsure = 0
        for v in range(k):
            a = abs(llr[b, v])
            rel[v] = a
            hard[v] = llr[b, v] < 0.0
            unsure += a < 1.0
        status_out[b] = 2
        iters_out[b] = 0
        # Erasure-like prior (fewer unsure bits than checks): OSD-0 alone solves it exactly
        # and costs less than BP iterations that would stall; BP runs only if it fails.
        # Only where the elimination fits one 64-bit word per column (m <= 64): there it
        # costs a microsecond or two, less than the BP iterations an erasure-like prior
        # stalls in; a longer syndrome (the paper's m = k = 96) lets BP converge quickly.
        tried = (
            use_osd
            and osd_first_margin >= 0
            and cols.shape[1] == 1
            and unsure + osd_first_margin <= m_sparse
        )
        first_ok = False
        if tried:
            first_ok = _osd(chk_ptr, chk_var, cols, rel, hard, zs, bits, ws_words, ws_idx)
            if first_ok:
                if _check_rows_ok(dense_ptr, dense_var, bits, z[b], m_sparse, n_check):
                    status_out[b] = 1
                    continue
                for v in range(k):  # the fallback below would find this answer again
                    osd_bits[v] = bits[v]
        it, ok = _bp_block(
            chk_ptr,
            chk_var,
            var_ptr,
            var_chk,
            llr[b],
            zs,
            max_iter,
            method,
            param,
            patience,
            post,
            c2v,
            q,
            par,
            bits,
        )
        iters_out[b] = it
        if ok:
            status_out[b] = 0
        elif tried:  # OSD-0 ran already, on the same prior: its answer (or failure) stands
            if first_ok:
                for v in range(k):
                    bits[v] = osd_bits[v]
                status_out[b] = 1
        elif use_osd and _osd(chk_ptr, chk_var, cols, rel, hard, zs, bits, ws_words, ws_idx):
            status_out[b] = 1
        if status_out[b] <= 1 and not _check_rows_ok(
            dense_ptr, dense_var, bits, z[b], m_sparse, n_check
        ):
            status_out[b] = 3
    return 0


@jit
def _check_rows_ok(dense_ptr, dense_var, bits, zb, m_sparse, n_check):
    for c in range(n_check):
        acc = 0
        for e in range(dense_ptr[c], dense_ptr[c + 1]):
            acc ^= bits[dense_var[e]]
        if acc != zb[m_sparse + c]:
            return False
    return True
