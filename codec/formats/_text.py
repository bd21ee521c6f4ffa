"""Line-oriented reading shared by the text formats: CRLF, tabs and trailing blanks tolerated."""

from __future__ import annotations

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
    """Floats from tokens, or an error naming the first token that is not a number."""
    out = []
    for t in tokens:
        try:
            out.append(float(t))
        except ValueError as e:
            raise MotionFormatError(path, line_no, f"expected a number in {what}, got {t!r}") from e
    return out
