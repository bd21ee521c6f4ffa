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
