"""Measure syndrome-coding candidates (issue 12's codec levers) on the TUNING clips.

The evaluation clips (07_05, 131_04, 85_14-neo) are never used here: candidates run on
003_01, 003_02, 03_03 and 135_06 (CMU trials in shared/data/cmu) at 30 fps (--fps), at the given
channel points, over seeds 1..N, and each prints its MPJPE per point (mean over clips and
seeds), its ratio to the first candidate (the reference, e.g. the copy scheme with the same
schedule and bytes), the share of recovered keys that were wrong (accepted, not exact),
bytes per frame and delay.

    python scripts/tune_coding.py --seeds 3 --points 0.74/35,0.5/10 \
        'copy=duplicate:window=120,offsets=20/60' \
        'rc3x32=default:window=120,offsets=20/60/100,syndrome_bits=32,syndrome_code=rc'
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np

from codec.quantize import Quantizer
from codec.stream import JointStatus, decoder, syndromes
from codec.stream.config import preset
from node.sources import load_motion
from sim.channel import parse_loss
from sim.experiment import evaluate, simulate_stream
from sim.genie import Recorder, genie_mpjpe

DATA = "/work/shared/data/cmu/"
TUNING_CLIPS = ("003_01.bvh", "003_02.bvh", "03_03.bvh", "135_06-martialArts.amc")
_MOTIONS: dict[tuple[str, float], Any] = {}


def parse_candidate(text: str) -> tuple[str, str, dict[str, Any]]:
    """``name=preset:field=value,...`` (tuples as ``a/b/c``)."""
    name, rest = text.split("=", 1)
    base, _, fields = rest.partition(":")
    over: dict[str, Any] = {}
    for item in filter(None, fields.split(",")):
        k, v = item.split("=", 1)
        if "/" in v:
            over[k] = tuple(int(x) for x in v.split("/"))
        elif k in ("quantizer", "angle_quantizer"):
            kind, bits, lo, hi = v.split(";")
            over[k] = Quantizer(kind, int(bits), float(lo), float(hi))
        else:
            try:
                over[k] = int(v)
            except ValueError:
                over[k] = v
    if "offsets" in over and isinstance(over["offsets"], int):
        over["offsets"] = (over["offsets"],)
    elif over.get("offsets") == "":  # offsets= : none
        over["offsets"] = ()
    return name, base, over


def _motion(clip: str, fps: float = 30.0) -> Any:
    """A tuning clip; ``NAME+pos``: the same motion with a position channel on every joint
    (constant: its offset), as some exporters write (the shared 85_14-neo does)."""
    if (clip, fps) not in _MOTIONS:
        name, _, variant = clip.partition("+")
        skel = None
        if name.endswith(".amc"):
            skel = DATA + {"135": "135-martialArts.asf"}[name.split("_")[0]]
        m = load_motion(DATA + name, skeleton=skel, fps=fps)
        if variant == "pos":
            sk = m.skeleton
            pos = ("Xposition", "Yposition", "Zposition")
            chans = tuple(
                ch if not ch or sk.has_position(j) else pos + ch for j, ch in enumerate(sk.channels)
            )
            m = replace(m, skeleton=replace(sk, channels=chans))
        _MOTIONS[clip, fps] = m
    return _MOTIONS[clip, fps]


def run_one(
    args: tuple[str, str, dict[str, Any], str, float, float, int, float, bool, bool, bool],
) -> dict[str, Any]:
    name, base, over, clip, loss, burst, seed, fps, in_ms, with_genie, with_span = args
    m = _motion(clip, fps)
    cfg = preset(base, m.skeleton, fps=m.fps, **over)
    rec_loss = Recorder(parse_loss(f"{'ge-ms' if in_ms else 'ge'}:{loss},{burst}", seed))
    run = simulate_stream(m, cfg, rec_loss)
    met = evaluate(run, m)
    truth = cfg.layout.keys_from_motion(m)[run.frame_index]
    rot = cfg.layout.is_rotation()
    exp = truth.copy()
    exp[:, ~rot] = cfg.quantizer.round_trip(truth[:, ~rot])
    if rot.any():
        exp[:, rot] = cfg.angle_quantizer.round_trip(truth[:, rot])
    rec = run.key_status == JointStatus.RECOVERED
    exact = np.all(run.keys == exp, axis=-1)
    return {
        "name": name,
        "clip": clip,
        "loss": loss,
        "burst": burst,
        "seed": seed,
        "mpjpe": met.mpjpe_mm,
        "genie": genie_mpjpe(m, cfg, rec_loss, run) if with_genie else float("nan"),
        "span": genie_mpjpe(m, cfg, rec_loss, run, span=True) if with_span else float("nan"),
        "recovered": int(rec.sum()),
        "wrong": int((rec & ~exact).sum()),
        "bytes": cfg.bytes_per_frame,
        "delay": cfg.latency_s,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("candidates", nargs="+")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument(
        "--points",
        default="0.74/35,0.5/10,0.3/5",
        help="channel points LOSS/BURST, the burst in packets (ge), or in milliseconds "
        "with an ms suffix (ge-ms: 0.3/167ms); all points in one unit",
    )
    ap.add_argument(
        "--genie",
        action="store_true",
        help="also print each candidate's genie bound (sim.genie) per point",
    )
    ap.add_argument(
        "--span",
        action="store_true",
        help="also print the bound of each candidate's delay (sim.genie span: a whole frame "
        "restored whenever any packet came between its capture and its playout; a bound on "
        "every scheme of that delay for a candidate that sends a frame's data at its capture; a "
        "little pessimistic for leading or interleaved ones)",
    )
    ap.add_argument("--clips", default=",".join(TUNING_CLIPS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json")
    ap.add_argument(
        "--versus",
        default="",
        metavar="A,B",
        help="also print each candidate's MPJPE over the better of candidates A and B per "
        "clip, as the README's baselines tables do (mean over clips, and the worst clip)",
    )
    ap.add_argument("--fps", type=float, default=30.0, help="frame rate the clips are resampled to")
    ap.add_argument(
        "--ml",
        default="",
        help="ML decoder settings to try: p_accept=0.9,nu=0,sigma_scale=1,early=0",
    )
    a = ap.parse_args()
    for item in filter(None, a.ml.split(",")):
        k, v = item.split("=")
        if k == "shift":
            syndromes.SHIFT_ESTIMATES = bool(int(v))
        elif k == "shift_min":
            syndromes.SHIFT_MIN_KEYS = int(v)
        elif k == "shift_floor":
            syndromes.SHIFT_SIGMA_FLOOR = float(v)
        elif k == "shift_scale":
            syndromes.SHIFT_SIGMA_SCALE = float(v)
        elif k == "passes":
            syndromes.ANCHOR_PASSES = int(v)
        elif k == "bone_tol":
            syndromes.BONE_TOL = float(v)
        elif k == "cap_ms":
            decoder.DECODE_CAP_MS = float(v) if float(v) > 0 else None
        elif k == "charge":
            syndromes.CHARGE_RETRIES = decoder.CHARGE_EARLY = bool(int(v))
        elif k == "early":
            decoder.EARLY_ML = bool(int(v))
        elif k == "sigma_scale":
            syndromes.ML_SIGMA_SCALE = float(v)
        else:
            kind = int if k == "max_candidates" else float
            syndromes.ML_PARAMS = replace(syndromes.ML_PARAMS, **{k: kind(v)})  # type: ignore[arg-type]
    cands = [parse_candidate(c) for c in a.candidates]
    versus = [v for v in a.versus.split(",") if v]
    unknown = sorted(set(versus) - {n for n, _, _ in cands})
    if unknown or len(versus) not in (0, 2):
        ap.error(f"--versus takes two candidates' names, got {a.versus!r}")
    in_ms = a.points.endswith("ms")
    if any(p.endswith("ms") != in_ms for p in a.points.split(",")):
        ap.error(f"--points: give every burst in packets or every one in ms, got {a.points!r}")
    points = [tuple(float(x) for x in p.removesuffix("ms").split("/")) for p in a.points.split(",")]
    clips = a.clips.split(",")
    jobs = [
        (n, b, o, clip, lo, bu, s, a.fps, in_ms, a.genie, a.span)
        for n, b, o in cands
        for clip in clips
        for lo, bu in points
        for s in range(1, a.seeds + 1)
    ]
    with ProcessPoolExecutor(a.workers) as ex:
        rows = list(ex.map(run_one, jobs, chunksize=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f)
    ref = cands[0][0]

    def mean(name: str, lo: float, bu: float, field: str = "mpjpe") -> float:
        v = [r[field] for r in rows if r["name"] == name and (r["loss"], r["burst"]) == (lo, bu)]
        return float(np.mean(v))

    for n, _, _ in cands:
        mine = [r for r in rows if r["name"] == n]
        rec = sum(r["recovered"] for r in mine)
        wrong = sum(r["wrong"] for r in mine)
        cells = []
        for lo, bu in points:
            mm = mean(n, lo, bu)
            cells.append(f"{lo:g}/{bu:g}: {mm:6.2f} mm ({mm / mean(ref, lo, bu):.3f}x)")
            if a.genie:
                cells[-1] += f" genie {mean(n, lo, bu, 'genie'):6.2f}"
            if a.span:
                cells[-1] += f" span {mean(n, lo, bu, 'span'):6.2f}"
        print(
            f"{n:>14}  {'  '.join(cells)}  wrong {wrong}/{rec} = {wrong / max(rec, 1):.4f}  "
            f"{mine[0]['bytes']} B/frame (first clip)  {mine[0]['delay']:.2f} s"
        )
    if versus:
        _versus(rows, [n for n, _, _ in cands], versus, points, clips)
    return 0


def _versus(
    rows: list[dict[str, Any]],
    names: list[str],
    base: list[str],
    points: list[tuple[float, ...]],
    clips: list[str],
) -> None:
    """Per point: the candidate's MPJPE over the better baseline on each clip (means over
    seeds), averaged over clips, and the worst clip."""

    def mm(name: str, clip: str, lo: float, bu: float, field: str = "mpjpe") -> float:
        v = [
            r[field]
            for r in rows
            if (r["name"], r["clip"], r["loss"], r["burst"]) == (name, clip, lo, bu)
        ]
        return float(np.mean(v))

    print(f"\nagainst the better of {' and '.join(base)} per clip (mean over clips; worst):")
    for n in names:
        if n in base:
            continue
        cells = []
        for lo, bu in points:
            best = [min(mm(b, c, lo, bu) for b in base) for c in clips]
            r = [mm(n, c, lo, bu) / bb for c, bb in zip(clips, best)]
            cells.append(f"{lo:g}/{bu:g}: {np.mean(r):.3f}x (worst {max(r):.2f})")
            for bound in ("genie", "span"):
                g = [mm(n, c, lo, bu, bound) / bb for c, bb in zip(clips, best)]
                if np.all(np.isfinite(g)):
                    cells[-1] += f" {bound} {np.mean(g):.3f}x"
        print(f"{n:>14}  {'  '.join(cells)}")


if __name__ == "__main__":
    sys.exit(main())
