"""Numba kernels of the stream decoder's per-frame bookkeeping (private; arrays only).

One call per frame instead of a dozen small numpy calls, whose fixed overhead dominated the
receive path on small rigs. ``tests/naive.py`` holds the numpy version each is tested
against (``finish_frame``).
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import jit

# JointStatus values (codec.stream.keys), as plain ints for the kernel
_INTERPOLATED = 2
_HELD = 3


@jit
def _finish_frame(
    vals, status, have, lost, est, held, fallback, key_joint, parents, keys_out, status_out,
    joint_out,
):  # fmt: skip
    """A frame's output keys, key status and joint status.

    ``vals (K, 3)``, ``status (K,)`` and ``have (K,)`` are the frame's ring row after
    recovery; ``lost (L,)`` the keys that were lost before it, with their interpolation
    ``est (L, 3)`` (NaN: no neighbour) and ``held (L,)``. A lost key still missing takes
    its estimate (INTERPOLATED, or HELD if only one side was known), or, without one, its
    ``fallback`` value (HELD). A joint's status is the worst of its keys', a joint without
    keys takes its parent's (the root's: HELD). Returns (held, interpolated) counts.
    """
    keys_out[:] = vals
    status_out[:] = status
    n_held = 0
    n_interp = 0
    for i in range(lost.shape[0]):
        c = lost[i]
        if have[c]:
            continue
        none = False
        for a in range(3):
            if est[i, a] != est[i, a]:
                none = True
        if none:
            keys_out[c] = fallback[c]
        else:
            keys_out[c] = est[i]
        if held[i] or none:
            status_out[c] = _HELD
            n_held += 1
        else:
            status_out[c] = _INTERPOLATED
            n_interp += 1
    joint_out[:] = -1
    for i in range(key_joint.shape[0]):
        j = key_joint[i]
        if status_out[i] > joint_out[j]:
            joint_out[j] = status_out[i]
    for j in range(joint_out.shape[0]):
        if joint_out[j] < 0:
            p = parents[j]
            joint_out[j] = joint_out[p] if p >= 0 else _HELD
    return n_held, n_interp


@jit
def _write_keys(vals, have, status, guess, slot, key_ids, new_vals, got):
    """A packet's keys into ring row ``slot``: each key not yet known there takes its value
    and status ``got``. A received key (``got`` 0) also replaces a guess (``guess``: a key
    recovered with free bits the estimate chose) whose value differs, and takes its
    status: a late genuine packet (jitter, reordering) corrects a wrong ML decode, which
    the early pass may have made before the packet came. A key known exactly (received,
    copied, rebuilt or decoded without free bits) is never replaced. Returns how many were
    already known (duplicates) and how many of those it corrected."""
    dup = 0
    fixed = 0
    for i in range(key_ids.shape[0]):
        c = key_ids[i]
        if have[slot, c]:
            dup += 1
            if got == 0 and guess[slot, c]:
                v = new_vals[i]
                old = vals[slot, c]
                if v[0] != old[0] or v[1] != old[1] or v[2] != old[2]:
                    vals[slot, c] = v
                    status[slot, c] = 0
                    fixed += 1
                guess[slot, c] = False
            continue
        vals[slot, c] = new_vals[i]
        have[slot, c] = True
        status[slot, c] = got
    return dup, fixed


@jit
def _write_redundancy(red, red_have, slot, offset, key_ids, new_red):
    """A packet's redundancy of one offset (``new_red (N, bytes)``) into ring row ``slot``."""
    for i in range(key_ids.shape[0]):
        c = key_ids[i]
        red[slot, offset, c] = new_red[i]
        red_have[slot, offset, c] = True


@jit
def _bone_anchors(keys, known, frame, parent, bone, child_ptr, child_idx, anc, alen, cnt):
    """Up to two known joints a rigid bone away from each key of ``keys``: its keyed parent
    (``parent``, ``bone``: the key's bone), then its children in key order (``child_idx
    [child_ptr[key]:child_ptr[key + 1]]``, each with its own bone). ``anc (L, 2, 3)`` and
    ``alen (L, 2)`` start at zero; ``cnt (L,)`` is written. ``tests/naive.py``:
    ``bone_anchors``."""
    for r in range(keys.shape[0]):
        key = keys[r]
        c = 0
        p = parent[key]
        if p >= 0 and known[p]:
            for a in range(3):
                anc[r, 0, a] = frame[p, a]
            alen[r, 0] = bone[key]
            c = 1
        for q in range(child_ptr[key], child_ptr[key + 1]):
            if c == 2:
                break
            ch = child_idx[q]
            if known[ch]:
                for a in range(3):
                    anc[r, c, a] = frame[ch, a]
                alen[r, c] = bone[ch]
                c += 1
        cnt[r] = c


@jit
def _broken_bones(keys, ok, values, known, frame, child, parent, bone, tol, bad):
    """The rc decoder's bone check of one decode call: ``bad (L,)`` is set for every key
    decoded here (``ok``, value ``values[i]`` for key ``keys[i]``) that lies more than
    ``tol`` off a rigid bone's length (``child``: each bone by its child key, ``parent``,
    ``bone``) from a joint of its frame known before the call (``known``, ``frame``) or
    decoded in it, and for that joint too if it was decoded here. ``tests/naive.py``:
    ``broken_bones``."""
    row = np.full(known.shape[0], -1, dtype=np.int64)
    for i in range(keys.shape[0]):
        if ok[i]:
            row[keys[i]] = i
    bad[:] = False
    for b in range(child.shape[0]):
        c = child[b]
        p = parent[c]
        rc = row[c]
        rp = row[p]
        if rc < 0 and rp < 0:
            continue
        if not ((known[c] or rc >= 0) and (known[p] or rp >= 0)):
            continue
        s = 0.0
        for a in range(3):
            xc = values[rc, a] if rc >= 0 else frame[c, a]
            xp = values[rp, a] if rp >= 0 else frame[p, a]
            s += (xc - xp) * (xc - xp)
        if abs(math.sqrt(s) - bone[c]) > tol:
            if rc >= 0:
                bad[rc] = True
            if rp >= 0:
                bad[rp] = True
