"""Keys: the per-frame values a strategy sends, and how frames are rebuilt from them.

Two representations, as in the paper:

* ``positions`` (the "IK representation"): one TRANSLATION key per joint, its global
  position; joints that sit exactly on their parent (zero offset, no position channel) are
  skipped because their position is their parent's. A ROTATION key for the root is added only
  when the skeleton cannot fix the root's orientation from positions (see
  :mod:`codec.skeleton`). The receiver rebuilds local rotations by IK.
* ``fk`` (the baselines' hierarchical keys): the root's translation (TRANSLATION) and one
  ROTATION key per rotating joint (its Euler angles in the joint's channel order, degrees).
  The receiver runs forward kinematics, so an error in a parent moves every child.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..rotations import euler_to_matrix, matrix_to_euler
from ..skeleton import IkPlan, Motion, Skeleton, forward_kinematics, ik_plan, inverse_kinematics

FloatArray = NDArray[np.float64]


class KeyType(enum.IntEnum):
    ROTATION = 0
    TRANSLATION = 1


class JointStatus(enum.IntEnum):
    """How the receiver obtained a key of an output frame."""

    RECEIVED = 0
    RECOVERED = 1  # by LDPC decoding (or the duplicate copy)
    INTERPOLATED = 2
    HELD = 3  # no later key yet: the last value is held


@dataclass(frozen=True, eq=False)
class KeyLayout:
    """Which keys a frame carries for one skeleton and representation."""

    skeleton: Skeleton
    representation: str
    joints: tuple[int, ...]  # joint of each key
    types: tuple[KeyType, ...]

    @classmethod
    def build(cls, skeleton: Skeleton, representation: str) -> KeyLayout:
        joints: list[int] = []
        types: list[KeyType] = []
        if representation == "positions":
            plan = ik_plan(skeleton)
            for j in range(skeleton.n_joints):
                redundant = (
                    skeleton.parents[j] >= 0
                    and not skeleton.has_position(j)
                    and float(np.linalg.norm(skeleton.offsets[j])) < 1e-9
                )
                if not redundant:
                    joints.append(j)
                    types.append(KeyType.TRANSLATION)
            if not plan.planar[0] and skeleton.rotation_order(0):
                joints.append(0)
                types.append(KeyType.ROTATION)
        elif representation == "fk":
            joints.append(0)
            types.append(KeyType.TRANSLATION)
            for j in range(skeleton.n_joints):
                if len(skeleton.rotation_order(j)) == 3:
                    joints.append(j)
                    types.append(KeyType.ROTATION)
        else:
            raise ConfigError(
                f"unknown representation {representation!r}; expected positions or fk"
            )
        if len(joints) > 255:
            raise ConfigError(f"{len(joints)} keys per frame: at most 255 fit a key id byte")
        return cls(skeleton, representation, tuple(joints), tuple(types))

    @property
    def n_keys(self) -> int:
        return len(self.joints)

    def is_rotation(self) -> NDArray[np.bool_]:
        return np.array([t == KeyType.ROTATION for t in self.types], dtype=bool)

    # -- motion -> keys ---------------------------------------------------------------------
    def keys_from_motion(self, motion: Motion) -> FloatArray:
        """Key values ``(F, n_keys, 3)``: metres for translations, degrees for rotations."""
        if not motion.skeleton.same_as(self.skeleton) and motion.skeleton is not self.skeleton:
            raise ConfigError("motion is not on the stream's skeleton")
        out = np.empty((motion.n_frames, self.n_keys, 3))
        if self.representation == "positions":
            pos, glob = forward_kinematics(motion)
            for i, (j, t) in enumerate(zip(self.joints, self.types)):
                if t == KeyType.TRANSLATION:
                    out[:, i] = pos[:, j]
                else:
                    out[:, i] = matrix_to_euler(glob[:, j], "ZXY")
        else:
            eu = motion.euler_angles()
            for i, (j, t) in enumerate(zip(self.joints, self.types)):
                out[:, i] = motion.translations[:, 0] if t == KeyType.TRANSLATION else eu[:, j]
        return out

    # -- keys -> frames ---------------------------------------------------------------------
    def plan(self) -> IkPlan:
        return ik_plan(self.skeleton)

    def frames_from_keys(self, keys: FloatArray, fps: float, plan: IkPlan | None = None) -> Motion:
        """Rebuild a motion (local rotations on the skeleton) from key values ``(F, K, 3)``."""
        sk = self.skeleton
        f = keys.shape[0]
        if self.representation == "positions":
            tj, tk, redundant, rot_key = self._position_maps()
            pos = np.empty((f, sk.n_joints, 3))
            pos[:, tj] = keys[:, tk]
            for j in redundant:  # joints sitting on their parents (parents come first)
                pos[:, j] = pos[:, sk.parents[j]]
            root_rot = None if rot_key < 0 else euler_to_matrix(keys[:, rot_key], "ZXY")
            return inverse_kinematics(sk, pos, fps, plan, root_rotation=root_rot)
        rot = np.broadcast_to(np.eye(3), (f, sk.n_joints, 3, 3)).copy()
        trans = np.broadcast_to(sk.offsets, (f, sk.n_joints, 3)).copy()
        for i, (j, t) in enumerate(zip(self.joints, self.types)):
            if t == KeyType.TRANSLATION:
                trans[:, 0] = keys[:, i]
            else:
                rot[:, j] = euler_to_matrix(keys[:, i], sk.rotation_order(j))
        return Motion(sk, fps, rot, trans, None, "stream")

    def _position_maps(self) -> tuple[NDArray[np.int64], NDArray[np.int64], list[int], int]:
        """Joints with a TRANSLATION key and those keys, the redundant joints, the root
        ROTATION key (-1 if none); computed once."""
        cached = self.__dict__.get("_pm")
        if cached is None:
            kj = self._key_of_joint
            tj = np.array(list(kj), dtype=np.int64)
            tk = np.array([kj[j] for j in kj], dtype=np.int64)
            sk = self.skeleton
            redundant = [j for j in range(sk.n_joints) if j not in kj and sk.parents[j] >= 0]
            rot = [i for i, t in enumerate(self.types) if t == KeyType.ROTATION]
            cached = (tj, tk, redundant, rot[0] if rot else -1)
            object.__setattr__(self, "_pm", cached)
        return cached

    @property
    def _key_of_joint(self) -> dict[int, int]:
        cached = self.__dict__.get("_kj")
        if cached is None:
            cached = {
                j: i
                for i, (j, t) in enumerate(zip(self.joints, self.types))
                if t == KeyType.TRANSLATION
            }
            object.__setattr__(self, "_kj", cached)
        return cached
