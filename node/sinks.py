"""Where the render node's frames go: BVH and joint-position files, written as frames come.

Both writers keep nothing in memory but a chunk of frames: BVH motion rows and npz columns
go to temporary files beside the outputs from the first frame on, and ``close`` assembles
the final files (renamed into place, so a reader never sees half a file). Each output is
checked for writability when the recorder is made, so an unwritable output is an error at
start, not a lost recording at exit.

BVH: ``OUT.bvh`` for the first take with frames, ``OUT-take2.bvh`` ... for the next ones.
npz: joint positions with ``frame_index``, ``take`` and ``session`` per row (the layout
``mocap-node convert`` writes, plus those columns); a take on another skeleton than the
first (or at another rate) starts ``OUT-take<N>.npz``.
"""

from __future__ import annotations

import os
import queue
import threading
import zipfile
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import DTypeLike

from codec.formats.bvh_writer import BvhWriter
from codec.skeleton import Motion, Skeleton
from codec.stream import OutputFrame, Take

# Frames handed to the writer thread at once: ~1 s at 60 fps (each hand-over is one queue
# operation; the formatting of a chunk happens in the writer thread).
CHUNK_FRAMES = 64
# Frames queued for the writer at most (~2 MB for 100 joints): a slow disk makes add() wait
# rather than grow memory or drop frames.
QUEUE_FRAMES = 4096


def numbered(path: Path, n: int) -> Path:
    """``OUT.ext`` for the first file of a recording, ``OUT-take<n>.ext`` after it."""
    return path if n == 1 else path.with_name(f"{path.stem}-take{n}{path.suffix}")


def check_writable(path: str | Path) -> None:
    """Raise OSError (one line: which path, why) unless ``path`` can be created."""
    p = Path(path)
    probe = p.with_name(f".{p.name}.probe")
    try:
        probe.touch()
        probe.unlink()
    except OSError as e:
        raise OSError(f"cannot write {p}: {e.strerror}") from e


class _Column:
    """One array of the npz, appended row by row to a temporary file."""

    def __init__(self, path: Path, dtype: DTypeLike, row_shape: tuple[int, ...]) -> None:
        self.path = path
        self.dtype = np.dtype(dtype)
        self.row_shape = row_shape
        self.rows = 0
        self._f: IO[bytes] = open(path, "wb")  # closed by into() or drop()

    def append(self, rows: np.ndarray) -> None:
        a = np.ascontiguousarray(rows, dtype=self.dtype).reshape(-1, *self.row_shape)
        self._f.write(a.tobytes())
        self.rows += len(a)

    def into(self, zf: zipfile.ZipFile, name: str) -> None:
        self._f.close()
        header: dict[str, object] = {
            "descr": np.lib.format.dtype_to_descr(self.dtype),
            "fortran_order": False,
            "shape": (self.rows, *self.row_shape),
        }
        with zf.open(f"{name}.npy", "w", force_zip64=True) as out, open(self.path, "rb") as src:
            np.lib.format.write_array_header_2_0(out, header)
            while chunk := src.read(1 << 20):
                out.write(chunk)

    def drop(self) -> None:
        self._f.close()
        self.path.unlink(missing_ok=True)


class NpzWriter:
    """Joint positions of one skeleton, streamed into an npz."""

    def __init__(self, path: Path, skeleton: Skeleton, fps: float) -> None:
        self.path, self.skeleton, self.fps = path, skeleton, fps
        tmp = path.with_name(f".{path.name}")
        self._cols = {
            "positions": _Column(
                tmp.with_suffix(".positions.tmp"), np.float64, (skeleton.n_joints, 3)
            ),
            "frame_index": _Column(tmp.with_suffix(".frame_index.tmp"), np.int64, ()),
            "take": _Column(tmp.with_suffix(".take.tmp"), np.int32, ()),
            "session": _Column(tmp.with_suffix(".session.tmp"), np.uint32, ()),
        }

    def write(self, frames: list[OutputFrame], take_no: int, session: int) -> None:
        n = len(frames)
        self._cols["positions"].append(np.array([f.positions for f in frames]))
        self._cols["frame_index"].append(np.array([f.index for f in frames]))
        self._cols["take"].append(np.full(n, take_no))
        self._cols["session"].append(np.full(n, session))

    def abort(self) -> None:
        for col in self._cols.values():
            col.drop()

    def close(self) -> None:
        sk = self.skeleton
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name, col in self._cols.items():
                col.into(zf, name)
            for name, value in (
                ("names", np.array(sk.names)),
                ("parents", np.array(sk.parents, dtype=np.int32)),
                ("fps", np.float64(self.fps)),
            ):
                with zf.open(f"{name}.npy", "w") as out:
                    np.lib.format.write_array(out, np.asanyarray(value))
        os.replace(tmp, self.path)
        for col in self._cols.values():
            col.drop()


class FileRecorder:
    """Writes every take's frames (up to ``limit`` frames in all) as they come.

    The writing (Euler angles, text rows, npz columns) runs in a thread of its own, so the
    receive loop that calls :meth:`add` never waits for a disk or a chunk's formatting; the
    queue between them holds QUEUE_FRAMES frames, beyond which ``add`` waits (a recording
    loses no frame).
    """

    def __init__(
        self, bvh: str | None = None, npz: str | None = None, limit: int | None = None
    ) -> None:
        for p in (bvh, npz):
            if p:
                check_writable(p)
        self.limit = limit
        self.n_frames = 0
        self._writer = _TakeWriter(Path(bvh) if bvh else None, Path(npz) if npz else None)
        self._queue: queue.Queue[tuple[list[OutputFrame], Take] | None] = queue.Queue(
            maxsize=max(1, QUEUE_FRAMES // CHUNK_FRAMES)
        )
        self._pending: list[OutputFrame] = []
        self._pending_take: Take | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="file-recorder", daemon=True)
        self._thread.start()

    @property
    def full(self) -> bool:
        return self.limit is not None and self.n_frames >= self.limit

    def add(self, frames: list[OutputFrame], take: Take) -> None:
        """Record ``frames``, all of ``take``."""
        if self.limit is not None:
            frames = frames[: self.limit - self.n_frames]
        if not frames:
            return
        if self._pending_take is not None and take.index != self._pending_take.index:
            self._hand_over()
        self._pending_take = take
        self._pending += frames
        self.n_frames += len(frames)
        if len(self._pending) >= CHUNK_FRAMES:
            self._hand_over()

    def _hand_over(self) -> None:
        if self._pending and self._pending_take is not None:
            self._queue.put((self._pending, self._pending_take))
        self._pending = []

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._writer.write(*item)
                except BaseException as e:  # reported by close(), in the caller's thread
                    self._error = e

    def close(self) -> list[str]:
        """Finish every file; returns the paths written (none for a recording without
        frames). Raises what the writer thread met (a full disk, say)."""
        self._hand_over()
        self._queue.put(None)
        self._thread.join()
        if self._error is None:
            try:
                return self._writer.close()
            except BaseException as e:
                self._error = e
        self._writer.abort()  # no half-written file, no temporary file left behind
        raise self._error


class _TakeWriter:
    """The writer thread's side: one BVH per take, npz files per skeleton."""

    def __init__(self, bvh: Path | None, npz: Path | None) -> None:
        self.bvh, self.npz = bvh, npz
        self.written: list[str] = []
        self._take: Take | None = None
        self._takes_seen = 0
        self._bvh_writer: BvhWriter | None = None
        self._npz_writer: NpzWriter | None = None
        self._npz_files = 0

    def write(self, frames: list[OutputFrame], take: Take) -> None:
        if self._take is None or take.index != self._take.index:
            self._open_take(take)
        if self._bvh_writer is not None:
            self._bvh_writer.write(take_motion(take, frames))
        if self._npz_writer is not None:
            self._npz_writer.write(frames, self._takes_seen - 1, take.session)

    def _open_take(self, take: Take) -> None:
        self._close_bvh()
        self._take = take
        self._takes_seen += 1
        sk, fps = take.config.skeleton, take.config.fps
        if self.bvh:
            self._bvh_writer = BvhWriter(numbered(self.bvh, self._takes_seen), sk, fps)
        w = self._npz_writer
        if self.npz and (w is None or not w.skeleton.same_as(sk) or w.fps != fps):
            self._close_npz()
            self._npz_files += 1
            self._npz_writer = NpzWriter(numbered(self.npz, self._npz_files), sk, fps)

    def _close_bvh(self) -> None:
        if self._bvh_writer is not None:
            self._bvh_writer.close()
            self.written.append(str(self._bvh_writer.path))
            self._bvh_writer = None

    def _close_npz(self) -> None:
        if self._npz_writer is not None:
            self._npz_writer.close()
            self.written.append(str(self._npz_writer.path))
            self._npz_writer = None

    def close(self) -> list[str]:
        try:
            self._close_bvh()
        finally:
            self._close_npz()  # one writer failing does not cost the other its file
        return self.written

    def abort(self) -> None:
        if self._bvh_writer is not None:
            self._bvh_writer.abort()
            self._bvh_writer = None
        if self._npz_writer is not None:
            self._npz_writer.abort()
            self._npz_writer = None


def take_motion(take: Take, frames: list[OutputFrame]) -> Motion:
    sk = take.config.skeleton
    rot = np.array([f.rotations for f in frames])
    trans = np.broadcast_to(sk.offsets, (len(frames), sk.n_joints, 3)).copy()
    trans[:, 0] = np.array([f.root_translation for f in frames])
    return Motion(sk, take.config.fps, rot, trans, None, f"session {take.session:08x}")
