"""``mocap-node send -``: frames of joint positions as JSON lines on standard input.

Schema (one JSON object per line, UTF-8; this project's frame: right-handed, Y up, metres
unless ``units`` says otherwise)::

    {"joints": ["hips", "spine", "head", ...], "parents": [-1, 0, 1, ...], "fps": 30}
    {"positions": [[0.0, 0.95, 0.0], [0.0, 1.07, -0.01], ...]}
    {"positions": [...]}

* line 1, the header: ``joints`` (unique printable names, at most 64 characters, at most 255
  joints), ``parents`` (``-1`` for the first joint, the root; every other parent an earlier
  index), ``fps`` (1 to 240: the stream's rate), optionally ``units`` (``"m"``, ``"cm"``,
  ``"mm"``). A bad header is fatal.
* every further line, a frame: ``positions``, one ``[x, y, z]`` per joint in header order.
  The first frame fixes the bone lengths (the receiver's IK keeps them). A bad frame line
  (not JSON, wrong shape, a non-number, NaN, a coordinate beyond 1000 m, longer than
  :data:`MAX_LINE_BYTES`) is skipped, counted and reported with its line number: a live
  producer's one bad line does not end the session. Blank lines are ignored.

Pacing: each line is one frame at the header's rate. The sender takes one line per tick; a
producer that writes faster waits (standard input is read only while fewer than
:data:`QUEUE_FRAMES` frames wait), so ``cat take.jsonl | mocap-node send - ...`` streams a
file in real time; one that writes slower sees its last frame held. End of input ends the
stream.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time
from collections.abc import Iterator
from typing import BinaryIO

import numpy as np

from codec.errors import ConfigError
from codec.skeleton import Skeleton
from codec.stream.schema import MAX_FPS, MAX_NAME_CHARS, MIN_FPS
from codec.wire import MAX_KEYS

from .vmc_source import JOINT_CHANNELS, MAX_COORD_M, ROOT_CHANNELS, LiveFrame

MAX_LINE_BYTES = 256 * 1024
READ_CHUNK = 65536
QUEUE_FRAMES = 8  # ~0.27 s at 30 fps of look-ahead
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: bad lines reported one by one; the rest only counted
MAX_REPORTED = 10


def parse_header(
    line: bytes, where: str = "stdin:1"
) -> tuple[tuple[str, ...], tuple[int, ...], float, float]:
    """(joint names, parents, fps, metres per unit) of a header line; ConfigError naming the
    line and what was expected otherwise."""
    try:
        d = json.loads(line)
    except (ValueError, RecursionError) as e:
        raise ConfigError(f"{where}: the header is not JSON ({e})") from e
    if not isinstance(d, dict) or not {"joints", "parents", "fps"} <= d.keys():
        raise ConfigError(
            f'{where}: expected a header like {{"joints": [...], "parents": [-1, 0, ...], '
            f'"fps": 30}}'
        )
    extra = d.keys() - {"joints", "parents", "fps", "units"}
    if extra:
        raise ConfigError(f"{where}: unknown header field(s) {', '.join(sorted(extra))}")
    names, parents, fps, units = d["joints"], d["parents"], d["fps"], d.get("units", "m")
    if not isinstance(names, list) or not 1 <= len(names) <= MAX_KEYS - 1:
        raise ConfigError(f"{where}: joints must be a list of 1 to {MAX_KEYS - 1} names")
    for n in names:
        if not isinstance(n, str) or not 0 < len(n) <= MAX_NAME_CHARS or not n.isprintable():
            raise ConfigError(
                f"{where}: joint name {n!r}: expected 1 to {MAX_NAME_CHARS} printable characters"
            )
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: joint names must be unique")
    if not isinstance(parents, list) or len(parents) != len(names):
        raise ConfigError(f"{where}: parents must be a list with one entry per joint")
    for i, p in enumerate(parents):
        ok = isinstance(p, int) and not isinstance(p, bool) and (p == -1 if i == 0 else 0 <= p < i)
        if not ok:
            raise ConfigError(
                f"{where}: parents[{i}] = {p!r}: expected "
                + ("-1 (the first joint is the root)" if i == 0 else f"an index in [0, {i})")
            )
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not MIN_FPS <= fps <= MAX_FPS:
        raise ConfigError(f"{where}: fps must be a number in [{MIN_FPS:g}, {MAX_FPS:g}]")
    if units not in UNITS:
        raise ConfigError(f"{where}: units must be one of {', '.join(UNITS)}")
    return tuple(names), tuple(parents), float(fps), UNITS[units]


def parse_frame(line: bytes, n_joints: int, scale: float) -> np.ndarray:
    """Positions ``(J, 3)`` in metres of a frame line; ValueError with the reason otherwise."""
    if len(line) > MAX_LINE_BYTES:
        raise ValueError(f"longer than {MAX_LINE_BYTES} bytes")
    try:
        d = json.loads(line)
    except (ValueError, RecursionError) as e:
        raise ValueError(f"not JSON ({e})") from None
    if not isinstance(d, dict) or set(d) != {"positions"}:
        raise ValueError('expected {"positions": [[x, y, z], ...]}')
    rows = d["positions"]
    if not isinstance(rows, list) or len(rows) != n_joints:
        raise ValueError(f"expected {n_joints} positions (one per joint)")
    for r in rows:
        if (
            not isinstance(r, list)
            or len(r) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)
        ):
            raise ValueError("each position must be [x, y, z] of 3 numbers")
    a = np.array(rows, dtype=np.float64) * scale
    if not np.isfinite(a).all() or np.abs(a).max() > MAX_COORD_M:
        raise ValueError(f"positions must be finite and within {MAX_COORD_M:g} m")
    return a


def skeleton_from_positions(
    names: tuple[str, ...], parents: tuple[int, ...], first: np.ndarray
) -> Skeleton:
    """Offsets from the first frame's positions; the root has position channels, joints with
    children rotate, leaves are End Sites."""
    offsets = first.copy()
    for j, p in enumerate(parents):
        if p >= 0:
            offsets[j] = first[j] - first[p]
    kids = set(parents)
    channels = tuple(
        ROOT_CHANNELS if p < 0 else (JOINT_CHANNELS if j in kids else ())
        for j, p in enumerate(parents)
    )
    return Skeleton(names, parents, offsets, channels)


def stdin_raw() -> BinaryIO:
    """Standard input as an unbuffered file: the reader thread blocks in ``read`` on it, and a
    daemon thread blocked inside ``sys.stdin.buffer`` (a BufferedReader, with its lock)
    aborts the interpreter at exit ("could not acquire lock ... at interpreter shutdown")
    when the session ends by timeout while the producer is still silent."""
    return open(sys.stdin.fileno(), "rb", buffering=0, closefd=False)


class JsonlSource:
    """Standard input (or any binary stream) read in a thread of its own into a small queue
    of frames; the sender takes one per tick (see the module docstring)."""

    def __init__(self, stream: BinaryIO, name: str = "stdin") -> None:
        self.name = name
        self.url = "-"
        self.skeleton: Skeleton | None = None
        self.fps: float | None = None
        self.error: str | None = None  # a fatal header error, for the sender to raise
        self.bad_lines = 0
        self.reports: queue.Queue[str] = queue.Queue()
        self._frames: queue.Queue[LiveFrame | None] = queue.Queue(maxsize=QUEUE_FRAMES)
        self._ready = threading.Event()
        self._eof = False
        self._shown: LiveFrame | None = None
        self._frames_read = 0
        self._stream = stream
        self._thread = threading.Thread(target=self._read, name="jsonl-source", daemon=True)
        self._thread.start()

    @property
    def ended(self) -> bool:
        """End of input reached and every frame taken."""
        return self._eof and self._frames.empty()

    def start_time(self, period: float) -> float:
        return time.monotonic()

    def poll(self, until: float) -> None:
        if self.error is not None:
            raise ConfigError(self.error)
        left = until - time.monotonic()
        if left <= 0:
            return
        if self.skeleton is None:
            self._ready.wait(left)
            if self.error is not None:
                raise ConfigError(self.error)
        else:
            time.sleep(left)

    def frame_at(self, tick: float) -> tuple[LiveFrame | None, bool]:
        try:
            f = self._frames.get_nowait()
        except queue.Empty:
            return self._shown, False
        if f is None:  # end of input
            self._eof = True
            return self._shown, False
        self._shown = f
        return f, True

    def counts(self) -> dict[str, int]:
        return {"frames_read": self._frames_read, "bad_lines": self.bad_lines}

    def close(self) -> None:
        pass  # the reader thread is a daemon; standard input closes with the process

    # -- the reader thread ------------------------------------------------------------------
    def _lines(self) -> Iterator[tuple[int, bytes]]:
        """(line number, bytes) of every line, read in chunks (the stream may be a raw,
        unbuffered file: see :func:`stdin_raw`); a line over MAX_LINE_BYTES is yielded cut
        there, once, and its rest skipped, so memory stays bounded whatever arrives."""
        n = 0
        buf = b""
        skipping = False  # inside the rest of an overlong line
        while True:
            chunk = self._stream.read(READ_CHUNK)
            if not chunk:
                if buf and not skipping:
                    yield n + 1, buf
                return
            buf += chunk
            while True:
                i = buf.find(b"\n")
                if i < 0:
                    if len(buf) > MAX_LINE_BYTES:
                        if not skipping:
                            n += 1
                            yield n, buf[: MAX_LINE_BYTES + 1]
                        skipping, buf = True, b""
                    break
                line, buf = buf[: i + 1], buf[i + 1 :]
                if skipping:
                    skipping = False
                    continue
                n += 1
                yield n, line

    def _read(self) -> None:
        try:
            self._read_lines()
        except OSError as e:
            self.error = f"{self.name}: read failed: {e}"
            self._ready.set()
        self._eof_mark()

    def _eof_mark(self) -> None:
        self._ready.set()
        self._frames.put(None)

    def _read_lines(self) -> None:
        names: tuple[str, ...] | None = None
        parents: tuple[int, ...] = ()
        scale = 1.0
        for n, line in self._lines():
            if not line.strip():
                continue
            if names is None:
                try:
                    names, parents, self.fps, scale = parse_header(line, f"{self.name}:{n}")
                except ConfigError as e:
                    self.error = str(e)
                    return
                continue
            try:
                pos = parse_frame(line, len(names), scale)
            except ValueError as e:
                self.bad_lines += 1
                if self.bad_lines <= MAX_REPORTED:
                    self.reports.put(f"{self.name}:{n}: {e}; line skipped")
                continue
            first = self.skeleton is None
            if first:
                try:
                    sk = skeleton_from_positions(names, parents, pos)
                except ConfigError as e:
                    self.error = f"{self.name}:{n}: {e}"
                    return
            self._frames_read += 1
            self._frames.put(LiveFrame(time.monotonic(), pos, None))
            if first:  # after its first frame is queued: a tick then always has a frame
                self.skeleton = sk
                self._ready.set()
        if names is None:
            self.error = f'{self.name}: no header line (expected {{"joints": ..., ...}})'
        elif self.skeleton is None:
            self.error = f"{self.name}: no valid frame after the header"
