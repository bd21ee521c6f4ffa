"""Where the render node's frames go: BVH and joint-position files, one BVH per take."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from codec.formats import write_bvh
from codec.skeleton import Motion
from codec.stream import OutputFrame, Take


class FileRecorder:
    """Keeps the frames of every take (up to ``limit`` frames in all) and writes them out.

    BVH: ``OUT.bvh`` for the first take with frames, ``OUT-take2.bvh`` ... for the next.
    npz: every take's joint positions in one file, with ``frame_index``, ``take`` and
    ``session`` per row (the layout ``mocap-node convert`` writes, plus those columns).
    """

    def __init__(self, limit: int | None = None) -> None:
        self.limit = limit
        self._frames: dict[int, list[OutputFrame]] = {}
        self._takes: dict[int, Take] = {}
        self.n_frames = 0

    @property
    def full(self) -> bool:
        return self.limit is not None and self.n_frames >= self.limit

    def add(self, frames: list[OutputFrame], takes: tuple[Take, ...]) -> None:
        for f in frames:
            if self.full:
                return
            self._takes.setdefault(f.take, takes[f.take])
            self._frames.setdefault(f.take, []).append(f)
            self.n_frames += 1

    def recorded(self) -> list[tuple[Take, list[OutputFrame]]]:
        return [(self._takes[i], self._frames[i]) for i in sorted(self._frames)]

    def write(self, bvh: str | None, npz: str | None) -> list[str]:
        """Write what was recorded; returns the paths written."""
        kept = self.recorded()
        written = []
        if bvh:
            p = Path(bvh)
            for i, (take, frames) in enumerate(kept):
                path = p if i == 0 else p.with_name(f"{p.stem}-take{i + 1}{p.suffix}")
                write_bvh(take_motion(take, frames), path)
                written.append(str(path))
        if npz and kept:
            first = kept[0][0]
            sk = first.config.skeleton
            np.savez(
                npz,
                positions=np.concatenate([[f.positions for f in fr] for _, fr in kept]),
                names=np.array(sk.names),
                parents=np.array(sk.parents, dtype=np.int32),
                fps=np.float64(first.config.fps),
                frame_index=np.concatenate([[f.index for f in fr] for _, fr in kept]).astype(
                    np.int64
                ),
                take=np.concatenate([[i] * len(fr) for i, (_, fr) in enumerate(kept)]).astype(
                    np.int32
                ),
                session=np.concatenate([[t.session] * len(fr) for t, fr in kept]).astype(np.uint32),
            )
            written.append(npz)
        return written


def take_motion(take: Take, frames: list[OutputFrame]) -> Motion:
    sk = take.config.skeleton
    rot = np.array([f.rotations for f in frames])
    trans = np.broadcast_to(sk.offsets, (len(frames), sk.n_joints, 3)).copy()
    trans[:, 0] = np.array([f.root_translation for f in frames])
    return Motion(sk, take.config.fps, rot, trans, None, f"session {take.session:08x}")
