"""Values <-> bits, and side information -> per-bit LLRs.

Two value codings:

* ``float32``: the paper's preset; the bits are the IEEE-754 pattern, MSB (sign) first.
* fixed point: ``bits`` per value over ``[lo, hi]``, Gray-coded so that a value one step off
  differs in one bit, which is what lets syndrome decoding fix an interpolated estimate.

The LLR of each bit comes from a Gaussian belief about the value, ``N(x_hat, sigma^2)``:
``log P(bit = 0) / P(bit = 1)``, exact and clipped to ``+-clip``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import _quantize_kernels as kernels
from .errors import ConfigError, InputError

FloatArray = NDArray[np.float64]
LLR_CLIP = 30.0


@dataclass(frozen=True)
class Quantizer:
    """How one value becomes bits.

    Parameters
    ----------
    kind : ``"fixed"`` (Gray-coded fixed point) or ``"float32"``
    bits : bits per value for ``"fixed"`` (2..31); 32 for ``"float32"``
    lo, hi : the range of ``"fixed"``, in the values' unit (metres for positions)
    """

    kind: str = "fixed"
    bits: int = 16
    lo: float = -8.192
    hi: float = 8.192

    def __post_init__(self) -> None:
        if self.kind == "float32":
            object.__setattr__(self, "bits", 32)
        elif self.kind == "fixed":
            if not 2 <= self.bits <= 31:
                raise ConfigError(f"fixed-point bits must be in [2, 31], got {self.bits}")
            if not self.hi > self.lo:
                raise ConfigError(f"quantiser range needs hi > lo, got [{self.lo}, {self.hi}]")
        else:
            raise ConfigError(f"unknown quantiser kind {self.kind!r}; expected fixed or float32")

    @property
    def step(self) -> float:
        """Quantisation step (value units); for float32 this has no single value: 0."""
        if self.kind == "float32":
            return 0.0
        return (self.hi - self.lo) / ((1 << self.bits) - 1)

    # --- values <-> integers -------------------------------------------------------------
    def to_codes(self, values: FloatArray) -> NDArray[np.uint32]:
        """Integer codes (Gray for fixed point, IEEE pattern for float32)."""
        v = np.asarray(values, dtype=np.float64)
        if self.kind == "float32":
            return np.asarray(v.astype(np.float32).view(np.uint32))
        q = np.rint((np.clip(v, self.lo, self.hi) - self.lo) / self.step).astype(np.uint32)
        return np.asarray(q ^ (q >> 1), dtype=np.uint32)

    def from_codes(self, codes: NDArray[np.uint32]) -> FloatArray:
        c = np.asarray(codes, dtype=np.uint32)
        if self.kind == "float32":
            return c.view(np.float32).astype(np.float64)
        q = c.copy()
        shift = 1
        while shift < self.bits:  # Gray -> binary: prefix XOR
            q ^= q >> shift
            shift <<= 1
        return self.lo + q.astype(np.float64) * self.step

    def round_trip(self, values: FloatArray) -> FloatArray:
        """What the receiver gets for ``values`` when nothing is lost."""
        return self.from_codes(self.to_codes(values))

    # --- integers <-> bits -----------------------------------------------------------------
    def to_bits(self, values: FloatArray) -> NDArray[np.uint8]:
        """``(..., n)`` values -> ``(..., n * bits)`` bits, MSB first within each value."""
        codes = self.to_codes(values)
        shifts = np.arange(self.bits - 1, -1, -1, dtype=np.uint32)
        bits = (codes[..., None] >> shifts) & 1
        return bits.reshape(*codes.shape[:-1], -1).astype(np.uint8)

    def from_bits(self, bits: NDArray[np.uint8]) -> FloatArray:
        """``(..., n * bits)`` bits (0/1, MSB first) -> ``(..., n)`` values."""
        if (
            isinstance(bits, np.ndarray)
            and bits.dtype == np.uint8
            and bits.ndim == 2
            and bits.shape[1] % self.bits == 0
            and bits.flags.c_contiguous
        ):
            # the receive path's case (decoded keys), in one kernel pass
            out = np.empty((bits.shape[0], bits.shape[1] // self.bits))
            kernels._values_of_bits(
                bits, self.kind == "float32", self.bits, self.lo, self.step, out
            )
            return out
        b = np.asarray(bits, dtype=np.uint32).reshape(*np.shape(bits)[:-1], -1, self.bits)
        weights = np.uint32(1) << np.arange(self.bits - 1, -1, -1, dtype=np.uint32)
        return self.from_codes((b * weights).sum(axis=-1, dtype=np.uint64).astype(np.uint32))

    # --- side information -> LLRs --------------------------------------------------------
    def llrs(
        self, x_hat: FloatArray, sigma: FloatArray | float, clip: float = LLR_CLIP
    ) -> FloatArray:
        """Per-bit LLRs for values believed ``N(x_hat, sigma^2)``.

        Parameters
        ----------
        x_hat : ``(..., n)`` real estimates, finite
        sigma : their standard deviations, finite and ``>= 0``, broadcastable to ``x_hat``
        clip : the largest ``|LLR|``, positive

        For ``"float32"`` the LLRs are exact only while ``sigma`` is well above the float32
        resolution at ``x_hat`` (measured at 0.1234: errors of 0.01 at 130 ulp, 0.1 at 13
        ulp, 1 at 1 ulp); the stream's sigma floors keep it hundreds of ulp above. Fixed
        point is exact but where the 9-sigma window is more than 128 steps wide and crosses
        an end of the range: there its cost is bounded and an LLR is up to about 0.15 off.

        Returns
        -------
        ``(..., n * bits)`` float64 LLRs ``log P(bit = 0) / P(bit = 1)``, MSB first per value.

        Raises
        ------
        InputError
            when an argument has the wrong dtype or shape or holds non-finite values.
        """
        if not clip > 0:
            raise InputError(f"clip must be positive, got {clip}")
        fast = _fast_llrs(self, x_hat, sigma, float(clip))
        if fast is not None:
            return fast
        xh = _real_array(x_hat, "x_hat")
        if xh.ndim < 1:
            raise InputError(f"x_hat must have shape (..., n), got a scalar {xh!r}")
        sg = _real_array(sigma, "sigma")
        try:
            sg = np.broadcast_to(sg, xh.shape)
        except ValueError:
            raise InputError(
                f"sigma of shape {sg.shape} does not broadcast to x_hat's {xh.shape}"
            ) from None
        if not np.isfinite(xh).all():
            raise InputError("x_hat must be finite")
        if not (np.isfinite(sg).all() and (sg >= 0).all()):
            raise InputError("sigma must be finite and >= 0")
        flat_x = np.ascontiguousarray(xh.reshape(-1))
        flat_s = np.ascontiguousarray(sg.reshape(-1))
        out = np.empty((flat_x.size, self.bits))
        _run_llrs(self, flat_x, flat_s, float(clip), out)
        return out.reshape(*xh.shape[:-1], -1)


def _run_llrs(q: Quantizer, x: FloatArray, s: FloatArray, clip: float, out: FloatArray) -> None:
    """The LLR kernel of ``q`` on flat, checked values ``x`` and sigmas ``s``."""
    if q.kind == "float32":
        kernels._float32_llrs(x, s, clip, out)  # (the kernel floors sigma at 1e-30)
    else:
        kernels._gray_llrs_of_values(x, s, q.lo, q.step, q.bits, clip, out)


def _fast_llrs(q: Quantizer, x_hat: object, sigma: object, clip: float) -> FloatArray | None:
    """:meth:`Quantizer.llrs` for the receive path's arguments (C-contiguous float64 arrays of
    one shape), checked in one kernel pass; ``None`` for anything else (the general path)."""
    if not (isinstance(x_hat, np.ndarray) and isinstance(sigma, np.ndarray)):
        return None
    if x_hat.dtype != np.float64 or sigma.dtype != np.float64 or x_hat.ndim < 1:
        return None
    if x_hat.shape != sigma.shape or not (x_hat.flags.c_contiguous and sigma.flags.c_contiguous):
        return None
    flat_x, flat_s = x_hat.reshape(-1), sigma.reshape(-1)
    bad = kernels._bad_llr_inputs(flat_x, flat_s)
    if bad == 1:
        raise InputError("x_hat must be finite")
    if bad == 2:
        raise InputError("sigma must be finite and >= 0")
    out = np.empty((flat_x.size, q.bits))
    _run_llrs(q, flat_x, flat_s, clip, out)
    return out.reshape(*x_hat.shape[:-1], x_hat.shape[-1] * q.bits)


def _real_array(a: object, what: str) -> FloatArray:
    """``a`` as a float64 array; integers and floats pass, anything else is an InputError."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu":
        raise InputError(f"{what} must hold real numbers, got dtype {arr.dtype}")
    return np.asarray(arr, dtype=np.float64)
