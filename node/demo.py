"""``mocap-node demo``: sender -> lossy link -> receiver in one process, every strategy.

The sender's encoder, a real ``virtual://`` transport pair with the simulator's
Gilbert-Elliott loss, and the render node's receiver (config carousel, late join, per-frame
deadlines) run on a virtual clock, so minutes of stream take seconds.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from codec.skeleton import Motion, positions
from codec.stream import OutputFrame, ReceiverStats, StreamEncoder, StreamReceiver
from sim.metrics import position_metrics
from transports import open_transport

from .common import config_for, positive
from .sources import load_motion

STRATEGIES = ("simple", "interleaved", "paper", "duplicate", "default")
CONDITIONS = ((0.74, 35.0), (0.30, 5.0))
LIVE_LOSS = "ge:0.3,5"  # demo --view: the demo's second condition
_ids = itertools.count()


def stream_once(
    motion: Motion, preset_name: str, loss: float, burst: float, seed: int, carousel_s: float = 0.5
) -> tuple[np.ndarray, np.ndarray, ReceiverStats]:
    """Stream ``motion`` through a lossy virtual link; returns (frame indices, positions,
    receiver statistics)."""
    cfg = config_for(preset_name, motion)
    name = f"demo-{next(_ids)}"
    spec = f"ge:{loss},{burst}" if loss > 0 else "none"
    tx = open_transport(f"virtual://{name}?loss={spec}&seed={seed}", "send")
    rx_link = open_transport(f"virtual://{name}", "recv")
    enc = StreamEncoder(cfg, session_id=seed)
    rx = StreamReceiver(margin_s=0.0)
    frames: list[OutputFrame] = []
    keys = cfg.layout.keys_from_motion(motion)
    every = max(1, round(carousel_s * cfg.fps))
    try:

        def step(packets: list[bytes], now: float) -> None:
            for p in packets:
                tx.send(p)
            while (got := rx_link.recv(0)) is not None:
                rx.handle(got, now)
            frames.extend(rx.poll(now))

        for t in range(motion.n_frames):
            now = t / cfg.fps
            pk = enc.config_packets() if t % every == 0 else []
            step(pk + enc.push(keys[t]), now)
        for i, tick in enumerate(enc.flush_ticks()):
            step(tick, (motion.n_frames + i) / cfg.fps)
        frames.extend(rx.finish(motion.n_frames))
    finally:
        tx.close()
        rx_link.close()
    idx = np.array([f.index for f in frames], dtype=np.int64)
    pos = np.array([f.positions for f in frames]).reshape(len(frames), -1, 3)
    return idx, pos, rx.stats()


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job: every strategy over a lossy link, a table and a Figure-2-like picture",
        description="Stream built-in motions (or --clip) from a sender through a "
        "lossy link to a receiver inside one process, for every strategy, at the "
        "paper's 74 % loss / burst 35 and at 30 % / burst 5. Prints a table and "
        "writes a pose strip like the paper's Figure 2.",
    )
    p.add_argument(
        "--clip",
        action="append",
        metavar="PATH",
        help="motion to use instead of builtin:flip, builtin:walk, builtin:jump",
    )
    p.add_argument("--skeleton", metavar="ASF", help="ASF skeleton for AMC clips")
    p.add_argument("--seeds", type=int, default=3, help="loss patterns per setting (default 3)")
    p.add_argument("--out", default="demo-out", metavar="DIR", help="where the figure goes")
    p.add_argument(
        "--view",
        metavar="[HOST:]PORT",
        help="instead of the table: stream the motions live (wall clock, the interactive "
        f"preset, {LIVE_LOSS} loss, each motion a performer) and show them in the browser "
        "at the URL it prints (needs pip install 'mocap-node[view]'); Ctrl-C stops",
    )
    p.add_argument(
        "--duration", type=positive(), metavar="S", help="with --view: stop after S seconds"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    clips = args.clip or ["builtin:flip", "builtin:walk", "builtin:jump"]
    if args.view:
        return run_live(args, clips)
    if args.seeds < 1:
        from codec.errors import ConfigError

        raise ConfigError(f"--seeds must be at least 1, got {args.seeds}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    motions = {c: load_motion(c, args.skeleton, 30.0) for c in clips}
    print(
        f"{'clip':16} {'loss/burst':>10} {'strategy':12} {'MPJPE mm':>9} {'p95':>7} "
        f"{'frames':>7} {'recovered':>9} {'B/frame':>7} {'delay s':>7}"
    )
    strip: dict[str, np.ndarray] = {}
    total = len(clips) * len(CONDITIONS) * len(STRATEGIES) * args.seeds
    done = 0
    for clip, motion in motions.items():
        ref = positions(motion)
        for loss, burst in CONDITIONS:
            for strat in STRATEGIES:
                mp, p95, nf, rec = [], [], [], []
                for seed in range(1, args.seeds + 1):
                    idx, pos, st = stream_once(motion, strat, loss, burst, seed)
                    done += 1
                    if sys.stderr.isatty():
                        print(f"\r\033[K[{done}/{total}]", end="", file=sys.stderr, flush=True)
                    if len(idx) == 0:
                        continue
                    m, p, _, _ = position_metrics(pos, ref[idx])
                    mp.append(m)
                    p95.append(p)
                    nf.append(len(idx))
                    rec.append(st.keys_recovered_share)
                    if seed == 1 and clip == clips[0] and (loss, burst) == CONDITIONS[0]:
                        full = np.full_like(ref, np.nan)  # frames never delivered stay empty
                        full[idx] = pos
                        strip[strat] = full
                cfg = config_for(strat, motion)
                label = clip if clip.startswith("builtin:") else Path(clip).name
                clear = "\r\033[K" if sys.stderr.isatty() else ""
                print(
                    f"{clear}{label[:16]:16} {f'{loss:.0%}/{burst:g}':>10} {strat:12} "
                    f"{np.mean(mp) if mp else float('nan'):>9.1f} "
                    f"{np.mean(p95) if p95 else float('nan'):>7.1f} "
                    f"{int(np.mean(nf)) if nf else 0:>7} {np.mean(rec) if rec else 0:>9.1%} "
                    f"{cfg.bytes_per_frame:>7} {cfg.latency_s:>7.2f}"
                )
    first = motions[clips[0]]
    fig = out / "poses.png"
    try:
        from sim.plots import most_dynamic_frames, pose_strip

        ref = positions(first)
        pose_strip(
            first.skeleton,
            ref,
            strip,
            most_dynamic_frames(ref),
            fig,
            f"{clips[0]} at 74 % loss, mean burst 35 (seed 1)",
        )
        print(f"figure: {fig}", file=sys.stderr)
    except Exception as e:
        print(f"no figure: {e}", file=sys.stderr)
    print(f"demo took {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def run_live(args: argparse.Namespace, clips: list[str]) -> int:
    """``demo --view``: every motion streamed on the wall clock, each by its own sender
    through its own lossy ``virtual://`` link, into one receive session shown in the view:
    the render node's path, live, for a user to watch."""
    from codec.stream.receiver import SESSION_IDLE_S

    from .view import open_view

    view = open_view(args.view)
    motions = {c: load_motion(c, args.skeleton, 30.0) for c in clips}
    builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="decoder-build")
    rx = StreamReceiver(margin_s=0.05, session_timeout_s=5 * SESSION_IDLE_S, builder=builder)
    streams = []
    for i, (clip, m) in enumerate(motions.items()):
        label = clip.removeprefix("builtin:") if clip.startswith("builtin:") else Path(clip).stem
        cfg = config_for("interactive", m).replace(performer=label[:64])
        name = f"demo-live-{next(_ids)}"
        tx = open_transport(f"virtual://{name}?loss={LIVE_LOSS}&seed={i + 1}", "send")
        link = open_transport(f"virtual://{name}", "recv")
        streams.append((StreamEncoder(cfg), cfg.layout.keys_from_motion(m), tx, link))
    print(
        f"view: {view.url}  ({len(streams)} performers, interactive preset, {LIVE_LOSS} loss; "
        "Ctrl-C stops)",
        file=sys.stderr,
        flush=True,
    )
    StreamReceiver.warm_up(motions[clips[0]].skeleton)
    period = 1.0 / 30.0
    start = time.monotonic()
    t = 0
    try:
        while args.duration is None or time.monotonic() - start < args.duration:
            now = time.monotonic()
            if now >= start + t * period:  # the senders' next frame
                for enc, keys, tx, _ in streams:
                    packets = enc.config_packets() if t % 15 == 0 else []
                    for p in packets + enc.push(keys[t % len(keys)]):
                        tx.send(p)
                t += 1
            for *_, link in streams:
                while (got := link.recv(0)) is not None:
                    rx.handle(got, now)
            view.publish(rx.poll(time.monotonic()), rx)
            due = min(start + t * period, rx.next_deadline() or float("inf"))
            time.sleep(max(0.0, due - time.monotonic()))
    except KeyboardInterrupt:
        pass
    finally:
        for _, _, tx, link in streams:
            tx.close()
            link.close()
        view.close()
        builder.shutdown(wait=False, cancel_futures=True)
    st = rx.stats()
    print(
        f"played {st.frames} frames of {len(streams)} performers; keys lost "
        f"{100 * (1 - st.keys_received_share):.1f} %, recovered by LDPC "
        f"{100 * st.keys_recovered_share:.1f} %; deadline misses {st.deadline_misses}",
        file=sys.stderr,
    )
    return 0
