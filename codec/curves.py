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
Where only one side has a key the value goes on from it at the speed of that side's two
nearest keys, damped (``v + speed * HOLD_TAU * (1 - exp(-d / HOLD_TAU))``, so it comes to
rest, and at most ``HOLD_REACH`` from ``v``), and ``sigma`` grows with the distance (in
reference frames, below) times that speed plus ``HOLD_SPEED``; with one key on that side
the value is held and the speed is unknown, taken as ``HOLD_SPEED_UNKNOWN`` (angle keys:
``HOLD_TURN``, ``HOLD_TURN_UNKNOWN``, ``HOLD_REACH_TURN``; all in ``codec._curve_kernels``).

Gaps, distances and speeds enter the model in reference frames (1/30 s, the rate it was
fitted at; ``fps``), so a key known on one side coasts the same in time at any rate. A
two-sided gap's sigma still depends on the rate: its bend comes from tangents at the next
keys out, one frame away, which a higher rate brings closer.

The numba kernel is ``codec._curve_kernels._interp``; ``tests/naive.py`` holds the numpy
version (``find_neighbours`` then ``interpolate``) it is tested against. :class:`RingCurves`
runs the same kernel straight on a decoder's ring of recent frames (no window copied per
frame), with its arrays checked once when it is built.
"""

from __future__ import annotations

import numbers

import numpy as np
from numpy.typing import NDArray

from ._curve_kernels import _bad_keys, _interp, _interp_ring
from .errors import InputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SIGMA_A, SIGMA_B, SIGMA_D, SIGMA_E, SIGMA_C = 0.421, 0.817, 0.361, 0.551, -1.797
SIGMA_SCALE = 1.5
# the rate the error model and the hold constants were fitted at (their "frames")
REFERENCE_FPS = 30.0
_TINY = 1e-9
_SCALE_C = SIGMA_SCALE * np.exp(SIGMA_C)
_NO_COLS = np.zeros(0, dtype=np.int64)
_NO_FLOOR = np.zeros(0)


def estimate_lost(
    have: NDArray[np.bool_],
    values: FloatArray,
    center: int,
    cols: IntArray,
    wrap: NDArray[np.bool_],
    floor: FloatArray,
    fps: float = REFERENCE_FPS,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Estimate the keys ``cols`` at row ``center`` of a window from the keys around them.

    One jitted pass per frame (the receive path's hot loop); ``tests/naive.py`` holds the
    numpy version it is tested against.

    Parameters
    ----------
    have : ``(W, K)`` bool, which keys of the window's frames are known
    values : ``(W, K, 3)`` float key values (read only where ``have`` is set; a non-finite
        value there gives a non-finite estimate, never an error)
    center : the row of the frame to estimate, ``0 <= center < W``
    cols : ``(N,)`` integer key indices in ``[0, K)``
    wrap : ``(N,)`` bool, angle keys (degrees) to unwrap across the turn
    floor : ``(N,)`` finite float sigma floor per key, ``>= 0``
    fps : the window's frame rate, positive

    Returns
    -------
    est : ``(N, 3)`` estimates, NaN for a key with no known neighbour at all
    sigma : ``(N, 3)`` their expected error
    held : ``(N,)`` bool, keys known on one side only (held or extrapolated)

    Raises
    ------
    InputError
        when an argument has the wrong dtype or shape, ``center`` or ``cols`` is out of
        range, or ``floor`` is not finite and non-negative.
    """
    have_a, values_a, cols_a, wrap_a, floor_a = _check_estimate_inputs(
        have, values, center, cols, wrap, floor
    )
    tu = _reference_frames(fps)
    n = cols_a.shape[0]
    est = np.empty((n, 3))
    sigma = np.empty((n, 3))
    held = np.empty(n, dtype=np.bool_)
    _interp(
        have_a,
        values_a,
        int(center),
        cols_a,
        wrap_a,
        floor_a,
        _SCALE_C,
        SIGMA_A,
        SIGMA_B,
        SIGMA_D,
        SIGMA_E,
        _TINY,
        tu,
        est,
        sigma,
        held,
    )
    return est, sigma, held


def _reference_frames(fps: float) -> float:
    """Reference frames in one frame at ``fps`` (checked: positive and finite)."""
    if isinstance(fps, bool) or not (isinstance(fps, numbers.Real) and 0 < fps < np.inf):
        raise InputError(f"fps must be positive and finite, got {fps!r}")
    return REFERENCE_FPS / float(fps)


class RingCurves:
    """:func:`estimate_lost` on a ring of recent frames, as the stream decoder keeps them.

    Row ``f % R`` of the ring holds frame ``f`` when ``frame_of[f % R] == f``. The arrays
    are the caller's (read at every call, never copied) and are checked once, here; each
    call checks only its frame and columns.

    Parameters
    ----------
    have : ``(R, K)`` bool, which keys of each row are known
    values : ``(R, K, 3)`` float64 key values
    frame_of : ``(R,)`` int64, the frame each row holds
    wrap : ``(K,)`` bool, angle keys (degrees) to unwrap across the turn
    floor : ``(K,)`` finite float sigma floor per key, ``>= 0``
    fps : the stream's frame rate, positive
    """

    def __init__(
        self,
        have: NDArray[np.bool_],
        values: FloatArray,
        frame_of: IntArray,
        wrap: NDArray[np.bool_],
        floor: FloatArray,
        fps: float = REFERENCE_FPS,
    ) -> None:
        r = frame_of.shape[0] if frame_of.ndim == 1 else -1
        if frame_of.dtype != np.int64 or r < 1:
            raise InputError(f"frame_of must be an (R,) int64 array, got {frame_of.dtype}")
        k = have.shape[1] if have.ndim == 2 else -1
        ok = have.dtype == np.bool_ and have.shape == (r, k)
        ok = ok and values.dtype == np.float64 and values.shape == (r, k, 3)
        ok = ok and wrap.dtype == np.bool_ and wrap.shape == (k,)
        ok = ok and floor.dtype == np.float64 and floor.shape == (k,)
        if not ok:
            raise InputError(
                f"ring arrays must be have (R, K) bool, values (R, K, 3) float64, wrap (K,) "
                f"bool and floor (K,) float64 with R = {r}; got {have.shape}, {values.shape}, "
                f"{wrap.shape}, {floor.shape}"
            )
        for a in (have, values, frame_of, wrap, floor):
            if not a.flags.c_contiguous:
                raise InputError("ring arrays must be C-contiguous")
        if _bad_keys(_NO_COLS, k, floor) == 2:
            raise InputError("floor must be finite and >= 0")
        self._arrays = (have, values, frame_of)
        self._wrap, self._floor, self.n_keys = wrap, floor, k
        self._tu = _reference_frames(fps)

    def estimate(
        self, t: int, back: int, ahead: int, cols: IntArray
    ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Keys ``cols`` of frame ``t`` from frames ``t - back .. t + ahead`` of the ring
        (the result is :func:`estimate_lost`'s on that window, with ``center = back``)."""
        if cols.dtype != np.int64 or cols.ndim != 1 or _bad_keys(cols, self.n_keys, _NO_FLOOR):
            raise InputError(
                f"cols must be an (N,) int64 array of key indices in [0, {self.n_keys})"
            )
        if back < 0 or ahead < 0:
            raise InputError(f"back and ahead must be >= 0, got {back} and {ahead}")
        n = cols.shape[0]
        est = np.empty((n, 3))
        sigma = np.empty((n, 3))
        held = np.empty(n, dtype=np.bool_)
        have, values, frame_of = self._arrays
        _interp_ring(
            have,
            values,
            frame_of,
            int(t),
            int(back),
            int(ahead),
            cols,
            self._wrap,
            self._floor,
            _SCALE_C,
            SIGMA_A,
            SIGMA_B,
            SIGMA_D,
            SIGMA_E,
            _TINY,
            self._tu,
            est,
            sigma,
            held,
        )
        return est, sigma, held


def _check_estimate_inputs(
    have: NDArray[np.bool_],
    values: FloatArray,
    center: int,
    cols: IntArray,
    wrap: NDArray[np.bool_],
    floor: FloatArray,
) -> tuple[NDArray[np.bool_], FloatArray, IntArray, NDArray[np.bool_], FloatArray]:
    """The arguments of :func:`estimate_lost` as contiguous kernel arrays, or an InputError."""
    have_a = np.asarray(have)
    if have_a.dtype != np.bool_ or have_a.ndim != 2:
        raise InputError(
            f"have must be a (W, K) bool array, got dtype {have_a.dtype} shape {have_a.shape}"
        )
    w, k = have_a.shape
    values_a = np.asarray(values)
    if values_a.dtype.kind != "f" or values_a.shape != (w, k, 3):
        raise InputError(
            f"values must be a ({w}, {k}, 3) float array to match have, "
            f"got dtype {values_a.dtype} shape {values_a.shape}"
        )
    if not isinstance(center, (int, np.integer)) or not 0 <= center < w:
        raise InputError(f"center must be an integer row in [0, {w}), got {center!r}")
    cols_a = np.asarray(cols)
    if cols_a.dtype.kind not in "iu" or cols_a.ndim != 1:
        raise InputError(
            f"cols must be an (N,) integer array, got dtype {cols_a.dtype} shape {cols_a.shape}"
        )
    n = cols_a.shape[0]
    if n and (cols_a.min() < 0 or cols_a.max() >= k):
        raise InputError(
            f"cols must be key indices in [0, {k}), got {cols_a.min()}..{cols_a.max()}"
        )
    wrap_a = np.asarray(wrap)
    if wrap_a.dtype != np.bool_ or wrap_a.shape != (n,):
        raise InputError(
            f"wrap must be an ({n},) bool array to match cols, "
            f"got dtype {wrap_a.dtype} shape {wrap_a.shape}"
        )
    floor_a = np.asarray(floor)
    if floor_a.dtype.kind != "f" or floor_a.shape != (n,):
        raise InputError(
            f"floor must be an ({n},) float array to match cols, "
            f"got dtype {floor_a.dtype} shape {floor_a.shape}"
        )
    cols_a = np.ascontiguousarray(cols_a, dtype=np.int64)
    floor_a = np.ascontiguousarray(floor_a, dtype=np.float64)
    bad = _bad_keys(cols_a, k, floor_a)
    if bad == 1:
        raise InputError(
            f"cols must be key indices in [0, {k}), got {cols_a.min()}..{cols_a.max()}"
        )
    if bad == 2:
        raise InputError("floor must be finite and >= 0")
    return (
        np.ascontiguousarray(have_a),
        np.ascontiguousarray(values_a, dtype=np.float64),
        cols_a,
        np.ascontiguousarray(wrap_a),
        floor_a,
    )
