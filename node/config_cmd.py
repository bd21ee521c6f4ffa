"""``mocap-node config``: stream configs as TOML files (show a preset, check a file)."""

from __future__ import annotations

import argparse
import sys

from codec.errors import ConfigError
from codec.stream import PRESETS
from codec.stream.config import REFERENCE_FPS

from . import config_file
from .common import positive


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "config",
        help="print a preset as a TOML config file, or check one",
        description="Stream configs as TOML files. `show PRESET` prints every field of a "
        "preset (all but the skeleton, which comes from the motion source); edit it and "
        "pass it to `send --config FILE` or `sim --config FILE` / `sim --strategies "
        "FILE.toml`. `check FILE` validates a file and prints what it costs. A file may "
        'start from a preset (`preset = "default"`) and set only what differs.',
    )
    ops = p.add_subparsers(dest="op", metavar="OP")
    ops.required = True
    show = ops.add_parser("show", help="print a preset (or a checked file) as TOML")
    show.add_argument("preset", metavar="PRESET|FILE", help=f"one of {', '.join(PRESETS)}")
    show.add_argument(
        "--fps",
        type=positive(),
        help=f"the stream rate to show a preset at (default {REFERENCE_FPS:g}): the latency "
        "classes and their baselines keep their window and offsets in time, so their frames "
        "scale with it",
    )
    check = ops.add_parser("check", help="validate a TOML config file")
    check.add_argument("file", metavar="FILE", help="the TOML config file")
    check.add_argument(
        "--clip",
        metavar="PATH",
        help="also build it on this motion's skeleton (bytes per frame depend on it)",
    )
    check.add_argument("--skeleton", metavar="ASF", help="ASF skeleton for an AMC clip")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.op == "show":
        if args.preset in PRESETS:
            fps = REFERENCE_FPS if args.fps is None else args.fps
            fields = config_file.preset_fields(args.preset, fps)
            note = f'preset "{args.preset}"'
            if fps != REFERENCE_FPS:
                note += f" at {fps:g} fps"
        elif args.fps is not None:
            raise ConfigError("--fps shows a preset at a rate; a config file has its own fps")
        elif args.preset.endswith(".toml"):
            fields = config_file.load(args.preset).fields
            note = f"from {args.preset}"
        else:
            raise ConfigError(
                f"unknown preset {args.preset!r}; expected one of {', '.join(PRESETS)} "
                "or a FILE.toml"
            )
        sys.stdout.write(
            config_file.to_toml(
                fields,
                f"mocap-node stream config, {note}.\n"
                "Every field but the skeleton, which comes from the motion source.",
            )
        )
        return 0
    cf = config_file.load(args.file)
    line = f"{args.file}: ok ({cf.fields['strategy']}"
    if args.clip:
        from .sources import load_motion

        motion = load_motion(args.clip, args.skeleton, cf.fields["fps"])
        cfg = cf.build(motion.skeleton)
        line += (
            f", {cfg.bytes_per_frame} B/frame, {cfg.latency_s:.2f} s delay on "
            f"{args.clip}'s skeleton"
        )
    print(line + ")")
    return 0
