"""Vectorised rotation helpers (matrices act on column vectors, angles in degrees at the edges).

Conventions
-----------
A channel order such as ``"ZXY"`` means ``R = Rz @ Rx @ Ry``: the BVH convention, where the
channels listed first are the outermost rotations. Acclaim ASF ``axis ... XYZ`` means the X
rotation is applied first, which is ``R = Rz @ Ry @ Rx``, i.e. channel order ``"ZYX"``; the ASF
reader reverses its strings before calling these helpers.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, angle_rad: FloatArray) -> FloatArray:
    """Rotation matrices about one principal axis; shape ``angle.shape + (3, 3)``."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i = _AXIS[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(angles_deg: FloatArray, order: str) -> FloatArray:
    """Matrices ``R0 @ R1 @ R2`` for angles ``(..., 3)`` given in ``order`` (e.g. ``"ZXY"``)."""
    ang = np.radians(np.asarray(angles_deg, dtype=np.float64))
    r = axis_rotation(order[0], ang[..., 0])
    r = r @ axis_rotation(order[1], ang[..., 1])
    return r @ axis_rotation(order[2], ang[..., 2])


def matrix_to_euler(mat: FloatArray, order: str) -> FloatArray:
    """Inverse of :func:`euler_to_matrix` for any of the 6 Tait-Bryan orders; degrees ``(..., 3)``.

    Uses the standard decomposition with the middle angle in [-90, 90]. At gimbal lock the
    third angle is set to zero and the first absorbs the rotation, so the matrix is reproduced.
    """
    m = np.asarray(mat, dtype=np.float64)
    i, j, k = (_AXIS[c] for c in order)
    if len({i, j, k}) != 3:
        raise ValueError(f"rotation order {order!r} must name three different axes")
    # parity +1 for cyclic orders (XYZ, YZX, ZXY), -1 otherwise
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    # R = Ri(a) Rj(b) Rk(c):  R[i, k] = sign * sin(b)
    sb = np.clip(sign * m[..., i, k], -1.0, 1.0)
    b = np.arcsin(sb)
    cb = np.cos(b)
    lock = cb < 1e-9
    a = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    c = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    if np.any(lock):
        # c = 0; recover a from the 2x2 block that stays well defined
        a_lock = np.arctan2(sign * m[..., k, j], m[..., j, j])
        a = np.where(lock, a_lock, a)
        c = np.where(lock, 0.0, c)
    return np.degrees(np.stack([a, b, c], axis=-1))


def matrix_to_quat(mat: FloatArray) -> FloatArray:
    """Unit quaternions ``(..., 4)`` as ``(w, x, y, z)`` with ``w >= 0``.

    Uses Shepperd's method: of the four algebraically equal formulas, each element takes the
    one whose pivot is largest, which keeps every branch numerically stable.
    """
    m = np.asarray(mat, dtype=np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    pivots = np.stack(
        [
            1.0 + tr,
            1.0 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1.0 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1.0 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        axis=-1,
    )
    best = np.argmax(pivots, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(pivots, best[..., None], -1)[..., 0], 1e-300))
    d21, d02, d10 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    s01, s02, s12 = (
        m[..., 0, 1] + m[..., 1, 0],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 2] + m[..., 2, 1],
    )
    branches = [
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        np.stack([d21 / s, s / 4, s01 / s, s02 / s], -1),
        np.stack([d02 / s, s01 / s, s / 4, s12 / s], -1),
        np.stack([d10 / s, s02 / s, s12 / s, s / 4], -1),
    ]
    q = np.choose(best[..., None], branches)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrices from quaternions ``(w, x, y, z)``; the input need not be normalised."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def slerp(q0: FloatArray, q1: FloatArray, t: FloatArray) -> FloatArray:
    """Spherical interpolation between quaternion arrays, ``t`` broadcast over the last axis."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    t = np.asarray(t, dtype=np.float64)[..., None]
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1 - t, np.sin((1 - t) * theta) / safe)
    w1 = np.where(small, t, np.sin(t * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)
