"""``mocap-node``: one entry point, one sub-command per job.

Every command turns a user error (bad file, bad URL, out-of-range value) into one line on
stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import NoReturn

from codec.errors import CodecError

from . import motion_tools

EXIT_USAGE = 2


class OneLineParser(argparse.ArgumentParser):
    """Usage errors as one line (``mocap-node CMD: error: ...``) and exit status 2;
    ``--help`` still shows the full usage."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="mocap-node",
        description="Stream motion capture over lossy links with interleaved LDPC syndromes "
        "and an inverse-kinematics representation.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    motion_tools.add_info(sub)
    motion_tools.add_convert(sub)
    for mod in _optional_commands():
        mod.add_command(sub)
    return parser


def _optional_commands() -> list[ModuleType]:
    """Commands of later layers; each module exposes ``add_command(subparsers)``."""
    import importlib

    mods = []
    for name in ("bench", "simulate", "sender", "receiver", "relay", "demo"):
        try:
            mods.append(importlib.import_module(f"node.{name}"))
        except ModuleNotFoundError as e:
            if e.name != f"node.{name}":
                raise
    return mods


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (CodecError, OSError) as e:
        print(f"mocap-node {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except _extra_errors() as e:
        print(f"mocap-node {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE


def _extra_errors() -> tuple[type[BaseException], ...]:
    try:
        from transports.errors import TransportError
    except ImportError:  # pragma: no cover - transports is part of the distribution
        return ()
    return (TransportError,)


if __name__ == "__main__":
    sys.exit(main())
