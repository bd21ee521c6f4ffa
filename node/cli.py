"""``mocap-node``: one entry point, one sub-command per job.

Every command turns a user error (bad file, bad URL, out-of-range value) into one line on
stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import NoReturn

from codec.errors import CodecError
from transports.errors import TransportError

from . import bench, config_cmd, demo, motion_tools, receiver, relay, sender, simulate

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
    for command in (bench, simulate, sender, receiver, relay, demo, config_cmd):
        command.add_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (CodecError, TransportError, OSError) as e:
        print(f"mocap-node {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
