"""Exceptions raised by :mod:`codec`.

Every class also inherits the builtin a caller would naturally catch::

    CodecError
     +-- MotionFormatError (ValueError)   a motion or skeleton file is malformed
     +-- ConfigError (ValueError)         parameters that cannot work together
     +-- FragmentError (ValueError)       a wire structure failed its checks
     +-- AuthError (ValueError)           a packet without a valid tag, or a replay
     +-- InputError (ValueError)          an array handed to a kernel wrapper has the wrong
                                          dtype, shape or non-finite values
"""

from __future__ import annotations

from pathlib import Path


class CodecError(Exception):
    """Base class of every error the codec raises."""


class MotionFormatError(CodecError, ValueError):
    """A motion or skeleton file does not parse.

    The message always names the file, the line (1-based, when known) and what was expected,
    so the CLI can print it as one line.
    """

    def __init__(self, path: str | Path, line: int | None, message: str) -> None:
        self.path = str(path)
        self.line = line
        self.reason = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class ConfigError(CodecError, ValueError):
    """Parameters that are out of range or inconsistent with each other."""


class FragmentError(CodecError, ValueError):
    """A packet, fragment or config blob failed a length, version or CRC check."""


class AuthError(CodecError, ValueError):
    """A packet without a valid authentication tag, or a replay of one already seen."""


class InputError(CodecError, ValueError):
    """An array handed to a typed kernel wrapper has the wrong dtype or shape, or holds
    non-finite values; checked before the kernel runs, so a kernel never sees bad input."""
