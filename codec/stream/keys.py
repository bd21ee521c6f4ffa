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

from ..errors import ConfigError, InputError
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
    HELD = 3  # known on one side only: carried on from the nearest keys there, damped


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
        """Which keys are ROTATION keys (``(K,)`` bool; built once, read only)."""
        cached = self.__dict__.get("_rot")
        if cached is None:
            cached = np.array([t == KeyType.ROTATION for t in self.types], dtype=bool)
            cached.setflags(write=False)
            object.__setattr__(self, "_rot", cached)
        return cached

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

    def poses_from_keys(
        self, keys: FloatArray, plan: IkPlan | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Global joint positions ``(F, J, 3)``, local rotations ``(F, J, 3, 3)`` and root
        translations ``(F, 3)`` of key values ``(F, K, 3)``: what :meth:`frames_from_keys`
        and :func:`~codec.skeleton.forward_kinematics` give together, in one kernel call
        (the receive path's per-frame pose; those two are its test oracle).

        Raises
        ------
        InputError
            when ``keys`` has the wrong shape or holds non-finite values, or ``plan`` was
            made for another skeleton.
        """
        from .._ik_kernels import _pose_from_euler, _pose_from_positions

        sk = self.skeleton
        k = np.asarray(keys)
        if k.dtype != np.float64 or k.ndim != 3 or k.shape[1:] != (self.n_keys, 3):
            raise InputError(
                f"keys must be an (F, {self.n_keys}, 3) float64 array, got {k.dtype} {k.shape}"
            )
        k = np.ascontiguousarray(k)
        f, j_count = k.shape[0], sk.n_joints
        local = np.empty((f, j_count, 3, 3))
        trans = np.empty((f, j_count, 3))
        pos = np.empty((f, j_count, 3))
        glob = np.empty((f, j_count, 3, 3))
        if self.representation == "positions":
            if plan is None:
                plan = self.__dict__.get("_plan") or self.plan()
                object.__setattr__(self, "_plan", plan)
            elif plan.skeleton is not sk and not plan.skeleton.same_as(sk):
                raise InputError("plan was made for another skeleton: build it with ik_plan()")
            tj, tk, _, rot_key = self._position_maps()
            parents, rotates, planar, t_ptr, t_idx, t_off = plan.arrays
            ok = _pose_from_positions(
                k, tj, tk, self._kernel_maps()[0], rot_key, parents, rotates, planar, t_ptr,
                t_idx, t_off, sk.offsets, np.empty((f, j_count, 3)), np.zeros((f, 3, 3)),
                local, trans, pos, glob,
            )  # fmt: skip
        else:
            _, key_rot, orders = self._kernel_maps()
            ok = _pose_from_euler(
                k, self._joints_array, key_rot, orders, sk.parents_array, sk.offsets,
                local, trans, pos, glob,
            )  # fmt: skip
        if not ok:
            raise InputError("keys must be finite")
        return pos, local, trans[:, 0]

    @property
    def _joints_array(self) -> NDArray[np.int64]:
        cached = self.__dict__.get("_ja")
        if cached is None:
            cached = np.array(self.joints, dtype=np.int64)
            cached.setflags(write=False)
            object.__setattr__(self, "_ja", cached)
        return cached

    def _kernel_maps(
        self,
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
        """For the pose kernels, computed once: the redundant joints (array), which keys are
        ROTATION keys, and each joint's rotation axes as ints (X, Y, Z = 0, 1, 2)."""
        cached = self.__dict__.get("_km")
        if cached is None:
            sk = self.skeleton
            redundant = np.array(self._position_maps()[2], dtype=np.int64)
            orders = np.zeros((sk.n_joints, 3), dtype=np.int64)
            for j in range(sk.n_joints):
                order = sk.rotation_order(j)
                if len(order) == 3:
                    orders[j] = ["XYZ".index(a) for a in order]
            cached = (redundant, self.is_rotation(), orders)
            for a in cached:
                a.setflags(write=False)
            object.__setattr__(self, "_km", cached)
        return cached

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
