"""Joint trees, motions, forward and inverse kinematics, resampling.

The model is BVH's: every joint sits at an offset from its parent, expressed in the parent's
frame, and carries a local rotation. End Sites are ordinary joints without channels, so that
leaf bones have a tip whose position can be sent and whose direction fixes the leaf's rotation.
All lengths are metres once a reader has built a :class:`Skeleton`.

The IK representation (what the I-LDPC strategy sends) is the global position of every joint,
End Sites included. :func:`inverse_kinematics` rebuilds local rotations from those positions on
the known skeleton, which also restores its bone lengths:

* a joint whose children (seen through channel-less joints) span a plane gets its orientation
  from a weighted Procrustes fit, so the root's orientation comes from the hips and spine;
* a joint with one child direction (elbow, knee, leaf bones) gets the smallest rotation from its
  parent's frame that points the bone at its child: limb *twist* about the bone axis is not
  carried. Joint positions, which are what the metrics and a stick figure show, are exact; a
  skinned mesh would see the forearm roll reset. Carrying twist would cost one more value per
  limb joint and frame, and DESIGN.md leaves it to a later key type.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError, InputError
from .rotations import (
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quat,
    quat_to_matrix,
    slerp,
)

FloatArray = NDArray[np.float64]

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint tree in metres.

    Parameters
    ----------
    names : joint names, End Sites named ``<parent>_End`` (``J`` entries)
    parents : parent index per joint, ``-1`` for the root; parents precede children
    offsets : ``(J, 3)`` rest offset of each joint from its parent, in the parent's frame
    channels : per joint, the BVH channel names in file order (empty for End Sites)
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: FloatArray
    channels: tuple[tuple[str, ...], ...]
    end_site: tuple[bool, ...] = field(default=())

    def __post_init__(self) -> None:
        j = len(self.names)
        if len(self.parents) != j or len(self.channels) != j or self.offsets.shape != (j, 3):
            raise ConfigError("skeleton arrays disagree on the number of joints")
        if j == 0 or self.parents[0] != -1:
            raise ConfigError("skeleton must start with its root (parent -1)")
        for i, p in enumerate(self.parents[1:], start=1):
            if not 0 <= p < i:
                raise ConfigError(f"joint {self.names[i]!r}: parent must precede it (got {p})")
        if not self.end_site:
            object.__setattr__(
                self,
                "end_site",
                tuple(not c and i not in self.parents for i, c in enumerate(self.channels)),
            )
        self.offsets.setflags(write=False)

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def parents_array(self) -> NDArray[np.int64]:
        """``parents`` as a read-only int64 array (built once), as the kernels take it."""
        cached = self.__dict__.get("_parents_array")
        if cached is None:
            cached = np.array(self.parents, dtype=np.int64)
            cached.setflags(write=False)
            object.__setattr__(self, "_parents_array", cached)
        return cached

    def rotation_order(self, j: int) -> str:
        """Rotation axes of joint ``j`` in channel order, e.g. ``"ZXY"``; ``""`` if it has none."""
        return "".join(c[0] for c in self.channels[j] if c in ROTATION_CHANNELS)

    def has_position(self, j: int) -> bool:
        return any(c in POSITION_CHANNELS for c in self.channels[j])

    def bone_lengths(self) -> FloatArray:
        return np.asarray(np.linalg.norm(self.offsets, axis=1))

    def height(self) -> float:
        """Vertical extent of the rest pose (Y up), used for unit sanity checks."""
        pos = rest_positions(self)
        return float(pos[:, 1].max() - pos[:, 1].min())

    def to_dict(self) -> dict[str, object]:
        return {
            "names": list(self.names),
            "parents": list(self.parents),
            "offsets": self.offsets.tolist(),
            "channels": [list(c) for c in self.channels],
        }

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> Skeleton:
        return cls(
            names=tuple(d["names"]),  # type: ignore[arg-type]
            parents=tuple(int(p) for p in d["parents"]),  # type: ignore[attr-defined]
            offsets=np.asarray(d["offsets"], dtype=np.float64).reshape(-1, 3),
            channels=tuple(tuple(c) for c in d["channels"]),  # type: ignore[attr-defined]
        )

    def same_as(self, other: Skeleton) -> bool:
        return (
            self.names == other.names
            and self.parents == other.parents
            and self.channels == other.channels
            and np.array_equal(self.offsets, other.offsets)
        )


@dataclass(eq=False)
class Motion:
    """Frames of local joint transforms on a skeleton.

    Parameters
    ----------
    skeleton : the joint tree
    fps : frame rate
    rotations : ``(F, J, 3, 3)`` local rotation matrices (identity for channel-less joints)
    translations : ``(F, J, 3)`` local translations in metres (the offset unless the joint has
        position channels, whose values replace it: the convention of Blender and of CMU BVH)
    euler : optional ``(F, J, 3)`` source Euler angles in each joint's channel order; kept so a
        BVH read and written again reproduces its channel values exactly
    source : where the motion came from, for messages
    """

    skeleton: Skeleton
    fps: float
    rotations: FloatArray
    translations: FloatArray
    euler: FloatArray | None = None
    source: str = ""

    def __post_init__(self) -> None:
        f, j = self.rotations.shape[:2]
        if self.rotations.shape != (f, j, 3, 3) or self.translations.shape != (f, j, 3):
            raise ConfigError("motion arrays have inconsistent shapes")
        if j != self.skeleton.n_joints:
            raise ConfigError("motion and skeleton disagree on the number of joints")
        if not self.fps > 0:
            raise ConfigError(f"frame rate must be positive, got {self.fps}")

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps

    def euler_angles(self) -> FloatArray:
        """Euler angles ``(F, J, 3)`` in each joint's channel order (zeros where it has none)."""
        if self.euler is not None:
            return self.euler
        out = np.zeros(self.translations.shape)
        sk = self.skeleton
        for j in range(sk.n_joints):
            order = sk.rotation_order(j)
            if len(order) == 3:
                out[:, j] = matrix_to_euler(self.rotations[:, j], order)
            elif order:
                raise ConfigError(
                    f"joint {sk.names[j]!r} has {len(order)} rotation channels; "
                    "Euler decomposition needs 3"
                )
        return out

    def slice(self, start: int, stop: int) -> Motion:
        eu = None if self.euler is None else self.euler[start:stop]
        return Motion(
            self.skeleton,
            self.fps,
            self.rotations[start:stop],
            self.translations[start:stop],
            eu,
            self.source,
        )


def rest_positions(skeleton: Skeleton) -> FloatArray:
    """Global joint positions ``(J, 3)`` of the rest pose."""
    pos = np.zeros((skeleton.n_joints, 3))
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            pos[j] = pos[p] + skeleton.offsets[j]
    return pos


def forward_kinematics(motion: Motion) -> tuple[FloatArray, FloatArray]:
    """Global joint positions ``(F, J, 3)`` and orientations ``(F, J, 3, 3)``.

    Raises
    ------
    InputError
        when the motion's rotations or translations are not real or not finite.
    """
    from ._ik_kernels import _fk  # numba is imported on the first use, not by the readers

    sk = motion.skeleton
    f = motion.n_frames
    rotations = _finite_real(motion.rotations, "motion.rotations")
    translations = _finite_real(motion.translations, "motion.translations")
    pos = np.empty((f, sk.n_joints, 3))
    rot = np.empty((f, sk.n_joints, 3, 3))
    _fk(rotations, translations, sk.parents_array, pos, rot)
    return pos, rot


def positions(motion: Motion) -> FloatArray:
    """Global joint positions ``(F, J, 3)`` in metres."""
    return forward_kinematics(motion)[0]


@dataclass(frozen=True, eq=False)
class IkPlan:
    """Per-joint recipe for :func:`inverse_kinematics`, derived once from a skeleton.

    For each rotating joint, the descendants that pin its orientation: the nearest joints
    below it through channel-less (fixed) joints, with their offsets in its frame. A plan
    belongs to the skeleton it was made from, whose bone offsets its target offsets are, and
    :func:`inverse_kinematics` refuses it for another one: build it with :func:`ik_plan`.
    """

    skeleton: Skeleton
    targets: tuple[tuple[int, ...], ...]
    target_offsets: tuple[FloatArray, ...]
    planar: tuple[bool, ...]

    def __post_init__(self) -> None:
        j = self.skeleton.n_joints
        if not len(self.targets) == len(self.target_offsets) == len(self.planar) == j:
            raise ConfigError(f"an IK plan needs one entry per joint ({j})")

    @property
    def arrays(self) -> tuple[NDArray[Any], ...]:
        """Flat arrays for the IK kernel, built once: parents, rotates, planar, target
        pointers, target joints, target offsets."""
        cached = self.__dict__.get("_arrays")
        if cached is not None:
            return cached
        sk = self.skeleton
        ptr = np.zeros(len(self.targets) + 1, dtype=np.int64)
        np.cumsum([len(t) for t in self.targets], out=ptr[1:])
        idx = np.array([c for t in self.targets for c in t], dtype=np.int64)
        off = (
            np.concatenate([o for o in self.target_offsets if len(o)])
            if ptr[-1]
            else np.zeros((0, 3))
        )
        out = (
            sk.parents_array,
            np.array([bool(sk.rotation_order(j)) for j in range(sk.n_joints)]),
            np.array(self.planar, dtype=np.bool_),
            ptr,
            idx,
            np.ascontiguousarray(off, dtype=np.float64),
        )
        for a in out:
            a.setflags(write=False)
        object.__setattr__(self, "_arrays", out)
        return out


def ik_plan(skeleton: Skeleton) -> IkPlan:
    """Work out which descendants fix each joint's rotation (see the module docstring)."""
    j_count = skeleton.n_joints
    kids: list[list[int]] = [[] for _ in range(j_count)]
    for i, p in enumerate(skeleton.parents):
        if p >= 0:
            kids[p].append(i)
    targets: list[tuple[int, ...]] = []
    offs: list[FloatArray] = []
    planar: list[bool] = []
    for j in range(j_count):
        found: list[int] = []
        found_off: list[FloatArray] = []
        # walk through children; a child with no rotation and zero offset passes its own
        # children up, because it moves rigidly with j
        stack = [(c, skeleton.offsets[c]) for c in kids[j]]
        while stack:
            c, off = stack.pop()
            if np.linalg.norm(off) > 1e-9:
                found.append(c)
                found_off.append(off)
            if not skeleton.rotation_order(c):
                stack.extend((g, off + skeleton.offsets[g]) for g in kids[c])
        o = np.array(found_off).reshape(-1, 3)
        is_planar = False
        if len(o) >= 2:
            n = o / np.linalg.norm(o, axis=1, keepdims=True)
            is_planar = bool(np.linalg.svd(n, compute_uv=False)[1] > 1e-3)
        targets.append(tuple(found))
        offs.append(o)
        planar.append(is_planar)
    return IkPlan(skeleton, tuple(targets), tuple(offs), tuple(planar))


def inverse_kinematics(
    skeleton: Skeleton,
    global_positions: FloatArray,
    fps: float,
    plan: IkPlan | None = None,
    root_rotation: FloatArray | None = None,
) -> Motion:
    """Local rotations on ``skeleton`` that reproduce ``global_positions``.

    Bone lengths come from the skeleton, not from the positions, so noisy or interpolated
    positions still give a well-formed skeleton. See the module docstring for what is and is
    not recovered.

    Parameters
    ----------
    skeleton : the joint tree (``J`` joints)
    global_positions : ``(F, J, 3)`` finite real global joint positions, metres
    fps : frame rate of the result
    plan : :func:`ik_plan` of this skeleton, to reuse across calls (built when omitted)
    root_rotation : ``(F, 3, 3)`` finite root orientations, for skeletons whose root
        children do not span a plane

    Raises
    ------
    InputError
        when an array has the wrong dtype or shape or non-finite values, or ``plan`` was
        made for another skeleton.
    """
    from ._ik_kernels import _ik  # numba is imported on the first use, not by the readers

    if plan is None:
        plan = ik_plan(skeleton)
    elif plan.skeleton is not skeleton and not plan.skeleton.same_as(skeleton):
        raise InputError("plan was made for another skeleton: build it with ik_plan(skeleton)")
    p = _finite_real(global_positions, "global_positions")
    if p.ndim != 3 or p.shape[1:] != (skeleton.n_joints, 3):
        raise InputError(
            f"global_positions must have shape (F, {skeleton.n_joints}, 3), got {p.shape}"
        )
    f, j_count = p.shape[:2]
    use_root = root_rotation is not None
    if root_rotation is not None:
        rr = _finite_real(root_rotation, "root_rotation")
        if rr.shape != (f, 3, 3):
            raise InputError(f"root_rotation must have shape ({f}, 3, 3), got {rr.shape}")
    else:
        rr = np.zeros((1, 3, 3))
    arrays = plan.arrays
    local = np.empty((f, j_count, 3, 3))
    _ik(p, arrays[0], arrays[1], arrays[2], arrays[3], arrays[4], arrays[5], rr, use_root, local)
    trans = np.broadcast_to(skeleton.offsets, (f, j_count, 3)).copy()
    trans[:, 0] = p[:, 0]
    return Motion(skeleton, fps, local, trans, None, "ik")


def _finite_real(a: object, what: str) -> FloatArray:
    """``a`` as a C-contiguous float64 array, or an InputError if it is not real and finite."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu":
        raise InputError(f"{what} must hold real numbers, got dtype {arr.dtype}")
    out = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(out).all():
        raise InputError(f"{what} must be finite")
    return out


#: most joint-frames (frames x joints) ``resample`` builds: 2e7 is 1.4 GB of float64 rotation
#: matrices, an hour of a 60-joint skeleton at 90 fps; a rate that needs more is a typo
MAX_RESAMPLED_JOINT_FRAMES = 20_000_000


def resample(motion: Motion, fps: float) -> Motion:
    """The motion at another frame rate (slerp on rotations, linear on translations).

    When ``motion.fps / fps`` is a whole number the result is an exact decimation (every n-th
    frame), so 120 -> 30 fps keeps the original samples untouched.
    """
    if not 0 < fps < float("inf"):
        raise ConfigError(f"target frame rate must be positive and finite, got {fps}")
    if fps == motion.fps:
        return motion
    ratio = motion.fps / fps
    n_joints = motion.skeleton.n_joints
    if (motion.n_frames - 1) / ratio + 1 > MAX_RESAMPLED_JOINT_FRAMES / n_joints:
        raise ConfigError(
            f"resampling {motion.n_frames} frames from {motion.fps:g} to {fps:g} fps would make "
            f"more than {MAX_RESAMPLED_JOINT_FRAMES:,} joint-frames; expected a lower rate"
        )
    if abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1:
        step = min(int(round(ratio)), motion.n_frames)  # a huge ratio keeps the first frame
        idx = np.arange(0, motion.n_frames, step)
        eu = None if motion.euler is None else motion.euler[idx]
        return Motion(
            motion.skeleton, fps, motion.rotations[idx], motion.translations[idx], eu, motion.source
        )
    n_out = max(1, int(np.floor((motion.n_frames - 1) / ratio + 1e-9)) + 1)
    t = np.arange(n_out) * ratio
    i0 = np.minimum(np.floor(t).astype(int), motion.n_frames - 1)
    i1 = np.minimum(i0 + 1, motion.n_frames - 1)
    a = t - i0
    q = matrix_to_quat(motion.rotations)
    qi = slerp(q[i0], q[i1], np.broadcast_to(a[:, None], (n_out, q.shape[1])))
    tr = (
        motion.translations[i0] * (1 - a)[:, None, None]
        + motion.translations[i1] * a[:, None, None]
    )
    return Motion(motion.skeleton, fps, quat_to_matrix(qi), tr, None, motion.source)


def motion_from_euler(
    skeleton: Skeleton, fps: float, euler: FloatArray, translations: FloatArray, source: str = ""
) -> Motion:
    """Build a motion from per-joint Euler angles in each joint's channel order."""
    f = euler.shape[0]
    rot = np.broadcast_to(np.eye(3), (f, skeleton.n_joints, 3, 3)).copy()
    for j in range(skeleton.n_joints):
        order = skeleton.rotation_order(j)
        if len(order) == 3:
            rot[:, j] = euler_to_matrix(euler[:, j], order)
    return Motion(skeleton, fps, rot, translations, euler, source)
