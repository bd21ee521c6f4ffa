"""Unity's humanoid skeleton (the bones VMC speaks of), the coordinate conversion to ours, and
the table that maps a streamed skeleton's joint names to humanoid bones.

Coordinates. VMC carries Unity's frame: left-handed, Y up, X to the avatar's right when it
faces +Z, metres. This project's frame (BVH's and the CMU clips'): right-handed, Y up, a
performer facing +Z has their left side at +X, metres. The two differ by a mirror of the X
axis, ``M = diag(-1, 1, 1)``, so a Unity position ``(x, y, z)`` is ours ``(-x, y, z)``, and a
Unity rotation ``R`` is ours ``M R M``; for a quaternion ``(qx, qy, qz, qw)`` that is
``(qx, -qy, -qz, qw)`` (a mirror flips the sense of rotation about the axes it does not
negate). The map is its own inverse, so the same two functions go both ways. An avatar's
LeftHand, at Unity -X, lands at our +X, where a CMU skeleton keeps its left hand.
"""

from __future__ import annotations

import json
import re
from collections.abc import Collection
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from codec.errors import ConfigError

FloatArray = NDArray[np.float64]

MIRROR = np.diag([-1.0, 1.0, 1.0])


def _fingers(side: str) -> list[tuple[str, str]]:
    out = []
    for finger in ("Thumb", "Index", "Middle", "Ring", "Little"):
        parent = f"{side}Hand"
        for part in ("Proximal", "Intermediate", "Distal"):
            name = f"{side}{finger}{part}"
            out.append((name, parent))
            parent = name
    return out


#: Unity's HumanBodyBones with their parents, parents first (a pre-order of the tree)
HUMANOID_PARENTS: dict[str, str | None] = dict(
    [
        ("Hips", None),
        ("LeftUpperLeg", "Hips"),
        ("LeftLowerLeg", "LeftUpperLeg"),
        ("LeftFoot", "LeftLowerLeg"),
        ("LeftToes", "LeftFoot"),
        ("RightUpperLeg", "Hips"),
        ("RightLowerLeg", "RightUpperLeg"),
        ("RightFoot", "RightLowerLeg"),
        ("RightToes", "RightFoot"),
        ("Spine", "Hips"),
        ("Chest", "Spine"),
        ("UpperChest", "Chest"),
        ("Neck", "UpperChest"),
        ("Head", "Neck"),
        ("LeftEye", "Head"),
        ("RightEye", "Head"),
        ("Jaw", "Head"),
        ("LeftShoulder", "UpperChest"),
        ("LeftUpperArm", "LeftShoulder"),
        ("LeftLowerArm", "LeftUpperArm"),
        ("LeftHand", "LeftLowerArm"),
        *_fingers("Left"),
        ("RightShoulder", "UpperChest"),
        ("RightUpperArm", "RightShoulder"),
        ("RightLowerArm", "RightUpperArm"),
        ("RightHand", "RightLowerArm"),
        *_fingers("Right"),
    ]
)
HUMANOID_BONES = tuple(HUMANOID_PARENTS)


def present_parent(bone: str, present: Collection[str]) -> str | None:
    """The nearest ancestor of ``bone`` in the humanoid tree that is in ``present`` (a sender
    that leaves out Chest hangs UpperChest on Spine); ``None`` for Hips."""
    p = HUMANOID_PARENTS[bone]
    while p is not None and p not in present:
        p = HUMANOID_PARENTS[p]
    return p


# -- coordinates ----------------------------------------------------------------------------


def convert_position(p: FloatArray) -> FloatArray:
    """Unity <-> ours for positions ``(..., 3)`` (its own inverse: X negated)."""
    out = np.array(p, dtype=np.float64)
    out[..., 0] *= -1.0
    return out


def convert_quat(q: FloatArray) -> FloatArray:
    """Unity <-> ours for quaternions ``(..., 4)`` in VMC's order ``(qx, qy, qz, qw)``
    (its own inverse: qy and qz negated)."""
    out = np.array(q, dtype=np.float64)
    out[..., 1] *= -1.0
    out[..., 2] *= -1.0
    return out


def quat_xyzw_to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(qx, qy, qz, qw)`` (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat_xyzw(m: FloatArray) -> FloatArray:
    """Quaternions ``(..., 4)`` as ``(qx, qy, qz, qw)``, ``qw >= 0``, from rotation matrices."""
    from codec.rotations import matrix_to_quat  # (w, x, y, z)

    wxyz = matrix_to_quat(np.asarray(m, dtype=np.float64))
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


# -- names: a streamed skeleton's joints -> humanoid bones ---------------------------------

# Joint names of the skeletons this project meets, lower-cased, with any prefix such as
# "mixamorig:" or "Neo_" stripped (see :func:`normalise_name`). Keys that are humanoid bone
# names already (Mixamo-like rigs use many of them) match themselves, case-insensitively.
_CMU_ASF = {
    "root": "Hips",
    "lfemur": "LeftUpperLeg",
    "ltibia": "LeftLowerLeg",
    "lfoot": "LeftFoot",
    "ltoes": "LeftToes",
    "rfemur": "RightUpperLeg",
    "rtibia": "RightLowerLeg",
    "rfoot": "RightFoot",
    "rtoes": "RightToes",
    "lowerback": "Spine",
    "upperback": "Chest",
    "thorax": "UpperChest",
    "lowerneck": "Neck",
    "head": "Head",
    "lclavicle": "LeftShoulder",
    "lhumerus": "LeftUpperArm",
    "lradius": "LeftLowerArm",
    "lwrist": "LeftHand",
    "rclavicle": "RightShoulder",
    "rhumerus": "RightUpperArm",
    "rradius": "RightLowerArm",
    "rwrist": "RightHand",
}
_CMU_BVH = {  # the CMU conversions with hip/abdomen/chest names (03_03)
    "hip": "Hips",
    "abdomen": "Spine",
    "chest": "Chest",
    "neck": "Neck",
    "lefteye": "LeftEye",
    "righteye": "RightEye",
    "lcollar": "LeftShoulder",
    "lshldr": "LeftUpperArm",
    "lforearm": "LeftLowerArm",
    "lhand": "LeftHand",
    "rcollar": "RightShoulder",
    "rshldr": "RightUpperArm",
    "rforearm": "RightLowerArm",
    "rhand": "RightHand",
    "lthigh": "LeftUpperLeg",
    "lshin": "LeftLowerLeg",
    "rthigh": "RightUpperLeg",
    "rshin": "RightLowerLeg",
    **{f"{s}{f}{i}": f"{side}{F}{part}"
       for s, side in (("l", "Left"), ("r", "Right"))
       for f, F in (("thumb", "Thumb"), ("index", "Index"), ("mid", "Middle"),
                    ("ring", "Ring"), ("pinky", "Little"))
       for i, part in ((1, "Proximal"), (2, "Intermediate"), (3, "Distal"))},
}  # fmt: skip
_MIXAMO = {  # Mixamo / Neo (85_14) names that differ from the humanoid ones
    "leftupleg": "LeftUpperLeg",
    "leftleg": "LeftLowerLeg",
    "lefttoebase": "LeftToes",
    "rightupleg": "RightUpperLeg",
    "rightleg": "RightLowerLeg",
    "righttoebase": "RightToes",
    "spine1": "Chest",
    "spine2": "UpperChest",
    "leftarm": "LeftUpperArm",
    "leftforearm": "LeftLowerArm",
    "rightarm": "RightUpperArm",
    "rightforearm": "RightLowerArm",
}
_BUILTIN = {  # sim.synth's built-in skeleton
    "hips": "Hips",
    "lhip": "LeftUpperLeg",
    "lknee": "LeftLowerLeg",
    "lankle": "LeftFoot",
    "ltoe": "LeftToes",
    "rhip": "RightUpperLeg",
    "rknee": "RightLowerLeg",
    "rankle": "RightFoot",
    "rtoe": "RightToes",
    "spine": "Spine",
    "neck": "Neck",
    "lshoulder": "LeftShoulder",
    "lelbow": "LeftUpperArm",
    "lwrist": "LeftLowerArm",
    "rshoulder": "RightShoulder",
    "relbow": "RightUpperArm",
    "rwrist": "RightLowerArm",
}
#: the default table: normalised joint name -> humanoid bone (humanoid names map to themselves)
DEFAULT_MAP: dict[str, str] = {
    **{b.lower(): b for b in HUMANOID_BONES},
    **_BUILTIN,
    **_CMU_BVH,
    **_CMU_ASF,
    **_MIXAMO,
}

_PREFIX = re.compile(r"^(?:mixamorig\d*[:_]|neo_|cc_base_|bip\d*[ _])", re.IGNORECASE)
#: most entries a --vmc-map file may hold (a humanoid has 55 bones; a map file is small)
MAX_MAP_ENTRIES = 1024
MAX_MAP_BYTES = 1 << 20


def normalise_name(name: str) -> str:
    """A joint name as the table looks it up: a rig prefix stripped, lower case."""
    return _PREFIX.sub("", name).lower()


def humanoid_map(
    names: tuple[str, ...], overrides: dict[str, str | None] | None = None
) -> dict[int, str]:
    """Joint index -> humanoid bone for a skeleton with joint ``names``.

    The default table (:data:`DEFAULT_MAP`) is looked up with :func:`normalise_name`;
    ``overrides`` (exact joint names, from ``--vmc-map``) win, and a ``None`` value leaves a
    joint unmapped. A bone is given to one joint at most (the first in skeleton order).
    """
    overrides = overrides or {}
    lower = {normalise_name(n) for n in names}
    builtin = {"lhip", "lknee", "lankle"} <= lower  # sim.synth's joint names
    table = dict(DEFAULT_MAP)
    if builtin:  # its wrist is CMU's elbow: the built-in names win over the CMU ASF ones
        table.update(_BUILTIN)
    out: dict[int, str] = {}
    taken: set[str] = set()
    for j, n in enumerate(names):
        bone = overrides[n] if n in overrides else table.get(normalise_name(n))
        if bone is None or bone in taken:
            continue
        out[j] = bone
        taken.add(bone)
    if "Hips" not in taken:
        raise ConfigError(
            "no joint of the skeleton maps to the humanoid Hips; give a --vmc-map FILE.json "
            'such as {"my_root_joint": "Hips", ...}'
        )
    return out


def load_map(path: str | Path) -> dict[str, str | None]:
    """Read a ``--vmc-map`` file: a JSON object of joint name -> humanoid bone name or null."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{p}: cannot read the VMC map: {e.strerror}") from e
    if len(raw) > MAX_MAP_BYTES:
        raise ConfigError(f"{p}: a VMC map is at most {MAX_MAP_BYTES} bytes, got {len(raw)}")
    try:
        d = json.loads(raw)
    except (ValueError, RecursionError) as e:
        raise ConfigError(f"{p}: not JSON: {e}") from e
    if not isinstance(d, dict) or len(d) > MAX_MAP_ENTRIES:
        raise ConfigError(
            f"{p}: expected a JSON object of at most {MAX_MAP_ENTRIES} entries "
            '(joint name -> humanoid bone name or null), e.g. {"hip": "Hips"}'
        )
    out: dict[str, str | None] = {}
    for k, v in d.items():
        if v is not None and v not in HUMANOID_PARENTS:
            raise ConfigError(
                f"{p}: joint {k!r}: {v!r} is not a humanoid bone (expected one of "
                f"{', '.join(HUMANOID_BONES[:6])}, ... or null)"
            )
        out[k] = v
    return out
