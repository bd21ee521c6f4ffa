"""Rate-compatible syndromes: the per-offset syndromes of a key are disjoint row slices of
one mother matrix, built so that every set of slices that can arrive stacks to full rank.

A key is ``k`` bits; each of ``n`` offsets sends ``m`` of the mother's ``n m`` rows. The
property wanted: any ``j`` slices have GF(2) rank ``min(j m, k)``. Then ``ceil(k / m)``
slices that arrived pin the key down exactly whatever the estimate, and fewer leave exactly
``k - j m`` bits free for the ML decoder (:mod:`codec.ldpc.ml`) to choose among.

Construction (an MDS code over GF(2^m), seen as bits): cut the key into ``s = ceil(k / m)``
symbols of ``m`` bits (the last padded with zeros that are known to be zero); slice ``i``
is ``sum_j c_ij x_j`` over GF(2^m) with ``C`` an ``n x s`` Cauchy matrix, every square
submatrix of which is invertible. Any ``s`` slices therefore invert the padded map (rank
``k``), and any ``j < s`` slices are full rank already on the first ``j`` (unpadded)
symbols. Multiplication by ``c`` is an ``m x m`` binary matrix, so the mother is a binary
``(n m, s m)`` matrix cut to its ``k`` real columns, times a seeded random invertible
``k x k`` matrix (right-multiplying by an invertible matrix keeps every row subset's rank,
and spreads each syndrome bit over all the key's bits). A Cauchy matrix needs ``n + s``
distinct field elements; where ``2^m`` is smaller (tiny ``m``), random dense slices are
drawn instead until they stack to full rank (the decoder is exact either way; only the
guarantee is then best-effort, and :attr:`RateCompatibleCode.guaranteed` says so).
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, InputError
from . import _ml_kernels
from .code import gf2_rank

MAX_SLICES = 8  # the wire's absent mask is one byte
MAX_K = 128  # two 64-bit words per row in the kernels
_RANDOM_TRIES = 256


# -- GF(2^m) as Python ints (bit i is the coefficient of x^i) ---------------------------------
def _pmulmod(a: int, b: int, f: int, m: int) -> int:
    out = 0
    top = 1 << m
    while b:
        if b & 1:
            out ^= a
        b >>= 1
        a <<= 1
        if a & top:
            a ^= f
    return out


def _pmod(a: int, f: int) -> int:
    df = f.bit_length() - 1
    while a.bit_length() - 1 >= df:
        a ^= f << (a.bit_length() - 1 - df)
    return a


def _pgcd(a: int, b: int) -> int:
    while b:
        a, b = b, _pmod(a, b)
    return a


def _prime_factors(n: int) -> list[int]:
    out, p = [], 2
    while p * p <= n:
        if n % p == 0:
            out.append(p)
            while n % p == 0:
                n //= p
        p += 1
    if n > 1:
        out.append(n)
    return out


def _irreducible(f: int, m: int) -> bool:
    """Rabin's test: x^(2^m) = x mod f, and gcd(x^(2^(m/p)) - x, f) = 1 for primes p | m."""

    def x_pow_2_pow(e: int) -> int:
        r = 2  # the polynomial x
        for _ in range(e):
            r = _pmulmod(r, r, f, m)
        return r

    if x_pow_2_pow(m) != 2:
        return False
    return all(_pgcd(x_pow_2_pow(m // p) ^ 2, f) == 1 for p in _prime_factors(m))


@cache
def irreducible_polynomial(m: int) -> int:
    """The first irreducible trinomial ``x^m + x^a + 1`` of degree ``m``, else the first
    pentanomial (one of them exists for every degree used here)."""
    if m == 1:
        return 0b11
    for a in range(1, m):
        f = (1 << m) | (1 << a) | 1
        if _irreducible(f, m):
            return f
    for a, b, c in itertools.combinations(range(1, m), 3):
        f = (1 << m) | (1 << c) | (1 << b) | (1 << a) | 1
        if _irreducible(f, m):
            return f
    raise ConfigError(f"no irreducible polynomial of degree {m} found")  # pragma: no cover


def _inverse(a: int, f: int, m: int) -> int:
    """a^(2^m - 2) = a^-1 in GF(2^m)."""
    result, base, e = 1, a, (1 << m) - 2
    while e:
        if e & 1:
            result = _pmulmod(result, base, f, m)
        base = _pmulmod(base, base, f, m)
        e >>= 1
    return result


def _mul_matrix(c: int, f: int, m: int) -> NDArray[np.uint8]:
    """The ``m x m`` binary matrix of ``y -> c y`` in GF(2^m): column j is ``c x^j``."""
    out = np.zeros((m, m), dtype=np.uint8)
    v = c
    for j in range(m):
        out[:, j] = [(v >> i) & 1 for i in range(m)]
        v = _pmulmod(v, 2, f, m)
    return out


def _cauchy_mother(k: int, m: int, n: int) -> NDArray[np.uint8]:
    s = -(-k // m)
    f = irreducible_polynomial(m)
    h = np.zeros((n * m, s * m), dtype=np.uint8)
    for i in range(n):
        for j in range(s):
            c = _inverse(i ^ (n + j), f, m)  # 1 / (x_i + y_j), x_i = i, y_j = n + j
            h[i * m : (i + 1) * m, j * m : (j + 1) * m] = _mul_matrix(c, f, m)
    return h[:, :k]


def _random_invertible(k: int, rng: np.random.Generator) -> NDArray[np.uint8]:
    """A random invertible ``k x k`` binary matrix: unit lower times unit upper triangular."""
    lo = np.tril(rng.integers(0, 2, (k, k), dtype=np.uint8), -1) + np.eye(k, dtype=np.uint8)
    up = np.triu(rng.integers(0, 2, (k, k), dtype=np.uint8), 1) + np.eye(k, dtype=np.uint8)
    return np.asarray((lo.astype(np.int64) @ up.astype(np.int64)) % 2, dtype=np.uint8)


def stacks_to_full_rank(h: NDArray[np.uint8], m: int) -> bool:
    """Whether every set of ``j`` row slices (``m`` rows each) has rank ``min(j m, k)``.

    Only the critical sizes are checked: full row rank of every set of ``floor(k / m)``
    slices implies it for smaller sets, and rank ``k`` of every set of ``ceil(k / m)`` for
    larger ones.
    """
    n, k = h.shape[0] // m, h.shape[1]
    sizes = {min(n, k // m), min(n, -(-k // m))} - {0}
    for j in sizes:
        for sub in itertools.combinations(range(n), j):
            rows = np.concatenate([h[i * m : (i + 1) * m] for i in sub])
            if gf2_rank(rows) != min(j * m, k):
                return False
    return True


def build_mother(k: int, m: int, n: int, seed: int) -> tuple[NDArray[np.uint8], bool]:
    """The ``(n m, k)`` mother matrix, and whether its full-rank property is guaranteed."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, k, m, n, 0x5C]))
    s = -(-k // m)
    if n + s <= (1 << min(m, 62)):
        base = _cauchy_mother(k, m, n)
        q = _random_invertible(k, rng)
        h = np.asarray((base.astype(np.int64) @ q.astype(np.int64)) % 2, dtype=np.uint8)
        return h, True
    h = rng.integers(0, 2, (n * m, k), dtype=np.uint8)
    for _ in range(_RANDOM_TRIES):
        if stacks_to_full_rank(h, m):
            return h, True
        h = rng.integers(0, 2, (n * m, k), dtype=np.uint8)
    return h, False


class RateCompatibleCode:
    """``n`` syndrome slices of ``m`` bits over keys of ``k`` bits, and their joint ML decoding.

    Parameters
    ----------
    k : data bits per key (at most MAX_K)
    m : syndrome bits per slice, ``1 <= m <= k``
    n : slices (one per redundancy offset), ``1 <= n <= MAX_SLICES``
    seed : construction seed (the stream config's ``code_seed``)
    """

    def __init__(self, k: int, m: int, n: int, seed: int = 1) -> None:
        if not 1 <= k <= MAX_K:
            raise ConfigError(f"rate-compatible keys have 1 to {MAX_K} bits, got {k}")
        if not 1 <= m <= k:
            raise ConfigError(f"syndrome slices need 1 <= m <= k, got m={m}, k={k}")
        if not 1 <= n <= MAX_SLICES:
            raise ConfigError(f"1 to {MAX_SLICES} slices, got {n}")
        self.k, self.m, self.n, self.seed = k, m, n, seed
        self.h, self.guaranteed = build_mother(k, m, n, seed)
        self.h.setflags(write=False)
        self.words = 1 if k <= 64 else 2
        # rows packed for the kernels, in the kernels' bit order: key bit j (MSB first within
        # each of the three values) is bit perm[j], so that a value's code is one shift and
        # mask of the packed key (bit p of a row is bit p % 64 of word p // 64)
        vb = k // 3 if k % 3 == 0 else k
        j = np.arange(k)
        self.perm = (j // vb) * vb + (vb - 1 - j % vb)
        self.rows = np.zeros((n * m, 2), dtype=np.uint64)
        for r in range(n * m):
            for p in self.perm[np.flatnonzero(self.h[r])]:
                self.rows[r, p >> 6] |= np.uint64(1) << np.uint64(p & 63)
        # each slice's rows transposed as float64: the syndromes by one BLAS product, exact
        # (a row sums at most k <= 96 ones), 7x faster than numpy's int64 product
        self._h_t = [
            np.ascontiguousarray(self.h[i * m : (i + 1) * m].T, dtype=np.float64) for i in range(n)
        ]
        # per key bit, the packed syndromes of that bit alone (the encoder XORs them)
        self._col_bytes = np.ascontiguousarray(
            np.packbits(self.h.T.reshape(k, n, m), axis=2).reshape(k, -1)
        )
        self.slices = tuple(SyndromeSlice(self, i) for i in range(n))
        # every set of slices the decoder stacks, solved once (kernels._build_tables)
        self.max_slices = self.slices_for_exact if self.guaranteed else n
        n_masks = 1 << n
        self.g_table = np.zeros((n_masks, self.max_slices * m, 2), dtype=np.uint64)
        self.rank_table = np.zeros(n_masks, dtype=np.int64)
        self.null_table = np.zeros((n_masks, k, 2), dtype=np.uint64)
        _ml_kernels._build_tables(
            self.rows, m, n, self.max_slices, self.g_table, self.rank_table, self.null_table
        )

    @property
    def slices_for_exact(self) -> int:
        """Slices that always pin a key down (``ceil(k / m)``, when guaranteed and
        :attr:`pins`; else the most the decoder stacks)."""
        return min(self.n, -(-self.k // self.m))

    @property
    def pins(self) -> bool:
        """Whether :attr:`slices_for_exact` slices that arrived always pin a key down: the
        rank guarantee holds and the ``n`` slices have at least ``k`` rows. (With ``n m <
        k``, as `live` with one 32-bit offset for a 48-bit key, every slice in still leaves
        ``k - n m`` bits free for the ML search.)"""
        return self.guaranteed and self.n * self.m >= self.k

    def syndrome(self, i: int, x_k: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Slice ``i``'s syndromes ``(B, m)`` of keys ``x_k (B, k)`` (uint8 0/1)."""
        x = np.asarray(x_k)
        if x.dtype != np.uint8:
            raise InputError(f"x_k must be uint8 0/1 bits, got dtype {x.dtype}")
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.k:
            raise InputError(f"x_k must have shape (B, {self.k}), got {np.shape(x_k)}")
        z = (x.astype(np.float64) @ self._h_t[i]).astype(np.int64) & 1
        return np.asarray(z, dtype=np.uint8)

    def packed_syndromes(self, x_k: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Every slice's syndromes of keys ``x_k (B, k)``, packed as the wire carries them:
        ``(B, n, ceil(m / 8))`` (one product for all slices: what the encoder sends)."""
        x = np.ascontiguousarray(x_k)
        if x.dtype != np.uint8 or x.ndim != 2 or x.shape[1] != self.k:
            raise InputError(f"x_k must be uint8 0/1 bits of shape (B, {self.k}), got {x.shape}")
        if x.max(initial=0) > 1:
            raise InputError("x_k must hold 0/1 bits")
        out = np.empty((len(x), self._col_bytes.shape[1]), dtype=np.uint8)
        _ml_kernels._packed_syndromes(x, self._col_bytes, out)
        return out.reshape(len(x), self.n, -1)


class SyndromeSlice:
    """One offset's view of a :class:`RateCompatibleCode` (what the encoder asks of a code)."""

    def __init__(self, code: RateCompatibleCode, index: int) -> None:
        self.code, self.index = code, index

    @property
    def k(self) -> int:
        return self.code.k

    @property
    def m(self) -> int:
        return self.code.m

    @property
    def h(self) -> NDArray[np.uint8]:
        m = self.code.m
        return self.code.h[self.index * m : (self.index + 1) * m]

    def syndrome(self, x_k: NDArray[np.uint8]) -> NDArray[np.uint8]:
        return self.code.syndrome(self.index, x_k)

    def warm_up(self) -> None:
        """Compile (or load from cache) the ML kernel, so the first real frame pays nothing."""
        from .ml import warm_up  # ml builds on this module

        warm_up(self.code, self.k // 3, self.k == 96)
