"""Line-oriented reading shared by the text formats: CRLF, tabs and trailing blanks tolerated."""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import MotionFormatError


def read_lines(path: str | Path) -> list[str]:
    """All lines of a text file, without line endings; raises on missing or empty files."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError as e:
        raise MotionFormatError(p, None, "file not found") from e
    except IsADirectoryError as e:
        raise MotionFormatError(p, None, "is a directory, expected a motion file") from e
    except OSError as e:
        raise MotionFormatError(p, None, f"cannot read: {e.strerror}") from e
    if not data.strip():
        raise MotionFormatError(p, None, "file is empty")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    if "\x00" in text:
        raise MotionFormatError(p, None, "binary data (NUL bytes): not a text motion file")
    return text.splitlines()


def parse_floats(path: str | Path, line_no: int, tokens: list[str], what: str) -> list[float]:
    """Finite floats from tokens, or an error naming the first token that is not one.

    ``nan`` and ``inf`` parse as floats in Python but are never a length, an angle or a time:
    they are refused here, where the line is known, rather than written out or met later.
    """
    out = []
    for t in tokens:
        try:
            v = float(t)
        except ValueError as e:
            raise MotionFormatError(path, line_no, f"expected a number in {what}, got {t!r}") from e
        if not math.isfinite(v):
            raise MotionFormatError(path, line_no, f"expected a finite number in {what}, got {t!r}")
        out.append(v)
    return out


def floats_after(
    path: str | Path, line_no: int, parts: list[str], count: int, what: str | None = None
) -> list[float]:
    """Exactly ``count`` finite floats after the keyword ``parts[0]`` of a line."""
    key = parts[0]
    if len(parts) - 1 != count:
        plural = "s" if count > 1 else ""
        raise MotionFormatError(
            path, line_no, f"expected {count} value{plural} after {key!r}, got {len(parts) - 1}"
        )
    return parse_floats(path, line_no, parts[1:], what or key)
