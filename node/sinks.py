"""Where the render node's frames go: BVH and joint-position files, written as frames come.

Both writers keep nothing in memory but a chunk of frames: BVH motion rows and npz columns
go to temporary files beside the outputs from the first frame on, and ``close`` assembles
the final files (renamed into place, so a reader never sees half a file). Each output is
checked for writability when the recorder is made, so an unwritable output is an error at
start, not a lost recording at exit.

BVH: ``OUT.bvh`` for the first take with frames, ``OUT-take2.bvh`` ... for the next ones;
with a folder (``-o FOLDER/``), one file per performer and take:
``FOLDER/<performer>-take<N>.bvh`` (``s<session>`` for an unnamed performer; N counts that
performer's takes). Several takes play at once (several performers), each into its own file.
npz: joint positions with ``frame_index``, ``take`` and ``session`` per row (the layout
``mocap-node convert`` writes, plus those columns) and ``performers``, one name per take
number (``d["performers"][d["take"]]`` is each row's performer); a take on another
skeleton (or at another rate) than an open file's goes to ``OUT-take<N>.npz``.
"""

from __future__ import annotations

import os
import queue
import re
import threading
import zipfile
from collections import OrderedDict
from collections.abc import Callable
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
# npz files open at once (one per skeleton and rate among the takes): beyond it the least
# recently written is finished, and a later take on its skeleton starts another file.
MAX_NPZ_OPEN = 8
# BVH files open at once (takes playing at once): the receive session plays at most 2 x 8.
MAX_BVH_OPEN = 32


def numbered(path: Path, n: int) -> Path:
    """``OUT.ext`` for the first file of a recording, ``OUT-take<n>.ext`` after it."""
    return path if n == 1 else path.with_name(f"{path.stem}-take{n}{path.suffix}")


def is_folder(path: str) -> bool:
    """``-o`` names a folder: it ends with a separator or is one already."""
    return path.endswith(("/", os.sep)) or Path(path).is_dir()


def file_label(performer: str, session: int) -> str:
    """A file-name-safe label of a take's performer (names come from the link: any
    printable text, so nothing but letters, digits, ``.``, ``_`` and ``-`` is kept)."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", performer).strip("._")[:64]
    return name or f"s{session:08x}"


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

    def close(self, performers: list[str] | None = None) -> None:
        sk = self.skeleton
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name, col in self._cols.items():
                col.into(zf, name)
            for name, value in (
                ("names", np.array(sk.names)),
                ("parents", np.array(sk.parents, dtype=np.int32)),
                ("fps", np.float64(self.fps)),
                ("performers", np.array(performers or [""], dtype=str)),
            ):
                with zf.open(f"{name}.npy", "w") as out:
                    np.lib.format.write_array(out, np.asanyarray(value))
        os.replace(tmp, self.path)
        for col in self._cols.values():
            col.drop()


_Item = tuple[list[OutputFrame], Take] | Take | None  # frames, a take's end, the end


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
        folder = bvh is not None and is_folder(bvh)
        if bvh and folder:
            try:
                Path(bvh).mkdir(exist_ok=True)
            except OSError as e:
                raise OSError(f"cannot write {bvh}: {e.strerror}") from e
            check_writable(Path(bvh) / "probe")
        for p in (None if folder else bvh, npz):
            if p:
                check_writable(p)
        self.limit = limit
        self.n_frames = 0
        self._writer = _TakeWriter(Path(bvh) if bvh else None, Path(npz) if npz else None, folder)
        self._queue: queue.Queue[_Item] = queue.Queue(maxsize=max(1, QUEUE_FRAMES // CHUNK_FRAMES))
        self._pending: dict[int, tuple[Take, list[OutputFrame]]] = {}
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="file-recorder", daemon=True)
        self._thread.start()

    @property
    def full(self) -> bool:
        return self.limit is not None and self.n_frames >= self.limit

    def add(self, frames: list[OutputFrame], take: Take | Callable[[OutputFrame], Take]) -> None:
        """Record ``frames``: all of ``take``, or of the take ``take(frame)`` names for each
        (``StreamReceiver.take_of``: several takes at once)."""
        if self.limit is not None:
            frames = frames[: self.limit - self.n_frames]
        for f in frames:
            tk = take if isinstance(take, Take) else take(f)
            pend = self._pending.get(tk.index)
            if pend is None:
                pend = self._pending[tk.index] = (tk, [])
            pend[1].append(f)
            if len(pend[1]) >= CHUNK_FRAMES:
                self._hand_over(tk.index)
        self.n_frames += len(frames)

    def end_take(self, take: Take) -> None:
        """``take`` has ended: its files are finished now (a BVH per take), not at exit."""
        self._hand_over(take.index)
        self._queue.put(take)

    def _hand_over(self, index: int) -> None:
        pend = self._pending.pop(index, None)
        if pend is not None and pend[1]:
            self._queue.put((pend[1], pend[0]))

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if self._error is None:
                try:
                    if isinstance(item, Take):
                        self._writer.end(item)
                    else:
                        self._writer.write(*item)
                except BaseException as e:  # reported by close(), in the caller's thread
                    self._error = e

    def close(self) -> list[str]:
        """Finish every file; returns the paths written (none for a recording without
        frames). Raises what the writer thread met (a full disk, say)."""
        for index in list(self._pending):
            self._hand_over(index)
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
    """The writer thread's side: one BVH per take, npz files per skeleton and rate."""

    def __init__(self, bvh: Path | None, npz: Path | None, folder: bool = False) -> None:
        self.bvh, self.npz, self.folder = bvh, npz, folder
        self.written: list[str] = []
        self._takes: dict[int, int] = {}  # take index -> its number in the recording
        self._performers: list[str] = []  # by take number
        self._per_label: dict[str, int] = {}  # takes per performer label (folder mode)
        self._bvh: OrderedDict[int, BvhWriter] = OrderedDict()  # open, by take index
        self._npz: OrderedDict[int, NpzWriter] = OrderedDict()  # open, by file number
        self._npz_files = 0

    def write(self, frames: list[OutputFrame], take: Take) -> None:
        number = self._takes.get(take.index)
        if number is None:
            number = self._open_take(take)
        bw = self._bvh.get(take.index)
        if bw is not None:
            bw.write(take_motion(take, frames))
        if self.npz:
            self._npz_for(take).write(frames, number, take.session)

    def _open_take(self, take: Take) -> int:
        number = self._takes[take.index] = len(self._takes)
        self._performers.append(take.config.performer)
        sk, fps = take.config.skeleton, take.config.fps
        if self.bvh and self.folder:
            label = file_label(take.config.performer, take.session)
            n = self._per_label[label] = self._per_label.get(label, 0) + 1
            path = self.bvh / f"{label}-take{n}.bvh"
        elif self.bvh:
            path = numbered(self.bvh, number + 1)
        if self.bvh:
            self._bvh[take.index] = BvhWriter(path, sk, fps)
            while len(self._bvh) > MAX_BVH_OPEN:
                self._close_bvh(next(iter(self._bvh)))
        return number

    def _npz_for(self, take: Take) -> NpzWriter:
        assert self.npz is not None
        sk, fps = take.config.skeleton, take.config.fps
        for key, w in self._npz.items():
            if w.skeleton.same_as(sk) and w.fps == fps:
                self._npz.move_to_end(key)
                return w
        self._npz_files += 1
        w = NpzWriter(numbered(self.npz, self._npz_files), sk, fps)
        self._npz[self._npz_files] = w
        while len(self._npz) > MAX_NPZ_OPEN:
            self._close_npz(next(iter(self._npz)))
        return w

    def end(self, take: Take) -> None:
        self._close_bvh(take.index)

    def _close_bvh(self, index: int) -> None:
        w = self._bvh.pop(index, None)
        if w is not None:
            w.close()
            self.written.append(str(w.path))

    def _close_npz(self, key: int) -> None:
        w = self._npz.pop(key)
        w.close(self._performers)
        self.written.append(str(w.path))

    def close(self) -> list[str]:
        try:
            for index in list(self._bvh):
                self._close_bvh(index)
        finally:
            for key in list(self._npz):  # one writer failing does not cost another its file
                self._close_npz(key)
        return self.written

    def abort(self) -> None:
        for w in self._bvh.values():
            w.abort()
        self._bvh.clear()
        for n in self._npz.values():
            n.abort()
        self._npz.clear()


def take_motion(take: Take, frames: list[OutputFrame]) -> Motion:
    sk = take.config.skeleton
    rot = np.array([f.rotations for f in frames])
    trans = np.broadcast_to(sk.offsets, (len(frames), sk.n_joints, 3)).copy()
    trans[:, 0] = np.array([f.root_translation for f in frames])
    who = f"{take.config.performer}, " if take.config.performer else ""
    return Motion(sk, take.config.fps, rot, trans, None, f"{who}session {take.session:08x}")
