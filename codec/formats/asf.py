"""Acclaim ASF (skeleton) and AMC (motion) readers, as written by VICON for the CMU database.

An ASF bone runs from its parent's tip along ``direction * length``; its ``axis`` gives the
local frame C in which the AMC angles are expressed. We rebuild the BVH-style model of
:mod:`codec.skeleton`: one joint per bone, placed at the bone's start (offset = the parent bone's
vector), with local rotation ``C M C^-1``, and an End Site at the tip of every leaf bone.
Lengths convert to metres with the ``:units length`` factor: CMU's 0.45 means
``(1 / 0.45) * 2.54 / 100`` metres per ASF unit.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MotionFormatError
from ..rotations import euler_to_matrix
from ..skeleton import Motion, Skeleton
from ._text import floats_after, parse_floats, read_lines

INCH = 0.0254
_DOF_ALL = ("tx", "ty", "tz", "rx", "ry", "rz", "l")


@dataclass(frozen=True, eq=False)
class AsfSkeleton:
    """An ASF file as read: the BVH-style skeleton plus what AMC decoding needs."""

    skeleton: Skeleton
    joint_of_bone: dict[str, int]
    dofs: dict[str, tuple[str, ...]]
    axis: dict[str, np.ndarray]  # C per bone (3, 3)
    root_order: tuple[str, ...]
    metres_per_unit: float
    angles_in_degrees: bool
    path: str


def _axis_order(path: str | Path, line_no: int, token: str) -> str:
    """An ASF axis order: X, Y and Z each once (``XYZ``, ``ZYX``...), or an error."""
    order = token.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise MotionFormatError(
            path,
            line_no,
            f"expected an axis order of X, Y and Z each once (e.g. XYZ), got {token!r}",
        )
    return order


def _asf_matrix(angles_deg: list[float], order: str) -> np.ndarray:
    # ASF "axis a b c XYZ" applies X first: R = Rz Ry Rx, i.e. BVH order reversed.
    rev = order[::-1]
    vals = [angles_deg["XYZ".index(a)] for a in rev]
    return euler_to_matrix(np.array(vals), rev)


def read_asf(path: str | Path) -> AsfSkeleton:
    """Read an Acclaim ASF skeleton."""
    lines = read_lines(path)
    section = ""
    length_unit = 1.0
    degrees = True
    root_order: tuple[str, ...] = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis = "XYZ"
    root_pos = [0.0, 0.0, 0.0]
    root_orient = [0.0, 0.0, 0.0]
    bones: dict[str, dict[str, object]] = {}
    bone_order: list[str] = []
    hierarchy: list[tuple[int, list[str]]] = []
    cur: dict[str, object] | None = None
    cur_line = 0
    saw_bonedata = False
    for n, raw in enumerate(lines, start=1):
        s = raw.split("#", 1)[0].strip()
        if not s:
            continue
        if s.startswith(":"):
            parts = s.split()
            section = parts[0][1:].lower()
            if section == "bonedata":
                saw_bonedata = True
            continue
        parts = s.split()
        key = parts[0].lower()
        if section == "units":
            if key == "length":
                length_unit = floats_after(path, n, parts, 1, "units length")[0]
                if length_unit <= 0:
                    raise MotionFormatError(path, n, "expected a positive length unit")
            elif key == "angle" and len(parts) >= 2:
                degrees = parts[1].lower().startswith("deg")
        elif section == "root":
            if key == "order":
                root_order = tuple(p.lower() for p in parts[1:])
                bad = [p for p in root_order if p not in _DOF_ALL]
                if bad:
                    raise MotionFormatError(path, n, f"unknown root channel {bad[0]!r}")
            elif key == "axis":
                if len(parts) != 2:
                    raise MotionFormatError(path, n, "expected 'axis ORDER', e.g. 'axis XYZ'")
                root_axis = _axis_order(path, n, parts[1])
            elif key == "position":
                root_pos = floats_after(path, n, parts, 3, "root position")
            elif key == "orientation":
                root_orient = floats_after(path, n, parts, 3, "root orientation")
        elif section == "bonedata":
            if key == "begin":
                cur = {"line": n}
                cur_line = n
            elif key == "end":
                if cur is None:
                    raise MotionFormatError(path, n, "'end' without 'begin'")
                if "name" not in cur:
                    raise MotionFormatError(path, cur_line, "bone without a 'name'")
                for need in ("direction", "length"):
                    if need not in cur:
                        raise MotionFormatError(
                            path, cur_line, f"bone {cur['name']!r}: missing {need!r}"
                        )
                name = str(cur["name"])
                if name in bones or name == "root":
                    raise MotionFormatError(path, cur_line, f"bone {name!r} is defined twice")
                bones[name] = cur
                bone_order.append(name)
                cur = None
            elif cur is None:
                raise MotionFormatError(path, n, f"expected 'begin', got {parts[0]!r}")
            elif key == "name":
                if len(parts) != 2:
                    raise MotionFormatError(path, n, "expected 'name NAME'")
                cur["name"] = parts[1]
            elif key == "direction":
                cur["direction"] = floats_after(path, n, parts, 3)
            elif key == "length":
                cur["length"] = floats_after(path, n, parts, 1)[0]
            elif key == "axis":
                if len(parts) != 5:
                    raise MotionFormatError(path, n, "expected 'axis A B C ORDER'")
                angles = parse_floats(path, n, parts[1:4], "axis")
                cur["axis"] = (angles, _axis_order(path, n, parts[4]))
            elif key == "dof":
                d = tuple(p.lower() for p in parts[1:])
                bad = [p for p in d if p not in _DOF_ALL]
                if bad:
                    raise MotionFormatError(path, n, f"unknown degree of freedom {bad[0]!r}")
                cur["dof"] = d
        elif section == "hierarchy":
            if key in ("begin", "end"):
                continue
            hierarchy.append((n, parts))
    if not saw_bonedata:
        raise MotionFormatError(path, None, "no ':bonedata' section: not an ASF skeleton")
    if cur is not None:
        raise MotionFormatError(path, cur_line, "bone not closed with 'end' (truncated file?)")
    if not hierarchy:
        raise MotionFormatError(path, None, "no ':hierarchy' section (truncated file?)")

    scale = INCH / length_unit
    parent_of: dict[str, str] = {}
    for n, parts in hierarchy:
        par = parts[0]
        if par != "root" and par not in bones:
            raise MotionFormatError(path, n, f"hierarchy names unknown bone {par!r}")
        for c in parts[1:]:
            if c not in bones:
                raise MotionFormatError(path, n, f"hierarchy names unknown bone {c!r}")
            parent_of[c] = par

    names: list[str] = ["root"]
    parents: list[int] = [-1]
    offsets: list[np.ndarray] = [np.array(root_pos) * scale]
    channels: list[tuple[str, ...]] = [
        ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    ]
    end_site: list[bool] = [False]
    joint_of: dict[str, int] = {"root": 0}
    axis: dict[str, np.ndarray] = {"root": _asf_matrix(root_orient, root_axis)}
    dofs: dict[str, tuple[str, ...]] = {"root": root_order}
    vec: dict[str, np.ndarray] = {"root": np.zeros(3)}
    kids: dict[str, list[str]] = {}
    for b in bone_order:
        if b in parent_of:
            kids.setdefault(parent_of[b], []).append(b)
    stack = list(reversed(kids.get("root", [])))
    while stack:
        b = stack.pop()
        info = bones[b]
        direction = np.array(info["direction"], dtype=np.float64)
        vec[b] = direction * float(info["length"]) * scale  # type: ignore[arg-type]
        axis_spec: tuple[list[float], str] = info.get("axis", ([0.0, 0.0, 0.0], "XYZ"))  # type: ignore[assignment]
        axis[b] = _asf_matrix(*axis_spec)
        dofs[b] = tuple(info.get("dof", ()))  # type: ignore[arg-type]
        joint_of[b] = len(names)
        names.append(b)
        parents.append(joint_of[parent_of[b]])
        offsets.append(vec[parent_of[b]])
        # Bones with rotational freedom get three generic channels; the AMC angles are
        # converted to the bone's local rotation C M C^-1 anyway.
        has_rot = any(x in ("rx", "ry", "rz") for x in dofs[b])
        channels.append(("Zrotation", "Xrotation", "Yrotation") if has_rot else ())
        end_site.append(False)
        children = kids.get(b, [])
        if not children:
            names.append(f"{b}_End")
            parents.append(joint_of[b])
            offsets.append(vec[b])
            channels.append(())
            end_site.append(True)
        stack.extend(reversed(children))
    orphans = [b for b in bone_order if b not in joint_of]
    if orphans:
        raise MotionFormatError(path, None, f"bone {orphans[0]!r} is not in the hierarchy")
    sk = Skeleton(tuple(names), tuple(parents), np.array(offsets), tuple(channels), tuple(end_site))
    return AsfSkeleton(sk, joint_of, dofs, axis, root_order, scale, degrees, str(path))


_FRAME_RE = re.compile(r"^\d+$")


def read_amc(path: str | Path, asf: AsfSkeleton, fps: float = 120.0) -> Motion:
    """Read an AMC motion on ``asf``'s skeleton. AMC carries no frame rate; CMU's is 120."""
    lines = read_lines(path)
    sk = asf.skeleton
    frames: list[dict[str, list[float]]] = []
    cur: dict[str, list[float]] | None = None
    for n, raw in enumerate(lines, start=1):
        s = raw.strip()
        if not s or s.startswith("#") or s.startswith(":"):
            continue
        if _FRAME_RE.match(s):
            cur = {}
            frames.append(cur)
            continue
        parts = s.split()
        if cur is None:
            raise MotionFormatError(path, n, f"expected a frame number, got {parts[0]!r}")
        bone = parts[0]
        if bone not in asf.dofs:
            raise MotionFormatError(
                path, n, f"unknown bone {bone!r} (not in {Path(asf.path).name})"
            )
        want = asf.dofs[bone]
        if len(parts) - 1 != len(want):
            raise MotionFormatError(
                path,
                n,
                f"expected {len(want)} values for bone {bone!r} ({' '.join(want)}), "
                f"got {len(parts) - 1}",
            )
        vals = parse_floats(path, n, parts[1:], f"bone {bone!r}")  # finite, or an error
        cur[bone] = vals
    if not frames:
        raise MotionFormatError(path, None, "no frames (expected a frame number line)")
    f = len(frames)
    j_count = sk.n_joints
    rot = np.broadcast_to(np.eye(3), (f, j_count, 3, 3)).copy()
    trans = np.broadcast_to(sk.offsets, (f, j_count, 3)).copy()
    to_deg = 1.0 if asf.angles_in_degrees else 180.0 / np.pi
    for bone, dof in asf.dofs.items():
        ang = np.zeros((f, 3))
        tr = np.zeros((f, 3))
        present = False
        table = np.zeros((f, len(dof)))
        for i, fr in enumerate(frames):
            row = fr.get(bone)
            if row is not None:
                table[i] = row
                present = True
        if not present:
            continue
        for k, name in enumerate(dof):
            if name[0] == "r":
                ang[:, "xyz".index(name[1])] = table[:, k] * to_deg
            elif name[0] == "t":
                tr[:, "xyz".index(name[1])] = table[:, k]
        # AMC applies the angles X first, then Y, then Z: M = Rz Ry Rx
        m = euler_to_matrix(ang[:, ::-1], "ZYX")
        c = asf.axis[bone]
        j = asf.joint_of_bone[bone]
        rot[:, j] = c @ m @ c.T
        if bone == "root":
            trans[:, j] = sk.offsets[0] + tr * asf.metres_per_unit
    return Motion(sk, fps, rot, trans, None, str(path))
