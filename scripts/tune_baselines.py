"""Tune the `-copy` and `-fec` baseline presets by a measured sweep on the TUNING clips.

The evaluation clips (07_05, 131_04, 85_14-neo) are never used here: the candidates are
ranked on 003_01, 003_02, 03_03 and 135_06 (CMU trials in shared/data/cmu), at the issue's
three channel points, by the geometric mean of MPJPE over clips, points and seeds. Every
candidate keeps at least the bytes per frame and at least the delay of the syndrome preset it
is the baseline of, and stays within its latency class.

    python scripts/tune_baselines.py copy-default --seeds 3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from codec.stream.config import FIXED16, StreamConfig, preset
from node.sources import load_motion
from sim.channel import parse_loss
from sim.experiment import evaluate, simulate_stream

DATA = "/work/shared/data/cmu/"
TUNING_CLIPS = ("003_01.bvh", "003_02.bvh", "03_03.bvh", "135_06-martialArts.amc")
# the byte budget must hold on the evaluation clips' skeletons too (their motion is not used)
ALL_CLIPS = (*TUNING_CLIPS, "07_05-walk.amc", "131_04-dance.amc", "85_14-neo.bvh")
POINTS = ((0.74, 35.0), (0.5, 10.0), (0.3, 5.0))
# live is judged at 10 % loss in 100 ms bursts (ge-ms) and at 30 %/5 packets
LIVE_POINTS = ((0.1, "100ms"), (0.3, 5.0))
CLASS_FRAMES = {"default": 300, "interactive": 30, "live": 4}  # delay limits at 30 fps


def _copy_candidates(target: str) -> list[dict[str, Any]]:
    limit = CLASS_FRAMES[target]
    ref_lat = _reference_latency(target)
    mps = _reference_field(target, "max_packet_size")
    out = []
    for w in range(1, 151):
        # the longest lead the class allows (D_L <= D_I): as much delay as it may have
        lead = min(w if w > 1 else 255, limit - 2 * w + 1)
        if lead < 2 or not ref_lat <= 2 * w + lead - 1 <= limit:
            continue
        # two copies (the syndrome preset's bytes): the largest offset is the lead, the
        # other anywhere below it
        step = max(1, lead // 8)
        for d1 in range(step, lead, step):
            for il in ("spread", "random"):
                out.append(
                    {
                        "window": w,
                        "offsets": (d1, lead),
                        "interleaver": il,
                        "max_packet_size": mps,
                    }
                )
    return out


def _fec_candidates(target: str) -> list[dict[str, Any]]:
    """The fec block is the interleaving window, so the class fixes it (2 D_I - 1 frames of
    delay at least the syndrome preset's); the packet size sets the share granularity; the
    parity is the least that gives every clip's skeleton (tuning and evaluation clips alike)
    at least the syndrome preset's bytes per frame. Candidates more than 10 % over those
    bytes on any clip are left out (more bytes would flatter the baseline)."""
    from codec.errors import ConfigError

    limit = CLASS_FRAMES[target]
    ref_lat = _reference_latency(target)
    w = (limit + 1) // 2  # the longest block the class allows (2 D_I - 1 <= limit)
    if 2 * w - 1 < ref_lat:
        print(f"fec: no block reaches {target}'s delay within the class", file=sys.stderr)
    skeletons = [load_motion(DATA + c, None, 30.0).skeleton for c in ALL_CLIPS]
    out = []
    for mps in sorted({1200, 600, 300, 200, _reference_field(target, "max_packet_size")}):
        pct = None
        for p in range(1, 400):
            try:
                cfgs = [
                    StreamConfig(
                        skeleton=sk,
                        strategy="fec",
                        representation="positions",
                        quantizer=FIXED16,
                        window=w,
                        offsets=(),
                        fec_parity=p,
                        max_packet_size=mps,
                    )
                    for sk in skeletons
                ]
            except ConfigError:
                break
            refs = [preset(target, sk).bytes_per_frame for sk in skeletons]
            if all(c.bytes_per_frame >= r for c, r in zip(cfgs, refs)):
                if all(c.bytes_per_frame <= 1.1 * r for c, r in zip(cfgs, refs)):
                    pct = p
                break
        if pct is None:
            continue
        for il in ("spread", "random", "none"):
            out.append({"window": w, "max_packet_size": mps, "fec_parity": pct, "interleaver": il})
    return out


def _reference_field(target: str, name: str) -> Any:
    from codec.stream.config import _all_presets

    return _all_presets()[target].get(name, 1200)


def _reference_latency(target: str) -> int:
    from codec.skeleton import Skeleton

    sk = Skeleton.from_dict(
        {"names": ["r"], "parents": [-1], "offsets": [[0, 0, 0]], "channels": [[]]}
    )
    return preset(target, sk).latency_frames


def _base(kind: str) -> dict[str, Any]:
    return {
        "strategy": "duplicate" if kind == "copy" else "fec",
        "representation": "positions",
        "quantizer": FIXED16,
        **({"offsets": ()} if kind == "fec" else {}),
    }


def run(args: argparse.Namespace) -> int:
    kind, target = args.family.split("-", 1)
    motions = {c: load_motion(DATA + c, None, 30.0) for c in TUNING_CLIPS}
    if args.candidates:
        with open(args.candidates) as fh:
            cands = json.load(fh)
        for c in cands:
            if "offsets" in c:
                c["offsets"] = tuple(c["offsets"])
    elif kind == "copy":
        cands = _copy_candidates(target)
    else:
        cands = _fec_candidates(target)
    if args.only:
        cands = [c for c in cands if all(str(c.get(k)) == v for k, v in args.only)]
    if args.coarse:
        cands = [c for c in cands if c["window"] % args.coarse == 0]
    print(f"{len(cands)} candidates for {args.family}", file=sys.stderr)
    rows = []
    t0 = time.perf_counter()
    for i, cand in enumerate(cands):
        logs = []
        per_point: dict[str, list[float]] = {}
        bpf = lat = 0
        for motion in motions.values():
            ref_cfg = preset(target, motion.skeleton, fps=30.0)
            cfg = StreamConfig(
                skeleton=motion.skeleton, fps=30.0, name=args.family, **{**_base(kind), **cand}
            )
            if cfg.bytes_per_frame < ref_cfg.bytes_per_frame:
                break
            bpf, lat = cfg.bytes_per_frame, cfg.latency_frames
            for lo, b in LIVE_POINTS if target == "live" else POINTS:
                spec = f"ge-ms:{lo},{b[:-2]}" if isinstance(b, str) else f"ge:{lo},{b}"
                for seed in range(1, args.seeds + 1):
                    run_ = simulate_stream(motion, cfg, parse_loss(spec, seed))
                    mp = evaluate(run_, motion).mpjpe_mm
                    logs.append(math.log(max(mp, 1e-3)))
                    per_point.setdefault(f"{lo}/{b}", []).append(mp)
        else:
            row = {
                **{k: (list(v) if isinstance(v, tuple) else v) for k, v in cand.items()},
                "geo_mpjpe_mm": math.exp(float(np.mean(logs))),
                **{k: float(np.mean(v)) for k, v in per_point.items()},
                "bytes_per_frame_last_clip": bpf,
                "latency_frames": lat,
            }
            rows.append(row)
            print(
                f"[{i + 1}/{len(cands)} {time.perf_counter() - t0:.0f}s] {cand} "
                f"geo {row['geo_mpjpe_mm']:.1f}",
                file=sys.stderr,
            )
    rows.sort(key=lambda r: r["geo_mpjpe_mm"])
    for r in rows[:15]:
        print(json.dumps(r))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"family": args.family, "clips": TUNING_CLIPS, "rows": rows}, fh, indent=1)
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("family", help="copy-default | copy-interactive | fec-default | fec-interactive")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--coarse", type=int, default=0, help="only windows divisible by this")
    p.add_argument("--candidates", metavar="FILE.json", help="a list of field dicts to try")
    p.add_argument(
        "--only", nargs=2, action="append", metavar=("FIELD", "VALUE"), help="filter candidates"
    )
    return run(p.parse_args())


if __name__ == "__main__":
    sys.exit(main())
