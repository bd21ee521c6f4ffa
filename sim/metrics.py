"""What the evaluation reports, computed from the receiver's output and the original."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass
class Metrics:
    mpjpe_mm: float  # mean per-joint position error over all frames and joints
    mpjpe_mm_p95: float  # 95th percentile of the per-frame MPJPE
    mpjpe_mm_max: float  # worst frame's MPJPE
    velocity_err_mm: float  # mean per-joint error of frame-to-frame displacement
    exact_share: float  # lost keys recovered bit-exactly / lost keys
    lost_share: float  # keys not received / keys
    frames: int

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def position_metrics(out: FloatArray, ref: FloatArray) -> tuple[float, float, float, float]:
    """MPJPE mean, p95, max (per frame) and velocity error, in mm; arrays ``(F, J, 3)`` in m."""
    err = np.linalg.norm(out - ref, axis=-1) * 1000.0
    per_frame = err.mean(axis=1)
    if len(out) > 1:
        vel = np.linalg.norm(np.diff(out, axis=0) - np.diff(ref, axis=0), axis=-1) * 1000.0
        v = float(vel.mean())
    else:
        v = 0.0
    return float(err.mean()), float(np.percentile(per_frame, 95)), float(per_frame.max()), v
