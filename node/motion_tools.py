"""``mocap-node info`` and ``mocap-node convert``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from codec.errors import ConfigError
from codec.formats import write_bvh
from codec.skeleton import Motion, positions

from .sources import load_motion


def add_motion_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "path", metavar="PATH", help="motion: a .bvh file, an .amc file, or builtin:walk|jump|flip"
    )
    p.add_argument(
        "--skeleton",
        metavar="ASF",
        help="ASF skeleton for an AMC file (default: the ASF beside it named by subject)",
    )


def add_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "info",
        help="describe a motion: joints, frames, fps, duration, extent",
        description="Describe a motion file: joints, frames, frame rate, "
        "duration, units and the bounding box of its joint positions.",
    )
    add_motion_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run_info)


def motion_info(m: Motion) -> dict[str, object]:
    pos = positions(m)
    lo, hi = pos.reshape(-1, 3).min(0), pos.reshape(-1, 3).max(0)
    sk = m.skeleton
    return {
        "source": m.source,
        "frames": m.n_frames,
        "fps": m.fps,
        "duration_s": m.duration_s,
        "joints": [n for n, e in zip(sk.names, sk.end_site) if not e],
        "end_sites": sum(sk.end_site),
        "channels": sum(len(c) for c in sk.channels),
        "units": "m",
        "bbox_min_m": lo.round(4).tolist(),
        "bbox_max_m": hi.round(4).tolist(),
        "rest_height_m": round(sk.height(), 4),
    }


def run_info(args: argparse.Namespace) -> int:
    info = motion_info(load_motion(args.path, args.skeleton))
    if args.json:
        print(json.dumps(info))
        return 0
    joints = info["joints"]
    assert isinstance(joints, list)
    print(f"source     {info['source']}")
    print(f"frames     {info['frames']} at {info['fps']:g} fps ({info['duration_s']:.2f} s)")
    print(f"joints     {len(joints)} (+{info['end_sites']} end sites), {info['channels']} channels")
    print(f"units      metres; rest height {info['rest_height_m']} m")
    print(f"bbox       {info['bbox_min_m']} .. {info['bbox_max_m']}")
    print(f"names      {' '.join(joints)}")
    return 0


def add_convert(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "convert",
        help="convert a motion to BVH (metres) or joint positions (.npz)",
        description="Convert a motion. OUT ending in .bvh writes BVH in metres, "
        "Y up; OUT ending in .npz writes global joint positions in metres "
        "(arrays positions, names, parents, fps, frame_index).",
    )
    add_motion_arguments(p)
    p.add_argument("--fps", type=float, help="resample to this frame rate first (e.g. 30)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output .bvh or .npz")
    p.set_defaults(func=run_convert)


def write_positions_npz(
    path: str | Path,
    m: Motion,
    pos: np.ndarray | None = None,
    frame_index: np.ndarray | None = None,
) -> None:
    """The positions file: what ``convert`` writes and what ``recv --positions`` writes."""
    pos = positions(m) if pos is None else pos
    idx = np.arange(len(pos)) if frame_index is None else frame_index
    np.savez(
        path,
        positions=pos.astype(np.float64),
        names=np.array(m.skeleton.names),
        parents=np.array(m.skeleton.parents, dtype=np.int32),
        fps=np.float64(m.fps),
        frame_index=np.asarray(idx, dtype=np.int64),
    )


def run_convert(args: argparse.Namespace) -> int:
    if args.fps is not None and not args.fps > 0:
        raise ConfigError(f"--fps must be positive, got {args.fps}")
    out = Path(args.output)
    ext = out.suffix.lower()
    if ext not in (".bvh", ".npz"):
        raise ConfigError(f"{out}: output must end in .bvh or .npz")
    m = load_motion(args.path, args.skeleton, args.fps)
    if ext == ".bvh":
        write_bvh(m, out)
    else:
        write_positions_npz(out, m)
    print(f"wrote {out} ({m.n_frames} frames at {m.fps:g} fps, {m.skeleton.n_joints} joints)")
    return 0
