"""``mocap-node bench``: benchmark commands that print numbers (never timed assertions).

``bench ldpc``        decoder latency per block and per frame, against the ``ldpc`` package
``bench ldpc-table``  the README's trade-off table (exact share, undetected wrong decodes)
``bench transports``  packets per second through udp, serial (pty), can (virtual), virtual
``bench decode``      the receive path's worst frame per preset, by stage (``--cpu``: CPU per
                      second of stream, to size a render node)
``bench sim``         simulator throughput, frames per second on one core
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from .common import positive


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="benchmarks that print numbers (ldpc, ldpc-table, decode, transports, sim)",
        description="Benchmarks. Each prints a table, or one JSON object with "
        "--json. Medians over repeated runs; one core.",
    )
    p.add_argument(
        "what",
        choices=["ldpc", "ldpc-table", "transports", "decode", "sim"],
        help="which benchmark",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--clip",
        metavar="PATH",
        help="decode: the motion to stream (looped to 40 s; default builtin:flip)",
    )
    p.add_argument(
        "--fps", type=positive(), default=30.0, help="decode: stream frame rate (default 30)"
    )
    p.add_argument(
        "--preset",
        action="append",
        metavar="NAME",
        help="decode: a preset to time (repeatable; default every preset and `limits`, the "
        "costliest config the receiver accepts from a peer)",
    )
    p.add_argument(
        "--performers",
        type=positive(int),
        default=1,
        help="decode: sessions decoded side by side in one process (default 1)",
    )
    p.add_argument(
        "--keys",
        type=positive(int),
        default=None,
        metavar="N",
        help="decode: grow the clip's rig to about N keys (copies of its limbs beside the "
        "originals, as a production rig's extra chains), at most a stream's 255",
    )
    p.add_argument(
        "--cpu",
        action="store_true",
        help="decode: instead of the worst frame, the receiver's CPU seconds per second of "
        "stream (default preset, 30 %% loss, burst 5) for a 31-joint and a 100-joint CMU clip "
        "at 30/60/120 fps and a rig grown to 250 keys; needs the shared clips (--data)",
    )
    p.add_argument(
        "--data",
        metavar="DIR",
        default=None,
        help="decode --cpu: the shared CMU clips' folder (default $MOCAP_DATA or "
        "../shared/data/cmu)",
    )
    p.add_argument(
        "--blocks",
        type=int,
        default=None,
        help="blocks per case (ldpc: 2000) or per table cell (ldpc-table: 10000)",
    )
    p.set_defaults(func=run)


def _progress(msg: str) -> None:
    print(f"\r\033[K{msg}", end="", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from sim import bench_ldpc

    if args.blocks is not None and args.blocks < 100:
        from codec.errors import ConfigError

        raise ConfigError(f"--blocks must be at least 100, got {args.blocks}")
    t0 = time.perf_counter()
    if args.what == "sim":
        sim_res = _sim_throughput()
        if args.json:
            print(json.dumps(sim_res))
            return 0
        print(
            f"{'preset':12} {'frames':>7} {'cpu s':>7} {'frames/s/core':>14} "
            f"{'wall s':>7} {'frames/wall s':>14}   (load {sim_res['load_1min']:.1f})"
        )
        for c in sim_res["cases"]:
            print(
                f"{c['preset']:12} {c['frames']:>7} {c['seconds']:>7.2f} "
                f"{c['frames_per_s']:>14.0f} {c['wall_seconds']:>7.2f} "
                f"{c['frames_per_wall_s']:>14.0f}"
            )
        return 0
    if args.what == "decode" and args.cpu:
        return _cpu_table(args)
    if args.what == "decode":
        from .bench_decode import run_decode_bench

        res = run_decode_bench(args.clip, args.fps, args.preset, args.performers, keys=args.keys)
        if args.json:
            print(json.dumps(res))
            return 0
        print(res["clip"])
        print(
            f"{'preset':16} {'keys':>4} {'fps':>5} {'perf':>4} {'frames':>6} {'p50 ms':>7} "
            f"{'p99 ms':>7} {'max ms':>7} {'cpu p99':>7} {'deadline':>8} {'recovered':>9}  "
            "p50/p99 ms of the costliest stages"
        )
        dcases: list[dict[str, Any]] = res["cases"]  # type: ignore[assignment]
        for c in dcases:
            top = sorted(c["stages"].items(), key=lambda kv: -kv[1]["ms_p99"])[:3]
            stages = ", ".join(f"{k} {v['ms_p50']:.2f}/{v['ms_p99']:.2f}" for k, v in top)
            print(
                f"{c['preset']:16} {c['keys_per_frame']:>4} {c['fps']:>5g} {c['performers']:>4} "
                f"{c['frames_timed']:>6} {c['frame_ms_p50']:>7.3f} {c['frame_ms_p99']:>7.3f} "
                f"{c['frame_ms_max']:>7.3f} {c['frame_cpu_ms_p99']:>7.3f} {c['deadline_ms']:>8.2f} "
                f"{c['recovered_share']:>9.1%}  {stages}"
            )
        return 0
    if args.what == "transports":
        from .bench_transports import run_transport_bench

        res = run_transport_bench(n=args.blocks or 5000)
        if args.json:
            print(json.dumps(res))
            return 0
        print(f"{'transport':14} {'packets/s':>10} {'us/packet':>10} {'received':>9}")
        rows: list[dict[str, Any]] = res["transports"]  # type: ignore[assignment]
        for t in rows:
            print(
                f"{t['name']:14} {t['packets_per_s']:>10.0f} {t['us_per_packet']:>10.1f} "
                f"{t['received']:>5}/{t['packets']}"
            )
        return 0
    if args.what == "ldpc":
        out = bench_ldpc.run_ldpc_bench(n_blocks=args.blocks or 2000)
        out["elapsed_s"] = time.perf_counter() - t0
        if args.json:
            print(json.dumps(out))
            return 0
        hdr = (
            "case",
            "k",
            "m",
            "us/block",
            "1-block us",
            "frame p50",
            "frame p99",
            "worst ms",
            "exact",
            "ldpc pkg us",
            "pkg exact",
            "ratio",
            "ns/edge/it",
            "floor ns",
        )
        print(
            "{:16} {:>3} {:>3} {:>9} {:>10} {:>9} {:>9} {:>8} {:>6} {:>11} {:>9} {:>6} "
            "{:>10} {:>8}".format(*hdr)
        )
        cases: list[dict[str, Any]] = out["cases"]  # type: ignore[assignment]
        for c in cases:
            pkg = c["ldpc_pkg_us_per_block_p50"]
            pe = c["ldpc_pkg_exact_share"]
            print(
                f"{c['name']:16} {c['k']:>3} {c['m']:>3} {c['us_per_block_p50']:>9.1f} "
                f"{c['us_single_block_p50']:>10.1f} {c['frame_ms_p50']:>9.3f} "
                f"{c['frame_ms_p99']:>9.3f} {c['frame_ms_worst']:>8.3f} {c['exact_share']:>6.3f} "
                f"{_opt(pkg, '.1f'):>11} {_opt(pe, '.3f'):>9} "
                f"{_opt(c['speedup_vs_ldpc_pkg'], '.1f'):>6} "
                f"{c['bp_ns_per_edge_iter']:>10.2f} {c['floor_ns_per_edge_iter']:>8.2f}"
            )
        return 0
    rows = bench_ldpc.trade_off_table(n_blocks=args.blocks or 10_000, progress=_progress)
    print(file=sys.stderr)
    if args.json:
        print(json.dumps({"rows": rows, "elapsed_s": time.perf_counter() - t0}))
        return 0
    print(
        "| k | m | check bits | sigma (steps) | exact, BP | wrong+undetected, BP | "
        "exact, BP+OSD | wrong+undetected, BP+OSD |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['k']} | {r['m']} | {r['check_bits']} | {r['sigma_steps']:g} | "
            f"{r['bp_exact']:.4f} | {r['bp_undetected']:.4f} | {r['bp+osd_exact']:.4f} | "
            f"{r['bp+osd_undetected']:.4f} |"
        )
    return 0


def _cpu_table(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from .bench_decode import run_cpu_bench

    data = Path(args.data or os.environ.get("MOCAP_DATA") or Path("..") / "shared/data/cmu")
    if not data.is_dir():
        from codec.errors import ConfigError

        raise ConfigError(f"--cpu needs the shared CMU clips: no folder {data} (give --data DIR)")
    res = run_cpu_bench(str(data), args.preset[0] if args.preset else "default")
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"receiver CPU per second of stream, preset {res['preset']}, loss {res['loss']}")
    print(f"{'joints':>6} {'keys':>4} {'fps':>5} {'cpu s / stream s':>16} {'us/frame':>9}  clip")
    rows: list[dict[str, Any]] = res["rows"]  # type: ignore[assignment]
    for r in rows:
        print(
            f"{r['joints']:>6} {r['keys_per_frame']:>4} {r['fps']:>5g} "
            f"{r['cpu_s_per_stream_s']:>16.4f} {r['us_per_frame']:>9.1f}  {r['clip']}"
        )
    return 0


def _opt(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def _sim_throughput(seconds: float = 40.0, repeats: int = 3) -> dict[str, Any]:
    """Simulated stream frames per second on one core (one process, 74 % / 35 loss): frames
    over the process's CPU seconds (a busy machine's other processes do not count against
    it), and over wall seconds; the median of ``repeats`` runs."""
    import os

    from codec.skeleton import resample
    from codec.stream import preset
    from sim.channel import parse_loss
    from sim.experiment import simulate_stream
    from sim.synth import builtin_motion

    motion = resample(builtin_motion("flip", seconds=seconds), 30)
    cases = []
    load = os.getloadavg()[0]
    for name in ("simple", "paper", "duplicate", "default"):
        cfg = preset(name, motion.skeleton)
        simulate_stream(motion.slice(0, 60), cfg, parse_loss("ge:0.74,35", 1))  # warm-up
        cpu, wall = [], []
        for _ in range(repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            run = simulate_stream(motion, cfg, parse_loss("ge:0.74,35", 1))
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - t0)
        n = len(run.frame_index)
        cpu_s, wall_s = sorted(cpu)[repeats // 2], sorted(wall)[repeats // 2]
        cases.append(
            {
                "preset": name,
                "frames": n,
                "seconds": cpu_s,
                "frames_per_s": n / cpu_s,
                "wall_seconds": wall_s,
                "frames_per_wall_s": n / wall_s,
            }
        )
    return {"cases": cases, "load_1min": load}
