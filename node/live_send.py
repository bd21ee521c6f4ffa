"""``mocap-node send vmc://HOST:PORT`` and ``send -``: a live source driving a :class:`Sender`.

The loop ticks at the stream's rate; each tick takes what the source has for it (its newest
VMC frame, or the next line of standard input) and pushes it; when nothing new came, the last
frame is pushed again (held). A source silent for ``--source-timeout`` seconds, the end of
standard input, ``--duration``, Ctrl-C or SIGTERM end the session cleanly: the rest of the
interleaving block goes out paced, and the closing line says how many frames came from the
source and how many were held.
"""

from __future__ import annotations

import argparse
import queue
import sys
import time
from typing import Protocol

from codec.auth import load_key
from codec.skeleton import Skeleton

from .common import StatusLine, StopSignals, link_budget, write_ready_file
from .sender import Sender, live_preset, print_summary, show_status
from .vmc_source import LiveFrame

# how often the wait for the first frame wakes up to check --duration and signals
WAIT_TURN_S = 0.1


class LiveSource(Protocol):
    """What the live loop needs of a source (:class:`~node.vmc_source.VmcSource`,
    :class:`~node.jsonl_source.JsonlSource`)."""

    url: str
    fps: float | None  # the source's own rate, if it declares one (JSON lines do)

    @property
    def skeleton(self) -> Skeleton | None: ...
    @property
    def ended(self) -> bool: ...
    def start_time(self, period: float) -> float: ...
    def poll(self, until: float) -> None: ...
    def frame_at(self, tick: float) -> tuple[LiveFrame | None, bool]: ...
    def counts(self) -> dict[str, int]: ...
    def close(self) -> None: ...


def open_source(spec: str, lag_s: float = 0.0) -> LiveSource:
    if spec == "-":
        from .jsonl_source import JsonlSource, stdin_raw

        return JsonlSource(stdin_raw())
    from .vmc_source import VmcSource

    return VmcSource(spec, lag_s)


def run_live(args: argparse.Namespace) -> int:
    key = load_key(args.key) if args.key else None
    if args.path != "-":
        from .vmc_source import parse_vmc_url

        parse_vmc_url(args.path)  # a bad URL is an error now, not after the warm-up
    Sender.warm_up()
    lag_ms = args.source_lag_ms if args.source_lag_ms is not None else 1000.0 / args.fps
    src = open_source(args.path, lag_ms / 1000.0)
    try:
        return _run(args, src, key)
    finally:
        src.close()


def _reports(src: LiveSource) -> None:
    """Bad input lines the source reported, one line each on stderr."""
    reports = getattr(src, "reports", None)
    while reports is not None:
        try:
            print(f"mocap-node send: {reports.get_nowait()}", file=sys.stderr)
        except queue.Empty:
            return


def _run(args: argparse.Namespace, src: LiveSource, key: bytes | None) -> int:
    start = time.monotonic()
    print(f"waiting for frames from {src.url}", file=sys.stderr)
    write_ready_file(args.ready_file, src.url)  # listening: what is sent from now on counts
    ended_by = None
    with StopSignals() as stop:
        while src.skeleton is None and stop.by is None and not src.ended:
            if args.duration is not None and time.monotonic() - start >= args.duration:
                print(
                    f"mocap-node send: no frames from {src.url} within --duration", file=sys.stderr
                )
                return 1
            src.poll(time.monotonic() + WAIT_TURN_S)
            _reports(src)
        if src.skeleton is None:
            print(f"interrupted before any frame ({stop.by})", file=sys.stderr)
            return 0
        sk = src.skeleton
        fps = src.fps or args.fps
        with Sender(
            sk,
            fps=fps,
            preset=args.preset or live_preset(),
            link=args.link,
            key=key,
            carousel_s=args.carousel,
            performer=args.performer,
        ) as tx:
            assert tx.link is not None
            for line in link_budget(tx.config, tx.link, tx.carousel_s):
                print(line, file=sys.stderr)
            print(
                f"session {tx.session_id:08x}, preset {tx.config.name}, live from {src.url}: "
                f"{sk.n_joints} joints ({', '.join(sk.names[:4])}, ...) at {fps:g} fps",
                file=sys.stderr,
            )
            status = StatusLine(enabled=not args.quiet and None)
            period = 1.0 / fps
            t0 = src.start_time(period)
            fresh = held = 0
            last_new = time.monotonic()
            while ended_by is None:
                tick = t0 + tx.frames * period
                src.poll(tick)
                _reports(src)
                frame, new = src.frame_at(tick)
                now = time.monotonic()
                if new:
                    last_new = now
                if stop.by is not None:
                    ended_by = stop.by
                elif args.duration is not None and now - start >= args.duration:
                    ended_by = "duration"
                elif src.ended:
                    ended_by = "end of input"
                elif now - last_new >= args.source_timeout:
                    ended_by = f"source silent for {args.source_timeout:g} s"
                if ended_by is not None or frame is None:
                    continue
                tx.push_positions(frame.positions, frame.root_rotation)
                fresh += new
                held += not new
                show_status(status, tx, start, f"  held {held}")
            status.done()
            if not stop.by:
                tx.finish(pace=not args.fast)
            counts = ", ".join(f"{k} {v}" for k, v in sorted(src.counts().items()))
            print_summary(tx, start, f"; {fresh} from the source, {held} held; ended by {ended_by}")
            print(f"source {src.url}: {counts}", file=sys.stderr)
    return 0
