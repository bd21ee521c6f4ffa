"""Numba kernel of :mod:`codec.curves` (private; arrays only; ``estimate_lost`` checks them).

Its test oracle is the numpy pair ``find_neighbours`` / ``interpolate`` in ``tests/naive.py``,
which it matches to rounding.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import jit


@jit
def _bad_keys(cols, n_keys, floor):
    """0 if every ``cols[i]`` is in ``[0, n_keys)`` and every ``floor[i]`` finite and >= 0;
    1 if a column is out of range, 2 if a floor is bad (one pass, no temporaries: the
    wrapper's check on the hot path)."""
    for i in range(cols.shape[0]):
        if not 0 <= cols[i] < n_keys:
            return 1
    for i in range(floor.shape[0]):
        if not 0.0 <= floor[i] < math.inf:
            return 2
    return 0


@jit
def _unwrap(ref, v, period):
    return v - period * np.round((v - ref) / period)


@jit
def _interp(
    have, values, center, cols, wrap, floor, scale_c, sa, sb, sd, se, tiny, tu, est, sigma, held
):
    """Per lost key ``cols[i]``: the Bezier estimate at row ``center`` of a window of frames
    and its sigma (the window is a ring whose rows are its frames in order); ``tu``: the
    reference frames (1/30 s, the rate the error model was fitted at) in one frame."""
    frame_of = np.arange(have.shape[0])
    tmp = np.empty((4, 3))
    for i in range(cols.shape[0]):
        _interp_key(
            have, values, frame_of, 0, have.shape[0], center, cols[i], wrap[i], floor[i],
            scale_c, sa, sb, sd, se, tiny, tu, est, sigma, held, i, tmp,
        )  # fmt: skip


@jit
def _interp_ring(
    have, values, frame_of, t, back, ahead, cols, wrap, floor,
    scale_c, sa, sb, sd, se, tiny, tu, est, sigma, held,
):  # fmt: skip
    """:func:`_interp` for frame ``t`` straight from a decoder's ring (row ``f % R`` holds
    frame ``f`` when ``frame_of[f % R] == f``), over frames ``t - back .. t + ahead``,
    without copying that window; ``wrap`` and ``floor`` are per key."""
    tmp = np.empty((4, 3))
    for i in range(cols.shape[0]):
        c = cols[i]
        _interp_key(
            have, values, frame_of, t - back, back + ahead + 1, back, c, wrap[c], floor[c],
            scale_c, sa, sb, sd, se, tiny, tu, est, sigma, held, i, tmp,
        )  # fmt: skip


@jit
def _known(have, frame_of, t0, r, c):
    """Whether window row ``r`` (frame ``t0 + r``) holds key ``c``."""
    f = t0 + r
    s = f % have.shape[0]
    return frame_of[s] == f and have[s, c]


# A one-sided (held) key's sigma grows with its distance to its nearest key times the speed
# there (from the two nearest keys on that side; HOLD_SPEED_UNKNOWN where that side has one
# key only) plus HOLD_SPEED. Metres a reference frame (1/30 s: the kernels count distances
# and speeds in those at any rate, codec.curves), fitted at 30 fps on the tuning clips
# (README "Coding gain"): 3 mm and 1 cm a frame. With a known future only,
# sigma used to be 1 cm a frame whatever the speed, and 28 % of such estimates were off by
# more than 4 sigmas (the rc decoder then took a wrong coset member); with an unknown
# speed taken as 0, a stream's start held 95 frames away from its first key got 0.29 m
# where it was 3 m off, and the ldpc plausibility check refused every right decode. (Fitted
# for keys held still; coasting keys are closer, most near their key: halving the speed
# term was measured and changed nothing, README "Coding gain".)
HOLD_SPEED = 0.003
HOLD_SPEED_UNKNOWN = 0.01
# The same for angle keys (a root rotation, degrees): not fitted, since no shared clip has
# one; a person turns at up to about 90 degrees/s, 3 degrees a frame at 30 fps.
HOLD_TURN = 0.3
HOLD_TURN_UNKNOWN = 3.0
# A one-sided key is not held still but carried on at the speed of its side's two nearest
# keys, damped: ``v_near + v * HOLD_TAU * (1 - exp(-d / HOLD_TAU))`` at ``d`` reference
# frames, so it moves at most ``HOLD_TAU`` frames' worth however long the outage (a limb
# decelerates; an undamped line runs off). Reference frames (1/30 s), chosen on the tuning
# clips at 30 fps (README "Coding gain": 15 beat 5 and a plain hold for every strategy at
# 74 %/35 and 50 %/10).
HOLD_TAU = 15.0
# ...and goes at most this far from its nearest key (metres; degrees for angle keys): the two
# keys it coasts from may be a glitch of the capture (003_02 jumps 0.75 m in a frame) or a
# wrong decode, and tau times such a speed is metres. 0.5 m costs nothing measurable on the
# tuning clips (0.25 and 0.1 m did: README "Coding gain"); the angle cap is not fitted.
HOLD_REACH = 0.5
HOLD_REACH_TURN = 45.0


@jit
def _held(fl, v_near, v_far, has_far, span, dist, wrap_c, tu):
    """A value ``dist`` frames beyond its nearest key ``v_near``, away from that side's
    next key ``v_far`` (if ``has_far``; ``span`` frames beyond it), and its sigma: the
    damped extrapolation of HOLD_TAU, at most HOLD_REACH away (``v_near`` itself where the
    side has one key), with sigma ``fl + (speed + HOLD_SPEED) * dist`` (HOLD_SPEED_UNKNOWN
    for the speed of a one-key side; the HOLD_TURN constants for angle keys). Distances
    and speeds in reference frames: ``tu`` of them in a frame."""
    vel = np.nan
    dist = dist * tu
    if has_far:
        if wrap_c:
            v_far = _unwrap(v_near, v_far, 360.0)
        vel = (v_near - v_far) / max(span, 1) / tu
        sp = abs(vel)
    else:
        sp = HOLD_TURN_UNKNOWN if wrap_c else HOLD_SPEED_UNKNOWN
    if sp != sp:
        sp = 0.0
    sigma = fl + (sp + (HOLD_TURN if wrap_c else HOLD_SPEED)) * dist
    if not math.isfinite(vel):
        return v_near, sigma
    go = vel * HOLD_TAU * (1.0 - math.exp(-dist / HOLD_TAU))
    reach = HOLD_REACH_TURN if wrap_c else HOLD_REACH
    return v_near + min(max(go, -reach), reach), sigma


@jit
def _interp_key(
    have, values, frame_of, t0, w_rows, center, c, wrap_c, fl,
    scale_c, sa, sb, sd, se, tiny, tu, est, sigma, held, i, tmp,
):  # fmt: skip
    """Key ``c`` at window row ``center`` into row ``i`` of ``est``, ``sigma``, ``held``;
    window row ``r`` is ring row ``(t0 + r) % R``; ``tmp`` is (4, 3) scratch."""
    n_rows = have.shape[0]
    # nearest two known keys before and after
    p1 = p2 = n1 = n2 = 0
    hp1 = hp2 = hn1 = hn2 = False
    for r in range(center - 1, -1, -1):
        if _known(have, frame_of, t0, r, c):
            if not hp1:
                p1, hp1 = r - center, True
            else:
                p2, hp2 = r - center, True
                break
    for r in range(center + 1, w_rows):
        if _known(have, frame_of, t0, r, c):
            if not hn1:
                n1, hn1 = r - center, True
            else:
                n2, hn2 = r - center, True
                break
    held[i] = (hp1 and not hn1) or (hn1 and not hp1)
    if not hp1 and not hn1:
        for a in range(3):
            est[i, a] = np.nan
            sigma[i, a] = 1.0
        return
    both = hp1 and hn1
    h = float(n1 - p1) if both else 1.0
    sp1 = (t0 + center + p1) % n_rows
    sn1 = (t0 + center + n1) % n_rows
    sp2 = (t0 + center + p2) % n_rows
    sn2 = (t0 + center + n2) % n_rows
    speed2 = 0.0
    for a in range(3):
        v0 = values[sp1, c, a] if hp1 else np.nan
        v3 = values[sn1, c, a] if hn1 else np.nan
        vm = values[sp2, c, a] if hp2 else np.nan
        vn = values[sn2, c, a] if hn2 else np.nan
        if wrap_c and hp1:
            v3 = _unwrap(v0, v3, 360.0)
            vm = _unwrap(v0, vm, 360.0)
            vn = _unwrap(v3, vn, 360.0)
        tmp[0, a], tmp[1, a], tmp[2, a], tmp[3, a] = v0, v3, vm, vn  # p0, p3, pm, pn
        speed2 += (v3 - v0) ** 2
    speed = math.sqrt(speed2) / h
    near = float(min(-p1, n1))
    for a in range(3):
        v0, v3, vm, vn = tmp[0, a], tmp[1, a], tmp[2, a], tmp[3, a]
        if hp1 and not hn1:
            est[i, a], sigma[i, a] = _held(fl, v0, vm, hp2, p1 - p2, -p1, wrap_c, tu)
        elif hn1 and not hp1:
            est[i, a], sigma[i, a] = _held(fl, v3, vn, hn2, n2 - n1, n1, wrap_c, tu)
        else:
            chord = (v3 - v0) / h
            m0 = (v3 - vm) / max(n1 - p2, 1) if hp2 else chord
            m1 = (vn - v0) / max(n2 - p1, 1) if hn2 else chord
            u = -p1 / h
            b1 = v0 + m0 * h / 3.0
            b2 = v3 - m1 * h / 3.0
            est[i, a] = (
                (1 - u) ** 3 * v0 + 3 * (1 - u) ** 2 * u * b1 + 3 * (1 - u) * u * u * b2 + u**3 * v3
            )
            bend = abs(m1 - m0) * ((-p1) * n1 / h)
            # gaps and speeds in reference frames (bend is a length, the same at any rate)
            model = (
                scale_c
                * max(bend + 0.5 * fl, tiny) ** sa
                * (h * tu) ** sb
                * (near * tu) ** sd
                * max(speed / tu, tiny) ** se
            )
            s = fl + model
            sigma[i, a] = 1.0 if s != s else s
        if wrap_c:
            est[i, a] = ((est[i, a] + 180.0) % 360.0) - 180.0
