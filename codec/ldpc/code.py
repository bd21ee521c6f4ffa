"""Parity-check matrices for syndrome coding, and the typed decoder around the kernels.

A block is ``x_k``: k data bits (one key's three values). The encoder sends ``z_m = H x mod 2``,
m <= k bits. The decoder knows ``z_m`` exactly and has side information about ``x_k`` (LLRs
from the interpolated estimate); it looks for the ``x`` with ``H x = z`` that the prior favours.

``H`` has two parts. The first ``m - check_bits`` rows are sparse (column weight 3 where the
sizes allow, rows as even as possible, 4-cycles avoided greedily) and drive belief propagation
and OSD. The last ``check_bits`` rows are dense pseudo-random parities that the decoder never
uses to decode: they *verify* a decode, so a wrong answer that satisfies the sparse syndrome
is caught with probability ``1 - 2^-check_bits``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, InputError
from . import _kernels as kernels

BP_METHODS = {
    "min-sum": kernels.METHOD_NORMALISED_MIN_SUM,
    "offset-min-sum": kernels.METHOD_OFFSET_MIN_SUM,
    "sum-product": kernels.METHOD_SUM_PRODUCT,
}
_DEFAULT_PARAM = {"min-sum": 0.75, "offset-min-sum": 0.5, "sum-product": 0.0}


@dataclass(frozen=True)
class LdpcParams:
    """What both ends need to build the same code.

    Parameters
    ----------
    k : data bits per block
    m : syndrome bits per block (1 <= m <= k), check bits included
    column_weight : ones per column in the sparse part (reduced when it has fewer rows)
    seed : construction seed, carried in the stream config
    check_bits : dense verification rows, taken from the m budget
    """

    k: int
    m: int
    column_weight: int = 3
    seed: int = 1
    check_bits: int = 0

    def __post_init__(self) -> None:
        if self.k < 1 or not 1 <= self.m <= self.k:
            raise ConfigError(f"LDPC sizes need 1 <= m <= k, got k={self.k}, m={self.m}")
        if not 0 <= self.check_bits < self.m:
            raise ConfigError(
                f"check_bits must be in [0, m), got {self.check_bits} with m={self.m}"
            )
        if self.column_weight < 1:
            raise ConfigError("column_weight must be at least 1")

    @property
    def m_sparse(self) -> int:
        return self.m - self.check_bits


def build_parity_check(p: LdpcParams) -> NDArray[np.uint8]:
    """Dense ``(m, k)`` 0/1 matrix: sparse rows first, then the dense check rows."""
    rng = np.random.default_rng(
        np.random.SeedSequence([p.seed, p.k, p.m, p.column_weight, p.check_bits])
    )
    ms, k = p.m_sparse, p.k
    wc = min(p.column_weight, ms)
    h = np.zeros((p.m, k), dtype=np.uint8)
    deg = np.zeros(ms, dtype=np.int64)
    # overlap[r1, r2] = number of columns holding both rows: a value >= 1 means that using
    # both rows again in a new column closes a 4-cycle
    overlap = np.zeros((ms, ms), dtype=np.int64)
    for col in rng.permutation(k):
        chosen: list[int] = []
        for _ in range(wc):
            cand = np.setdiff1d(np.arange(ms), chosen)
            cycles = (
                overlap[np.ix_(cand, np.array(chosen, dtype=np.int64))].sum(axis=1)
                if chosen
                else np.zeros(len(cand))
            )
            # prefer rows that close no 4-cycle, then the least loaded, then at random
            key = cycles * (4 * k) + deg[cand] * 4 + rng.random(len(cand))
            r = int(cand[np.argmin(key)])
            chosen.append(r)
        for a in chosen:
            deg[a] += 1
            h[a, col] = 1
            for b in chosen:
                if a != b:
                    overlap[a, b] += 1
    if p.check_bits:
        h[ms:] = rng.integers(0, 2, size=(p.check_bits, k), dtype=np.uint8)
    return h


def gf2_rank(h: NDArray[np.uint8]) -> int:
    """Rank over GF(2) of a 0/1 matrix (Gaussian elimination on packed rows)."""
    rows = [int("".join(map(str, r)), 2) for r in np.asarray(h, dtype=np.uint8)]
    rank = 0
    for bit in reversed(range(h.shape[1])):
        mask = 1 << bit
        pivot = next((i for i in range(rank, len(rows)) if rows[i] & mask), None)
        if pivot is None:
            continue
        rows[rank], rows[pivot] = rows[pivot], rows[rank]
        for i in range(len(rows)):
            if i != rank and rows[i] & mask:
                rows[i] ^= rows[rank]
        rank += 1
    return rank


class Status(enum.IntEnum):
    """Outcome of decoding one block."""

    BP = 0  # belief propagation converged and the check rows agree
    OSD = 1  # BP failed, OSD-0 found a solution and the check rows agree
    FAILED = 2  # no solution satisfied the sparse syndrome
    REJECTED = 3  # a solution satisfied the sparse syndrome but failed the check rows


@dataclass
class DecodeResult:
    """Per-block results of :meth:`LdpcCode.decode`; arrays have one row per block."""

    bits: NDArray[np.uint8]  # (B, k)
    status: NDArray[np.int8]  # (B,) values of Status
    iterations: NDArray[np.int32]  # (B,) BP iterations used

    @property
    def ok(self) -> NDArray[np.bool_]:
        return np.asarray(self.status <= Status.OSD)


class LdpcCode:
    """A syndrome code built from :class:`LdpcParams`, with batched encode and decode.

    Parameters
    ----------
    params : the code's sizes and seed
    method : ``"min-sum"`` (normalised), ``"offset-min-sum"`` or ``"sum-product"``
    max_iter : BP iteration cap
    osd : run OSD-0 on blocks where BP fails
    method_param : min-sum scale (default 0.75) or offset (default 0.5)
    patience : give BP up after this many iterations without fewer unsatisfied checks
        (0: always run to ``max_iter``)
    osd_first_margin : try OSD-0 before BP when the prior has at least this many fewer unsure
        bits than there are sparse checks (erasure-like side information); -1 disables it
    """

    def __init__(
        self,
        params: LdpcParams,
        method: str = "min-sum",
        max_iter: int = 20,
        osd: bool = True,
        method_param: float | None = None,
        patience: int = 4,
        osd_first_margin: int = 4,
    ) -> None:
        if method not in BP_METHODS:
            raise ConfigError(f"unknown BP method {method!r}; expected one of {sorted(BP_METHODS)}")
        if max_iter < 1:
            raise ConfigError("max_iter must be at least 1")
        self.params = params
        self.method = method
        self.method_param = _DEFAULT_PARAM[method] if method_param is None else method_param
        self.max_iter = max_iter
        self.osd = osd
        self.patience = patience
        self.osd_first_margin = osd_first_margin
        self._rank: int | None = None
        self.h = build_parity_check(params)
        self.h.setflags(write=False)
        sparse = self.h[: params.m_sparse]
        rows, cols = np.nonzero(sparse)
        self.chk_ptr = np.zeros(params.m_sparse + 1, dtype=np.int32)
        np.cumsum(np.bincount(rows, minlength=params.m_sparse), out=self.chk_ptr[1:])
        self.chk_var = cols.astype(np.int32)
        order = np.argsort(cols, kind="stable")
        self.var_ptr = np.zeros(params.k + 1, dtype=np.int32)
        np.cumsum(np.bincount(cols, minlength=params.k), out=self.var_ptr[1:])
        self.var_edge = order.astype(np.int32)
        # the decoder's copies: uint32 indices spare numba the negative-index test (_kernels)
        self._chk_ptr_u = self.chk_ptr.astype(np.uint32)
        self._chk_var_u = self.chk_var.astype(np.uint32)
        self._var_ptr_u = self.var_ptr.astype(np.uint32)
        self._var_chk_u = rows[order].astype(np.uint32)
        # columns bit-packed for OSD: check c is bit c % 64 of word c // 64
        n_words = (params.m_sparse + 63) // 64
        self.cols = np.zeros((params.k, n_words), dtype=np.uint64)
        for c, v in zip(rows, cols):
            self.cols[v, c >> 6] |= np.uint64(1) << np.uint64(c & 63)
        self._check_rows = self.h[params.m_sparse :]
        d_rows, d_cols = np.nonzero(self._check_rows)
        self.dense_ptr = np.zeros(params.check_bits + 1, dtype=np.int32)
        np.cumsum(np.bincount(d_rows, minlength=params.check_bits), out=self.dense_ptr[1:])
        self.dense_var = d_cols.astype(np.int32)

    @property
    def k(self) -> int:
        return self.params.k

    @property
    def rank(self) -> int:
        """GF(2) rank of the sparse part: ``k - rank`` data bits the syndrome leaves free."""
        if self._rank is None:
            self._rank = gf2_rank(self.h[: self.params.m_sparse])
        return self._rank

    @property
    def m(self) -> int:
        return self.params.m

    def _bits2d(
        self, bits: NDArray[np.uint8], width: int, what: str, check_values: bool = True
    ) -> NDArray[np.uint8]:
        """``bits`` as a C-contiguous ``(B, width)`` uint8 array of 0/1, or an InputError
        (``check_values=False``: the caller checks the values are 0/1)."""
        a = np.asarray(bits)
        if a.dtype != np.uint8:
            raise InputError(f"{what} must be uint8 0/1 bits, got dtype {a.dtype}")
        if a.ndim == 1:
            a = a[None, :]
        if a.ndim != 2 or a.shape[1] != width:
            raise InputError(f"{what} must have shape (B, {width}), got {np.shape(bits)}")
        if check_values and a.size and a.max() > 1:
            raise InputError(f"{what} must hold only 0 and 1, got a {int(a.max())}")
        return np.ascontiguousarray(a)

    def syndrome(self, x_k: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The syndromes of a batch of blocks.

        Parameters
        ----------
        x_k : ``(B, k)`` (or ``(k,)``) uint8 0/1 data bits

        Returns
        -------
        z_m : ``(B, m)`` uint8, ``H x_k mod 2`` (sparse rows, then the check rows)

        Raises
        ------
        InputError
            when ``x_k`` is not uint8 0/1 of width ``k``.
        """
        x = self._bits2d(x_k, self.k, "x_k")
        z = kernels._syndrome(self.chk_ptr, self.chk_var, x)
        if self.params.check_bits:
            z = np.concatenate([z, kernels._syndrome(self.dense_ptr, self.dense_var, x)], axis=1)
        return z

    def decode(self, llr_k: NDArray[np.float64], z_m: NDArray[np.uint8]) -> DecodeResult:
        """Find, per block, the ``x`` with ``H x = z_m`` that the prior LLRs favour.

        Parameters
        ----------
        llr_k : ``(B, k)`` (or ``(k,)``) finite real prior LLRs, ``log P(0) / P(1)``
        z_m : ``(B, m)`` (or ``(m,)``) uint8 0/1 syndromes, one row per block of ``llr_k``

        Returns
        -------
        DecodeResult
            ``bits (B, k)``, ``status (B,)`` and ``iterations (B,)``.

        Raises
        ------
        InputError
            when an argument has the wrong dtype or shape, the batch sizes differ, or an LLR
            is not finite.
        """
        a = np.asarray(llr_k)
        if a.dtype.kind not in "fiu":
            raise InputError(f"llr_k must hold real numbers, got dtype {a.dtype}")
        llr = np.ascontiguousarray(a if a.ndim == 2 else np.atleast_2d(a), dtype=np.float64)
        if llr.ndim != 2 or llr.shape[1] != self.k:
            raise InputError(f"llr_k must have shape (B, {self.k}), got {np.shape(llr_k)}")
        z = self._bits2d(z_m, self.m, "z_m", check_values=False)  # values: in the kernel
        if z.shape[0] != llr.shape[0]:
            raise InputError(f"llr_k has {llr.shape[0]} blocks, z_m has {z.shape[0]}")
        b = llr.shape[0]
        bits = np.empty((b, self.k), dtype=np.uint8)
        status = np.empty(b, dtype=np.int8)
        iters = np.empty(b, dtype=np.int32)
        err = kernels._decode_batch(
            self._chk_ptr_u,
            self._chk_var_u,
            self._var_ptr_u,
            self._var_chk_u,
            self.cols,
            self.dense_ptr,
            self.dense_var,
            llr,
            z,
            self.max_iter,
            BP_METHODS[self.method],
            self.method_param,
            self.patience,
            self.osd,
            self.osd_first_margin,
            bits,
            status,
            iters,
        )
        if err == kernels.BAD_SYNDROME:
            raise InputError(f"z_m must hold only 0 and 1, got a {int(z.max())}")
        if err == kernels.BAD_LLR:
            raise InputError("llr_k must be finite")
        return DecodeResult(bits, status, iters)

    def warm_up(self) -> None:
        """Compile (or load from cache) every kernel, so the first real frame pays nothing."""
        _ = self.rank  # the stream decoder's plausibility rule asks for it on first use
        x = np.zeros((2, self.k), dtype=np.uint8)
        z = self.syndrome(x)
        llr = np.full((2, self.k), 0.1)
        llr[1] = 0.0
        self.decode(llr, z)
