"""``mocap-node sim``: the evaluation protocol of DESIGN.md section 5."""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

from codec.errors import ConfigError
from codec.stream import PRESETS
from sim.channel import ChannelSpecError, parse_loss

from .sources import load_motion


def _floats(v: str) -> list[float]:
    try:
        return [float(x) for x in v.split(",") if x.strip()]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {v!r}") from err


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="simulate streams over lossy channels and report metrics",
        description="Run clips through the nodes' encoder and decoder over a "
        "Gilbert-Elliott channel in virtual time, over several seeds, and report "
        "MPJPE (mean, spread, p95, max), velocity error, exact recoveries, bytes "
        "per frame and delay per clip, strategy and channel.",
    )
    p.add_argument(
        "--clip",
        action="append",
        required=True,
        metavar="PATH",
        help="motion (repeatable): .bvh, .amc, builtin:NAME",
    )
    p.add_argument("--skeleton", metavar="ASF", help="ASF skeleton for AMC clips")
    p.add_argument(
        "--strategies",
        default="simple,interleaved,paper,duplicate,default",
        help=f"comma-separated presets ({', '.join(PRESETS)}) or TOML config files "
        "(FILE.toml, see `mocap-node config`; reported by their file name)",
    )
    p.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="FILE.toml",
        help="a custom stream config (repeatable): run it beside --strategies",
    )
    p.add_argument("--loss", type=_floats, default=[0.74], help="stationary loss, or a list")
    p.add_argument("--burst", type=_floats, default=[35.0], help="mean burst (packets), or a list")
    p.add_argument(
        "--burst-ms",
        type=_floats,
        metavar="B[,B..]",
        help="mean burst in milliseconds instead of packets (Gilbert-Elliott in time, "
        "ge-ms), so presets sending different numbers of packets per frame meet the same "
        "channel; replaces --burst, and results carry burst_ms",
    )
    p.add_argument(
        "--no-genie",
        action="store_true",
        help="skip the genie bound (genie_mpjpe_mm_mean: a key restored whenever any packet "
        "carrying it or its redundancy arrived), which costs a second stream per run",
    )
    p.add_argument(
        "--span",
        action="store_true",
        help="also compute the bound of each preset's delay (span_mpjpe_mm_mean: a whole "
        "frame restored whenever any packet sent between its capture and its playout "
        "came; for a preset that sends a frame's data at its capture, as live-copy "
        "does, what no scheme with that delay, those packets and the nodes' "
        "interpolation beats; a frame is known no earlier than its data's send tick, so "
        "for leading or interleaved presets it is a little pessimistic), a third stream "
        "per run",
    )
    p.add_argument("--seeds", type=int, default=10, help="seeds per setting (default 10)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate clips are resampled to")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local processes (default: 2; not with --scheduler)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the sweep's jobs on a Dask distributed cluster instead of local processes: "
        "the scheduler's address, e.g. tcp://HOST:8786 (started with `dask scheduler`; each "
        "worker machine runs `dask worker tcp://HOST:8786` with mocap-node[cluster] installed). "
        "Same jobs, same seeds, same results as a local run",
    )
    p.add_argument(
        "--scheduler-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the scheduler to answer and for its first worker (default 10)",
    )
    p.add_argument("--json", metavar="FILE", help="write {results, elapsed_s}")
    p.add_argument("--csv", metavar="FILE", help="write the results as CSV")
    p.add_argument("--figure", metavar="FILE.png", help="MPJPE-vs-loss figure (needs matplotlib)")
    p.set_defaults(func=run)


def _progress(i: int, n: int) -> None:
    w = 30
    k = int(w * i / n)
    print(f"\r[{'#' * k}{'.' * (w - k)}] {i}/{n} runs", end="", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from sim.experiment import Experiment, summarise

    from . import config_file

    names = [s.strip() for s in args.strategies.split(",") if s.strip()] + args.config
    strategies: list[str] = []
    overrides: dict[str, object] = {}
    for s in names:
        if s.endswith(".toml"):
            cf = config_file.load(s)
            if cf.fields["fps"] != args.fps:
                raise ConfigError(f"{s}: fps {cf.fields['fps']:g} differs from --fps {args.fps:g}")
            s = cf.label
            if s in PRESETS or s in overrides:
                raise ConfigError(f"config file name {s!r} is taken: rename the file")
            overrides[s] = {"custom": True, **cf.fields}
        elif s not in PRESETS:
            raise ConfigError(
                f"unknown strategy {s!r}; expected one of {', '.join(PRESETS)} or a FILE.toml"
            )
        strategies.append(s)
    in_ms = args.burst_ms is not None
    bursts = args.burst_ms if in_ms else args.burst
    if in_ms and args.figure:
        raise ConfigError("--figure draws bursts in packets: drop --burst-ms or --figure")
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be at least 1, got {args.seeds}")
    if args.scheduler and args.workers is not None:
        raise ConfigError("--workers sets local processes: the cluster of --scheduler has its own")
    if not args.scheduler_timeout > 0:
        raise ConfigError(f"--scheduler-timeout must be positive, got {args.scheduler_timeout:g}")
    settings = []
    for lo in args.loss:
        if not 0.0 <= lo < 1.0:
            raise ConfigError(f"--loss must be in [0, 1), got {lo:g}")
        for b in bursts:
            try:
                if lo > 0:
                    parse_loss(f"{'ge-ms' if in_ms else 'ge'}:{lo},{b}")
                settings.append((lo, b))
            except ChannelSpecError as e:
                if len(args.loss) == 1 and len(bursts) == 1:
                    flag = "--burst-ms" if in_ms else "--burst"
                    raise ConfigError(f"--loss {lo:g} {flag} {b:g}: {e}") from e
                print(f"skipping loss {lo:g} with burst {b:g}: {e}", file=sys.stderr)
    t0 = time.perf_counter()
    motions = {
        Path(c).name if not c.startswith("builtin:") else c: load_motion(c, args.skeleton, args.fps)
        for c in args.clip
    }
    ex = Experiment(
        motions,
        strategies,
        args.loss,
        bursts,
        args.seeds,
        overrides,
        settings=settings,
        burst_ms=in_ms,
        genie=not args.no_genie,
        span=args.span,
    )
    if args.scheduler:
        from sim.cluster import run_on_cluster

        results = run_on_cluster(ex, args.scheduler, _progress, args.scheduler_timeout)
    else:
        results = ex.run(workers=args.workers, progress=_progress)
    print(file=sys.stderr)
    rows = summarise(results)
    elapsed = time.perf_counter() - t0
    hdr = (
        f"{'clip':22} {'strategy':12} {'loss':>5} {'burst':>5} {'MPJPE mm':>14} {'p95':>7} "
        f"{'max':>7} {'vel mm':>7} {'exact':>6} {'wrong':>6} {'genie':>6} {'B/frame':>7} "
        f"{'delay s':>7}" + (f" {'span':>6}" if args.span else "")
    )
    print(hdr)
    for r in rows:
        print(
            f"{str(r['clip'])[:22]:22} {r['strategy']:12} {r['loss']:>5.2f} "
            f"{r['burst'] if r['burst'] is not None else str(r['burst_ms']) + 'ms':>5} "
            f"{r['mpjpe_mm_mean']:>7.1f} ±{r['mpjpe_mm_std']:>5.1f} {r['mpjpe_mm_p95']:>7.1f} "
            f"{r['mpjpe_mm_max']:>7.0f} {r['velocity_err_mm_mean']:>7.2f} "
            f"{r['exact_share']:>6.3f} {r['wrong_share']:>6.3f} "
            f"{r['genie_mpjpe_mm_mean']:>6.1f} {r['bytes_per_frame']:>7} {r['delay_s']:>7.2f}"
            + (f" {r['span_mpjpe_mm_mean']:>6.1f}" if args.span else "")
        )
    print(f"elapsed {elapsed:.1f} s for {len(results)} runs", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps({"results": rows, "elapsed_s": elapsed}, indent=1))
    if args.csv and rows:
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    if args.figure:
        from sim.plots import sweep_figure

        sweep_figure(rows, args.figure)
    return 0
