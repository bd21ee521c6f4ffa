"""BVH (Biovision hierarchy) reader and writer.

The reader accepts any channel order, 3 or 6 channels on any joint, End Sites, tabs, CRLF and
trailing white space. Position channels replace the joint's offset (the convention of Blender
and of the CMU BVH conversions). Lengths are converted to metres: BVH carries no unit, so
``units="auto"`` picks centimetres when the rest pose is taller than 10 units, metres otherwise.
The writer always writes metres and Y up, preserving joint names and channel orders.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError, MotionFormatError
from ..skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton, motion_from_euler
from ._text import parse_floats, read_lines

UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
#: the shortest frame time read: 100 kHz, far above any capture system (optical ones reach a
#: few kHz); shorter ones are typos or crafted files whose resampling would make no sense
MIN_FRAME_TIME_S = 1e-5
#: the longest frame time read: one frame an hour, beyond any time-lapse capture
MAX_FRAME_TIME_S = 3600.0
_VALID_CHANNELS = set(POSITION_CHANNELS) | set(ROTATION_CHANNELS)


def _guess_scale(offsets: np.ndarray, parents: list[int]) -> float:
    pos = np.zeros_like(offsets)
    for j, p in enumerate(parents):
        if p >= 0:
            pos[j] = pos[p] + offsets[j]
    extent = float(np.ptp(pos, axis=0).max()) if len(pos) > 1 else 0.0
    return UNIT_SCALE["cm"] if extent > 10.0 else UNIT_SCALE["m"]


def read_bvh(path: str | Path, units: str = "auto") -> Motion:
    """Read a BVH file into a :class:`~codec.skeleton.Motion` in metres.

    Raises
    ------
    MotionFormatError
        With the file, the line and what was expected, for any malformed input.
    """
    lines = read_lines(path)
    toks: list[tuple[int, str]] = []  # (1-based line, token) for the hierarchy part
    motion_line = None
    for i, raw in enumerate(lines, start=1):
        s = raw.strip()
        if s.upper() == "MOTION":
            motion_line = i
            break
        # braces may touch other tokens in hand-written files
        toks.extend((i, t) for t in s.replace("{", " { ").replace("}", " } ").split())
    pos = 0

    def peek() -> tuple[int, str]:
        if pos >= len(toks):
            last = toks[-1][0] if toks else 1
            raise MotionFormatError(path, last, "unexpected end of the hierarchy")
        return toks[pos]

    def take(expected: str | None = None) -> tuple[int, str]:
        nonlocal pos
        ln, t = peek()
        if expected is not None and t.upper() != expected.upper():
            raise MotionFormatError(path, ln, f"expected {expected!r}, got {t!r}")
        pos += 1
        return ln, t

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_site: list[bool] = []

    ln, t = take()
    if t.upper() != "HIERARCHY":
        raise MotionFormatError(
            path, ln, f"expected 'HIERARCHY' at the start of a BVH file, got {t!r}"
        )
    ln, t = take()
    if t.upper() != "ROOT":
        raise MotionFormatError(path, ln, f"expected 'ROOT', got {t!r}")

    def open_joint(parent: int, is_end: bool, name: str) -> int:
        """Read a joint's '{', OFFSET and CHANNELS; its children follow in the caller's loop."""
        take("{")
        idx = len(names)
        names.append(name)
        parents.append(parent)
        ln, _ = take("OFFSET")
        vals = [take()[1] for _ in range(3)]
        offsets.append(parse_floats(path, ln, vals, "OFFSET"))
        chans: tuple[str, ...] = ()
        if not is_end:
            ln, _ = take("CHANNELS")
            lnc, n_tok = take()
            try:
                n = int(n_tok)
            except ValueError as e:
                raise MotionFormatError(
                    path, lnc, f"expected a channel count, got {n_tok!r}"
                ) from e
            if n not in (0, 3, 6):
                raise MotionFormatError(path, lnc, f"expected 0, 3 or 6 channels, got {n}")
            ch = []
            for _ in range(n):
                lnc, c = take()
                if c not in _VALID_CHANNELS:
                    raise MotionFormatError(path, lnc, f"unknown channel {c!r}")
                ch.append(c)
            chans = tuple(ch)
            n_rot = sum(c in ROTATION_CHANNELS for c in chans)
            if n_rot not in (0, 3):
                raise MotionFormatError(
                    path, ln, f"joint {name!r}: expected 0 or 3 rotation channels, got {n_rot}"
                )
        channels.append(chans)
        end_site.append(is_end)
        return idx

    # An explicit stack of open joints, not recursion: nesting depth is bounded only by the
    # file's size, never by Python's recursion limit.
    _, root_name = take()
    stack = [(open_joint(-1, False, root_name), False)]
    while stack:
        idx, is_end = stack[-1]
        ln, t = peek()
        if t == "}":
            take()
            stack.pop()
            continue
        if is_end:
            raise MotionFormatError(path, ln, f"expected '}}' closing End Site, got {t!r}")
        take()
        if t.upper() == "JOINT":
            _, nm = take()
            stack.append((open_joint(idx, False, nm), False))
        elif t.upper() == "END":
            take("Site")
            stack.append((open_joint(idx, True, f"{names[idx]}_End"), True))
        else:
            raise MotionFormatError(path, ln, f"expected 'JOINT', 'End Site' or '}}', got {t!r}")
    if pos != len(toks):
        ln, t = toks[pos]
        raise MotionFormatError(path, ln, f"expected 'MOTION' after the root joint, got {t!r}")
    if motion_line is None:
        raise MotionFormatError(path, len(lines), "no MOTION section (truncated file?)")

    off = np.array(offsets, dtype=np.float64)
    scale = _guess_scale(off, parents) if units == "auto" else UNIT_SCALE[units]

    def header(i: int, key: str) -> str:
        if i > len(lines):
            raise MotionFormatError(path, len(lines), f"expected '{key}' line, file ends")
        s = lines[i - 1].strip()
        if not s.lower().startswith(key.lower()):
            raise MotionFormatError(path, i, f"expected '{key} ...', got {s[:40]!r}")
        return s[len(key) :].strip()

    i = motion_line + 1
    frames_s = header(i, "Frames:")
    try:
        n_frames = int(frames_s)
    except ValueError as e:
        raise MotionFormatError(path, i, f"expected a frame count, got {frames_s!r}") from e
    if n_frames <= 0:
        raise MotionFormatError(path, i, f"expected at least one frame, got {n_frames}")
    ft_s = header(i + 1, "Frame Time:")
    ft = parse_floats(path, i + 1, [ft_s], "Frame Time")[0]
    if not MIN_FRAME_TIME_S <= ft <= MAX_FRAME_TIME_S:
        raise MotionFormatError(
            path,
            i + 1,
            f"expected a frame time between {MIN_FRAME_TIME_S:g} and {MAX_FRAME_TIME_S:g} s, "
            f"got {ft_s!r}",
        )
    n_chan = sum(len(c) for c in channels)
    first = i + 2
    body = [(k, s) for k, s in enumerate(lines[first - 1 :], start=first) if s.strip()]
    if len(body) < n_frames:
        raise MotionFormatError(
            path,
            len(lines),
            f"expected {n_frames} frame lines, found {len(body)} (truncated file?)",
        )
    if len(body) > n_frames:
        raise MotionFormatError(
            path, body[n_frames][0], f"expected {n_frames} frame lines, found more"
        )
    rows = []
    for k, s in body:
        parts = s.split()
        if len(parts) != n_chan:
            raise MotionFormatError(
                path, k, f"expected {n_chan} values on a frame line, got {len(parts)}"
            )
        rows.append(parts)
    try:
        data = np.array(rows, dtype=np.float64)
    except ValueError:
        for k, s in body:
            parse_floats(path, k, s.split(), "frame line")
        raise
    if not np.all(np.isfinite(data)):
        bad = int(np.argwhere(~np.isfinite(data))[0][0])
        raise MotionFormatError(path, body[bad][0], "expected finite numbers, got inf or nan")

    sk = Skeleton(tuple(names), tuple(parents), off * scale, tuple(channels), tuple(end_site))
    euler = np.zeros((n_frames, sk.n_joints, 3))
    trans = np.broadcast_to(sk.offsets, (n_frames, sk.n_joints, 3)).copy()
    col = 0
    for j, ch in enumerate(channels):
        rot_k = 0
        for c in ch:
            if c in POSITION_CHANNELS:
                trans[:, j, "XYZ".index(c[0])] = data[:, col] * scale
            else:
                euler[:, j, rot_k] = data[:, col]
                rot_k += 1
            col += 1
    fps = 1.0 / ft
    if fps >= 1.0 and abs(fps - round(fps)) < 0.01 * fps * 1e-2 + 0.01:
        fps = float(round(fps))  # "0.033333" means 30 fps, not 30.0003 (never rounded to 0)
    return motion_from_euler(sk, fps, euler, trans, source=str(path))


def write_bvh(motion: Motion, path: str | Path) -> None:
    """Write ``motion`` as BVH in metres, Y up.

    Joints without rotation channels (Acclaim bones without degrees of freedom) are written
    with three zero rotation channels, since many BVH readers reject ``CHANNELS 0``.
    """
    ft = 1.0 / motion.fps
    if not MIN_FRAME_TIME_S <= ft <= MAX_FRAME_TIME_S:  # never write what read_bvh refuses
        raise ConfigError(
            f"{path}: a BVH frame time must be between {MIN_FRAME_TIME_S:g} and "
            f"{MAX_FRAME_TIME_S:g} s, got {ft:g} s ({motion.fps:g} fps)"
        )
    sk = motion.skeleton
    euler = motion.euler_angles()
    kids: list[list[int]] = [[] for _ in range(sk.n_joints)]
    for j, p in enumerate(sk.parents):
        if p >= 0:
            kids[p].append(j)
    out: list[str] = ["HIERARCHY"]
    columns: list[np.ndarray] = []
    f = motion.n_frames

    def fmt(v: np.ndarray) -> str:
        return " ".join(f"{x:.6f}" for x in v)

    def emit(j: int, depth: int) -> None:
        """The lines of joint ``j`` up to its children; its '}' is written by the caller."""
        ind = "  " * depth
        if sk.end_site[j]:
            out.append(f"{ind}End Site")
            out.append(f"{ind}{{")
            out.append(f"{ind}  OFFSET {fmt(sk.offsets[j])}")
            return
        kw = "ROOT" if sk.parents[j] < 0 else "JOINT"
        out.append(f"{ind}{kw} {sk.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}  OFFSET {fmt(sk.offsets[j])}")
        ch = list(sk.channels[j])
        if not any(c in ROTATION_CHANNELS for c in ch):
            ch = ch + ["Zrotation", "Xrotation", "Yrotation"]
            rots = np.zeros((f, 3))
        else:
            rots = euler[:, j]
        if sk.parents[j] < 0 and not any(c in POSITION_CHANNELS for c in ch):
            ch = ["Xposition", "Yposition", "Zposition", *ch]
        out.append(f"{ind}  CHANNELS {len(ch)} {' '.join(ch)}")
        rk = 0
        for c in ch:
            if c in POSITION_CHANNELS:
                columns.append(motion.translations[:, j, "XYZ".index(c[0])])
            else:
                columns.append(rots[:, rk])
                rk += 1

    # depth first with an explicit stack (no recursion limit on deep skeletons): a joint's
    # lines, then each child's, then its closing brace
    todo: list[tuple[int, int, bool]] = [(0, 0, False)]
    while todo:
        j, depth, closing = todo.pop()
        if closing:
            out.append(f"{'  ' * depth}}}")
            continue
        emit(j, depth)
        todo.append((j, depth, True))
        todo.extend((c, depth + 1, False) for c in reversed(kids[j]))
    out.append("MOTION")
    out.append(f"Frames: {f}")
    out.append(f"Frame Time: {ft:.8f}" if ft >= 1e-3 else f"Frame Time: {ft:.8g}")
    table = np.stack(columns, axis=1) if columns else np.zeros((f, 0))
    body = "\n".join(" ".join(f"{x:.6f}" for x in row) for row in table)
    Path(path).write_text("\n".join(out) + "\n" + body + "\n", encoding="utf-8")
