"""Built-in procedural motions, so a fresh clone has real motion to stream without data files.

``builtin:walk``, ``builtin:jump`` and ``builtin:flip`` are deterministic functions of time on
a CMU-like skeleton (hips with two hip joints and a spine, 5-bone legs and arms, metres, Y up,
facing +Z). They are smooth and physically plausible enough to exercise interpolation: the
flip rotates the whole body a full turn about the lateral axis in under a second, as fast as
the CMU 85_14 backflip.
"""

from __future__ import annotations

import numpy as np

from codec.errors import ConfigError
from codec.rotations import euler_to_matrix
from codec.skeleton import Motion, Skeleton

BUILTIN_FPS = 120.0
BUILTIN_SECONDS = 10.0
NAMES = ("walk", "jump", "flip")

_R = ("Zrotation", "Xrotation", "Yrotation")
_ROOT = ("Xposition", "Yposition", "Zposition", *_R)
# name, parent, offset (m); end sites marked with channels ()
_JOINTS: list[tuple[str, str | None, tuple[float, float, float], tuple[str, ...]]] = [
    ("hips", None, (0.0, 0.95, 0.0), _ROOT),
    ("lhip", "hips", (0.09, -0.06, 0.0), _R),
    ("lknee", "lhip", (0.0, -0.42, 0.0), _R),
    ("lankle", "lknee", (0.0, -0.41, 0.0), _R),
    ("ltoe", "lankle", (0.0, -0.05, 0.13), _R),
    ("ltoe_End", "ltoe", (0.0, 0.0, 0.05), ()),
    ("rhip", "hips", (-0.09, -0.06, 0.0), _R),
    ("rknee", "rhip", (0.0, -0.42, 0.0), _R),
    ("rankle", "rknee", (0.0, -0.41, 0.0), _R),
    ("rtoe", "rankle", (0.0, -0.05, 0.13), _R),
    ("rtoe_End", "rtoe", (0.0, 0.0, 0.05), ()),
    ("spine", "hips", (0.0, 0.12, -0.01), _R),
    ("chest", "spine", (0.0, 0.2, 0.0), _R),
    ("neck", "chest", (0.0, 0.2, 0.0), _R),
    ("head", "neck", (0.0, 0.1, 0.01), _R),
    ("head_End", "head", (0.0, 0.16, 0.02), ()),
    ("lshoulder", "chest", (0.04, 0.16, 0.0), _R),
    ("lelbow", "lshoulder", (0.16, 0.0, 0.0), _R),
    ("lwrist", "lelbow", (0.28, 0.0, 0.0), _R),
    ("lhand", "lwrist", (0.25, 0.0, 0.0), _R),
    ("lhand_End", "lhand", (0.08, 0.0, 0.0), ()),
    ("rshoulder", "chest", (-0.04, 0.16, 0.0), _R),
    ("relbow", "rshoulder", (-0.16, 0.0, 0.0), _R),
    ("rwrist", "relbow", (-0.28, 0.0, 0.0), _R),
    ("rhand", "rwrist", (-0.25, 0.0, 0.0), _R),
    ("rhand_End", "rhand", (-0.08, 0.0, 0.0), ()),
]


def builtin_skeleton() -> Skeleton:
    names = tuple(j[0] for j in _JOINTS)
    parents = tuple(-1 if j[1] is None else names.index(j[1]) for j in _JOINTS)
    return Skeleton(names, parents, np.array([j[2] for j in _JOINTS]), tuple(j[3] for j in _JOINTS))


def _smooth(x: np.ndarray) -> np.ndarray:
    """0 -> 1 smoothstep on [0, 1], clamped."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def builtin_motion(name: str, fps: float = BUILTIN_FPS, seconds: float = BUILTIN_SECONDS) -> Motion:
    """One of :data:`NAMES` as a :class:`~codec.skeleton.Motion` (ZXY Euler angles, degrees)."""
    if name not in NAMES:
        raise ConfigError(f"unknown built-in motion {name!r}; expected one of {', '.join(NAMES)}")
    sk = builtin_skeleton()
    n = int(round(seconds * fps))
    t = np.arange(n) / fps
    ang = {j: np.zeros((n, 3)) for j in sk.names}  # (Z, X, Y) degrees per joint
    root = np.zeros((n, 3))
    root[:, 1] = 0.95
    ph = 2 * np.pi * t / 1.1  # a 1.1 s gait cycle drives the limbs of every motion
    # walk-like limb swing, scaled per motion below
    hip_l, hip_r = 28 * np.sin(ph), 28 * np.sin(ph + np.pi)
    knee_l = 35 * np.maximum(0, np.sin(ph - 1.2)) + 5
    knee_r = 35 * np.maximum(0, np.sin(ph + np.pi - 1.2)) + 5
    if name == "walk":
        root[:, 2] = 1.3 * t
        root[:, 1] += 0.025 * np.cos(2 * ph)
        ang["hips"][:, 2] = 6 * np.sin(ph)  # pelvis yaw
        ang["hips"][:, 0] = 3 * np.sin(ph)
        ang["lhip"][:, 1], ang["rhip"][:, 1] = -hip_l, -hip_r
        ang["lknee"][:, 1], ang["rknee"][:, 1] = knee_l, knee_r
        ang["lankle"][:, 1] = -8 * np.sin(ph - 0.5)
        ang["rankle"][:, 1] = -8 * np.sin(ph + np.pi - 0.5)
        ang["lshoulder"][:, 0], ang["rshoulder"][:, 0] = -70.0, 70.0
        ang["lshoulder"][:, 2] = ang["rshoulder"][:, 2] = 0.0
        ang["lshoulder"][:, 1], ang["rshoulder"][:, 1] = 20 * np.sin(ph + np.pi), 20 * np.sin(ph)
        ang["lelbow"][:, 2] = -15 - 10 * np.sin(ph)
        ang["relbow"][:, 2] = 15 - 10 * np.sin(ph)
        ang["chest"][:, 2] = -4 * np.sin(ph)
        ang["head"][:, 1] = 3 * np.sin(2 * ph)
    else:
        period = 2.5  # one jump (or flip) every 2.5 s
        u = (t % period) / period
        crouch = np.exp(-(((u - 0.25) / 0.08) ** 2)) + np.exp(-(((u - 0.72) / 0.07) ** 2))
        air = np.clip((u - 0.33) / 0.34, 0, 1)
        airborne = (u > 0.33) & (u < 0.67)
        height = np.where(airborne, 4 * air * (1 - air), 0.0)
        root[:, 1] = 0.95 - 0.25 * crouch + (0.55 if name == "jump" else 0.9) * height
        root[:, 2] = 0.2 * np.sin(2 * np.pi * t / 10.0)
        tuck = np.where(airborne, np.sin(np.pi * air), 0.0)
        bend = np.maximum(crouch, (0.6 if name == "jump" else 1.2) * tuck)
        ang["lhip"][:, 1] = ang["rhip"][:, 1] = -70 * bend
        ang["lknee"][:, 1] = ang["rknee"][:, 1] = 110 * bend
        ang["lankle"][:, 1] = ang["rankle"][:, 1] = -30 * crouch
        ang["spine"][:, 1] = 20 * crouch
        arm = 150 * _smooth((u - 0.2) / 0.15) * (1 - _smooth((u - 0.65) / 0.15))
        ang["lshoulder"][:, 0] = -70 + arm * 0.1
        ang["rshoulder"][:, 0] = 70 - arm * 0.1
        ang["lshoulder"][:, 1] = ang["rshoulder"][:, 1] = -arm
        ang["lelbow"][:, 2] = -20 * crouch
        ang["relbow"][:, 2] = 20 * crouch
        if name == "flip":
            # a full backwards turn about the lateral (X) axis while airborne
            ang["hips"][:, 1] = -360 * _smooth(air) * (u > 0.33)
        else:
            ang["hips"][:, 2] = 90 * _smooth(air) * (u > 0.33)  # a quarter-turn jump
    euler = np.stack([ang[j] for j in sk.names], axis=1)
    rot = euler_to_matrix(euler, "ZXY")
    for j in range(sk.n_joints):
        if not sk.channels[j]:
            rot[:, j] = np.eye(3)
            euler[:, j] = 0
    trans = np.broadcast_to(sk.offsets, (n, sk.n_joints, 3)).copy()
    trans[:, 0] = root
    return Motion(sk, fps, rot, trans, None, f"builtin:{name}")
