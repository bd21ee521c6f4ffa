"""Cubic Bezier interpolation of lost keys from the received ones, with an error estimate.

For a lost key at frame ``t`` the curve runs between the nearest received keys before and
after it (``p1 < t < n1``); its tangents come from the next keys out (``p2``, ``n2``), as in
a Catmull-Rom spline written in Bezier form: ``P1 = P0 + m0 h / 3``, ``P2 = P3 - m1 h / 3``.

The expected error grows with the gap and with how fast the motion bends and moves there.
Per axis, ``bend = |m1 - m0| (t - p1)(n1 - t) / h`` (the slope change across the gap times
the distances to the nearest keys: the remainder of a two-point fit), and

    sigma = floor + SCALE * exp(C) * bend^A * h^B * d^D * speed^E

with ``d`` the distance to the nearest key and ``speed`` the chord speed. The exponents were
fitted by least squares on log errors of interpolated keys from CMU clips that are *not* the
evaluation clips (135_06, 03_03, 003_01 at 30 fps, Gilbert-Elliott 74 %/35; residual spread
a factor of 2), and SCALE = 1.5 makes the median error about 0.67 sigma, as for a Gaussian.
Where only one side has a key the value is held and ``sigma`` grows with the distance times
the last known speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SIGMA_A, SIGMA_B, SIGMA_D, SIGMA_E, SIGMA_C = 0.421, 0.817, 0.361, 0.551, -1.797
SIGMA_SCALE = 1.5
_TINY = 1e-9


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
    nb: Neighbours, wrap: NDArray[np.bool_], floor: FloatArray | float
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Estimates ``(N, 3)``, their sigma ``(N, 3)``, and a mask of keys that are only held.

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
            * np.where(both, h, 1.0)[:, None] ** SIGMA_B
            * near**SIGMA_D
            * np.maximum(speed, _TINY) ** SIGMA_E
        )
    sigma = floor + model
    # one-sided: hold the nearest key; the error grows with distance times the last speed
    only_p = nb.has_p1 & ~nb.has_n1
    only_n = nb.has_n1 & ~nb.has_p1
    speed_p = np.where(
        nb.has_p2[:, None], np.abs(p0 - pm) / np.maximum(nb.p1 - nb.p2, 1)[:, None], 0.0
    )
    speed_p = np.nan_to_num(speed_p)
    est = np.where(only_p[:, None], p0, est)
    est = np.where(only_n[:, None], p3, est)
    sigma = np.where(only_p[:, None], floor + speed_p * (-nb.p1)[:, None], sigma)
    sigma = np.where(only_n[:, None], floor + 0.0 * p3 + np.abs(nb.n1)[:, None] * 0.01, sigma)
    est = np.where(w, ((est + 180.0) % 360.0) - 180.0, est)
    held = only_p | only_n
    return est, np.nan_to_num(sigma, nan=1.0), held


def estimate_lost(
    have: NDArray[np.bool_],
    values: FloatArray,
    center: int,
    cols: IntArray,
    wrap: NDArray[np.bool_],
    floor: FloatArray,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """:func:`find_neighbours` then :func:`interpolate` in one jitted pass (the per-frame
    hot path); ``floor (N,)``. Same results as the numpy pair, which remains its oracle."""
    from ._curve_kernels import _interp

    n = len(cols)
    est = np.empty((n, 3))
    sigma = np.empty((n, 3))
    held = np.empty(n, dtype=np.bool_)
    _interp(
        np.ascontiguousarray(have),
        np.ascontiguousarray(values),
        int(center),
        np.ascontiguousarray(cols, dtype=np.int64),
        np.ascontiguousarray(wrap),
        np.ascontiguousarray(floor, dtype=np.float64),
        SIGMA_SCALE * np.exp(SIGMA_C),
        SIGMA_A,
        SIGMA_B,
        SIGMA_D,
        SIGMA_E,
        _TINY,
        est,
        sigma,
        held,
    )
    return est, sigma, held
