"""Numba kernel of the rc decoder's joint step (private; arrays only): the keys of a frame
that a lone syndrome slice could not decode alone, decoded together over the skeleton's
rigid bones.

In a frame whose packets were all lost, every key may have one slice and an estimate too
poor to choose among the coset's candidates (an outage of many frames: the estimate is
0.2-1 m off), and no known joint of the frame anchors it. But the true keys are a bone's
length apart, and wrong candidates almost never are (a wrong candidate of a child lies on
the shell of its bone's length about its parent's true position with a chance of a few in a
hundred, and a whole chain of them much more rarely). So the keys' best candidates (what
their ML search scored, anchors to known joints included) become the states of a tree of
keys, whose edges are the rigid bones between them, and sum-product on the tree gives each
key's marginal posterior over its candidates, plus an ``other`` state: the mass of the
candidates the search scored but did not keep, which matches any bone with the density
``other_logdens``. ``tests/naive.py``: ``joint_bones``, by enumerating every assignment.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import jit


@jit
def _pair(va, vb, length, bone_sd, nu):
    """Log density (up to a constant) of two candidates' distance under a bone."""
    dx = va[0] - vb[0]
    dy = va[1] - vb[1]
    dz = va[2] - vb[2]
    e = (math.sqrt(dx * dx + dy * dy + dz * dz) - length) / bone_sd
    return -0.5 * (nu + 1.0) * math.log1p(e * e / nu)


@jit
def _lse_add(a, b):
    if a == -np.inf:
        return b
    if b == -np.inf:
        return a
    if a > b:
        return a + math.log1p(math.exp(b - a))
    return b + math.log1p(math.exp(a - b))


@jit
def _joint_tree(
    cand, unary, cnt, parent, length, order, bone_sd, nu, other_logdens, best_out, post_out
):
    """Marginal posteriors of the nodes of a forest (sum-product, exact on trees).

    Node ``i`` has ``cnt[i]`` candidates ``cand[i, :cnt[i]]`` (values) with log weights
    ``unary[i, :cnt[i]]``, and the ``other`` state with log weight ``unary[i, T]`` (T =
    ``cand.shape[1]``; ``-inf``: none). ``parent[i]``: its parent node (-1: a root), a bone
    of ``length[i]`` away; ``order``: every node after its parent. Writes each node's most
    probable state (``T``: other) and its posterior."""
    n, t = cand.shape[0], cand.shape[1]
    s = t + 1
    up = np.full((n, s), -np.inf)  # belief from below: unary + children's messages
    msg = np.full((n, s), -np.inf)  # node -> its parent, over the parent's states
    down = np.zeros((n, s))  # parent -> node, over the node's states
    pw = np.zeros((n, s, s))  # node's bone: log potential of (parent state, node state)
    for i in range(n):
        for a in range(cnt[i]):
            up[i, a] = unary[i, a]
        up[i, t] = unary[i, t]
    for r in range(n - 1, -1, -1):  # children before parents
        i = order[r]
        p = parent[i]
        if p < 0:
            continue
        for b in range(s):
            if b < t and b >= cnt[p]:
                continue
            hi = -np.inf
            for a in range(s):
                if up[i, a] == -np.inf:
                    continue
                if a == t or b == t:
                    w = other_logdens
                else:
                    w = _pair(cand[p, b], cand[i, a], length[i], bone_sd, nu)
                pw[i, b, a] = w
                hi = max(hi, up[i, a] + w)
            acc = 0.0
            for a in range(s):
                if up[i, a] > -np.inf:
                    acc += math.exp(up[i, a] + pw[i, b, a] - hi)
            msg[i, b] = hi + math.log(acc) if hi > -np.inf else -np.inf
        for b in range(s):
            up[p, b] += msg[i, b]
    for r in range(n):  # parents before children
        i = order[r]
        p = parent[i]
        if p >= 0:
            for a in range(s):
                if a < t and a >= cnt[i]:
                    down[i, a] = -np.inf
                    continue
                hi = -np.inf
                for b in range(s):
                    if up[p, b] > -np.inf and msg[i, b] > -np.inf:
                        # the parent without this child's message
                        hi = max(hi, up[p, b] + down[p, b] - msg[i, b] + pw[i, b, a])
                acc = 0.0
                for b in range(s):
                    if up[p, b] > -np.inf and msg[i, b] > -np.inf:
                        acc += math.exp(up[p, b] + down[p, b] - msg[i, b] + pw[i, b, a] - hi)
                acc = hi + math.log(acc) if hi > -np.inf else -np.inf
                down[i, a] = acc
        tot = -np.inf
        best, best_v = t, -np.inf
        for a in range(s):
            v = up[i, a] + down[i, a]
            tot = _lse_add(tot, v)
            if v > best_v:
                best, best_v = a, v
        best_out[i] = best
        post_out[i] = math.exp(best_v - tot) if tot > -np.inf else 0.0
