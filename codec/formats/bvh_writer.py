"""An incremental BVH writer: frames are appended as they come, so a day-long recording
costs no memory.

BVH puts the frame count in front of the motion rows, and it is known only at the end; the
rows go to a temporary file beside the output as they come, and :meth:`BvhWriter.close`
writes the header and copies the rows after it into a second temporary file, renamed into
place (a reader never sees a half-written BVH).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from types import TracebackType

import numpy as np

from ..skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton

_ZERO_ROTATION = ("Zrotation", "Xrotation", "Yrotation")


def _fmt(v: np.ndarray) -> str:
    return " ".join(f"{x:.6f}" for x in v)


class BvhWriter:
    """Write BVH in metres, Y up, joint names and channel orders preserved.

    Joints without rotation channels (Acclaim bones without degrees of freedom) are written
    with three zero rotation channels, since many BVH readers reject ``CHANNELS 0``; a root
    without position channels gets them.
    """

    def __init__(self, path: str | Path, skeleton: Skeleton, fps: float) -> None:
        self.path = Path(path)
        self.skeleton = skeleton
        self.fps = fps
        self.n_frames = 0
        self._header, self._columns = self._plan(skeleton)
        # opened now, so an unwritable output is found before the first frame, not at exit
        self._rows_path = self.path.with_name(f".{self.path.name}.rows.tmp")
        self._rows = open(self._rows_path, "w", encoding="utf-8")

    @staticmethod
    def _plan(sk: Skeleton) -> tuple[list[str], list[tuple[int, str]]]:
        """The HIERARCHY lines, and per motion column (joint, channel or "" for a zero)."""
        kids: list[list[int]] = [[] for _ in range(sk.n_joints)]
        for j, p in enumerate(sk.parents):
            if p >= 0:
                kids[p].append(j)
        out = ["HIERARCHY"]
        columns: list[tuple[int, str]] = []
        # iterative depth-first walk (a deep skeleton must not hit the recursion limit)
        stack: list[tuple[int, int, bool]] = [(0, 0, False)]
        while stack:
            j, depth, closing = stack.pop()
            ind = "  " * depth
            if closing:
                out.append(f"{ind}}}")
                continue
            if sk.end_site[j]:
                out += [f"{ind}End Site", f"{ind}{{", f"{ind}  OFFSET {_fmt(sk.offsets[j])}"]
                out.append(f"{ind}}}")
                continue
            kw = "ROOT" if sk.parents[j] < 0 else "JOINT"
            out += [f"{ind}{kw} {sk.names[j]}", f"{ind}{{", f"{ind}  OFFSET {_fmt(sk.offsets[j])}"]
            ch = list(sk.channels[j])
            zero = not any(c in ROTATION_CHANNELS for c in ch)
            if zero:
                ch += _ZERO_ROTATION
            if sk.parents[j] < 0 and not any(c in POSITION_CHANNELS for c in ch):
                ch = ["Xposition", "Yposition", "Zposition", *ch]
            out.append(f"{ind}  CHANNELS {len(ch)} {' '.join(ch)}")
            columns += [(j, "" if zero and c in _ZERO_ROTATION else c) for c in ch]
            stack.append((j, depth, True))
            stack += [(c, depth + 1, False) for c in reversed(kids[j])]
        return out, columns

    def write(self, motion: Motion) -> None:
        """Append ``motion``'s frames (on this writer's skeleton)."""
        f = motion.n_frames
        if f == 0:
            return
        euler = motion.euler_angles()
        rot_k: dict[int, int] = {}
        cols = []
        for j, c in self._columns:
            if c in POSITION_CHANNELS:
                cols.append(motion.translations[:, j, "XYZ".index(c[0])])
            elif c == "":
                cols.append(np.zeros(f))
            else:
                k = rot_k.get(j, 0)
                rot_k[j] = k + 1
                cols.append(euler[:, j, k])
        table = np.stack(cols, axis=1)
        self._rows.write("".join(_fmt(row) + "\n" for row in table))
        self.n_frames += f

    def close(self) -> None:
        """Write the header with the final frame count, then the rows; rename into place."""
        if self._rows.closed:
            return
        self._rows.close()
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with (
            open(tmp, "w", encoding="utf-8") as out,
            open(self._rows_path, encoding="utf-8") as rows,
        ):
            out.write("\n".join(self._header) + "\n")
            out.write(f"MOTION\nFrames: {self.n_frames}\nFrame Time: {1.0 / self.fps:.8f}\n")
            shutil.copyfileobj(rows, out)
        os.replace(tmp, self.path)
        os.unlink(self._rows_path)

    def abort(self) -> None:
        """Drop what was written (nothing appears at ``path``)."""
        self._rows.close()
        self._rows_path.unlink(missing_ok=True)

    def __enter__(self) -> BvhWriter:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()
