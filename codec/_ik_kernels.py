"""Numba kernels for forward and inverse kinematics (private; arrays only)."""

from __future__ import annotations

import numpy as np

from ._jit import jit


@jit
def _swing(a, b, out):
    """Smallest rotation taking direction ``a`` to direction ``b`` (3-vectors) into ``out``."""
    na = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    nb = np.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    if na < 1e-300 or nb < 1e-300:
        out[:, :] = 0.0
        out[0, 0] = out[1, 1] = out[2, 2] = 1.0
        return
    ax, ay, az = a[0] / na, a[1] / na, a[2] / na
    bx, by, bz = b[0] / nb, b[1] / nb, b[2] / nb
    vx, vy, vz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    c = ax * bx + ay * by + az * bz
    if c < -1.0 + 1e-12:
        # half turn about an axis perpendicular to a
        if abs(ax) < 0.9:
            hx, hy, hz = 1.0, 0.0, 0.0
        else:
            hx, hy, hz = 0.0, 1.0, 0.0
        px, py, pz = ay * hz - az * hy, az * hx - ax * hz, ax * hy - ay * hx
        n = np.sqrt(px * px + py * py + pz * pz)
        p = (px / n, py / n, pz / n)
        for i in range(3):
            for j in range(3):
                out[i, j] = 2.0 * p[i] * p[j] - (1.0 if i == j else 0.0)
        return
    k = 1.0 / (1.0 + c)
    out[0, 0] = 1.0 - (vy * vy + vz * vz) * k
    out[0, 1] = -vz + vx * vy * k
    out[0, 2] = vy + vx * vz * k
    out[1, 0] = vz + vx * vy * k
    out[1, 1] = 1.0 - (vx * vx + vz * vz) * k
    out[1, 2] = -vx + vy * vz * k
    out[2, 0] = -vy + vx * vz * k
    out[2, 1] = vx + vy * vz * k
    out[2, 2] = 1.0 - (vx * vx + vy * vy) * k


@jit
def _matmul(a, b, out):
    """``out = a @ b`` for 3x3 matrices (``out`` must not alias ``a`` or ``b``)."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@jit
def _fk(local, trans, parents, pos, glob):
    """Forward kinematics: global positions ``pos (F, J, 3)`` and rotations ``glob``."""
    for f in range(local.shape[0]):
        for j in range(local.shape[1]):
            p = parents[j]
            if p < 0:
                pos[f, j] = trans[f, j]
                glob[f, j] = local[f, j]
                continue
            for a in range(3):
                pos[f, j, a] = pos[f, p, a] + (
                    glob[f, p, a, 0] * trans[f, j, 0]
                    + glob[f, p, a, 1] * trans[f, j, 1]
                    + glob[f, p, a, 2] * trans[f, j, 2]
                )
            _matmul(glob[f, p], local[f, j], glob[f, j])


@jit
def _ik(pos, parents, rotates, planar, tgt_ptr, tgt_idx, tgt_off, root_rot, use_root_rot, local):
    """Local rotations ``local (F, J, 3, 3)`` reproducing global positions ``pos (F, J, 3)``.

    ``tgt_ptr/tgt_idx/tgt_off`` list, per joint, the descendants that pin its rotation and
    their rest offsets in its frame (see ``codec.skeleton.ik_plan``).
    """
    f_count, j_count = pos.shape[0], pos.shape[1]
    glob = np.empty((j_count, 3, 3))
    h = np.empty((3, 3))
    d = np.empty(3)
    dp = np.empty(3)
    r = np.empty((3, 3))
    for f in range(f_count):
        for j in range(j_count):
            p = parents[j]
            t0, t1 = tgt_ptr[j], tgt_ptr[j + 1]
            loc = local[f, j]
            if p < 0 and use_root_rot:
                loc[:, :] = root_rot[f]
            elif not rotates[j] or t1 == t0:
                loc[:, :] = 0.0
                loc[0, 0] = loc[1, 1] = loc[2, 2] = 1.0
            elif planar[j]:
                # weighted Procrustes (Kabsch): global rotation g with g @ off ~ (pos_c - pos_j)
                h[:, :] = 0.0
                for t in range(t0, t1):
                    c = tgt_idx[t]
                    w = 1.0 / max(
                        np.sqrt(tgt_off[t, 0] ** 2 + tgt_off[t, 1] ** 2 + tgt_off[t, 2] ** 2), 1e-9
                    )
                    for a in range(3):
                        d[a] = pos[f, c, a] - pos[f, j, a]
                    for a in range(3):
                        for b in range(3):
                            h[a, b] += w * tgt_off[t, a] * d[b]
                u, _, vt = np.linalg.svd(h)
                # g = V diag(1, 1, det(V U^T)) U^T
                v = vt.T
                det = np.linalg.det(v @ u.T)
                for a in range(3):
                    for b in range(3):
                        acc = 0.0
                        for k in range(3):
                            s = -1.0 if (k == 2 and det < 0) else 1.0
                            acc += v[a, k] * s * u[b, k]
                        r[a, b] = acc
                # local = parent_glob^T @ g
                if p >= 0:
                    _matmul(glob[p].T, r, loc)
                else:
                    loc[:, :] = r
            else:
                c = tgt_idx[t0]
                for a in range(3):
                    d[a] = pos[f, c, a] - pos[f, j, a]
                if p >= 0:
                    for a in range(3):
                        dp[a] = glob[p, 0, a] * d[0] + glob[p, 1, a] * d[1] + glob[p, 2, a] * d[2]
                else:
                    dp[:] = d
                _swing(tgt_off[t0], dp, loc)
            if p >= 0:
                _matmul(glob[p], loc, glob[j])
            else:
                glob[j] = loc


@jit
def _axis_matrix(axis, angle_deg, out):
    """Rotation by ``angle_deg`` degrees about principal axis ``axis`` (0, 1, 2 = X, Y, Z)."""
    a = np.radians(angle_deg)
    c, s = np.cos(a), np.sin(a)
    out[:, :] = 0.0
    j, k = (axis + 1) % 3, (axis + 2) % 3
    out[axis, axis] = 1.0
    out[j, j] = c
    out[k, k] = c
    out[j, k] = -s
    out[k, j] = s


@jit
def _euler_matrix(angles_deg, order, out, r0, r1, r01):
    """``R0 @ R1 @ R2`` for the three angles (degrees) about the axes ``order`` (ints)."""
    _axis_matrix(order[0], angles_deg[0], r0)
    _axis_matrix(order[1], angles_deg[1], r1)
    _matmul(r0, r1, r01)
    _axis_matrix(order[2], angles_deg[2], r0)
    _matmul(r01, r0, out)


@jit
def _all_finite(a):
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True


@jit
def _pose_from_positions(
    keys, tj, tk, redundant, rot_key, parents, rotates, planar, tgt_ptr, tgt_idx, tgt_off,
    offsets, gpos, root_rot, local, trans, pos, glob,
):  # fmt: skip
    """Frames of position keys ``(F, K, 3)`` -> local rotations by IK, then global positions
    by FK (bone lengths from the skeleton), in one pass. Joints ``tj`` take keys ``tk``;
    ``redundant`` joints sit on their parents; ``rot_key >= 0`` is the root's ZXY Euler key.
    Returns False (and leaves the outputs undefined) if the keys are not all finite."""
    f_count = keys.shape[0]
    zxy = np.array([2, 0, 1])
    r0 = np.empty((3, 3))
    r1 = np.empty((3, 3))
    r01 = np.empty((3, 3))
    for f in range(f_count):
        for i in range(tj.shape[0]):
            for a in range(3):
                gpos[f, tj[i], a] = keys[f, tk[i], a]
        for j in redundant:
            gpos[f, j] = gpos[f, parents[j]]
        if rot_key >= 0:
            _euler_matrix(keys[f, rot_key], zxy, root_rot[f], r0, r1, r01)
    if not _all_finite(gpos) or not _all_finite(root_rot):
        return False
    _ik(gpos, parents, rotates, planar, tgt_ptr, tgt_idx, tgt_off, root_rot, rot_key >= 0, local)
    for f in range(f_count):
        trans[f] = offsets
        trans[f, 0] = gpos[f, 0]
    _fk(local, trans, parents, pos, glob)
    return True


@jit
def _pose_from_euler(keys, key_joint, key_rot, orders, parents, offsets, local, trans, pos, glob):
    """Frames of hierarchical keys ``(F, K, 3)`` (the root's translation, Euler angles in
    degrees about each joint's ``orders`` axes) -> local transforms, then FK. Returns False
    if the keys are not all finite."""
    if not _all_finite(keys):
        return False
    r0 = np.empty((3, 3))
    r1 = np.empty((3, 3))
    r01 = np.empty((3, 3))
    for f in range(keys.shape[0]):
        trans[f] = offsets
        local[f] = 0.0
        for j in range(local.shape[1]):
            local[f, j, 0, 0] = local[f, j, 1, 1] = local[f, j, 2, 2] = 1.0
        for i in range(keys.shape[1]):
            j = key_joint[i]
            if key_rot[i]:
                _euler_matrix(keys[f, i], orders[j], local[f, j], r0, r1, r01)
            else:
                trans[f, 0] = keys[f, i]
    _fk(local, trans, parents, pos, glob)
    return True
