"""``mocap-node recv``: the render-side node: the I/O loop around codec's receive session,
the status line and the file outputs."""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from codec.auth import Verifier, load_key
from codec.stream import ReceiverStats, StreamReceiver
from codec.stream.decoder import MAX_MARGIN_S
from sim.synth import builtin_skeleton
from transports import Transport, open_transport
from transports.errors import TransportError

from .common import (
    StatusLine,
    StopSignals,
    add_ready_file_arg,
    between,
    positive,
    write_ready_file,
)
from .sinks import FileRecorder, check_writable
from .view import open_view
from .vmc_sink import add_vmc_args, open_vmc_sink

# Longest the loop blocks on the link when no frame is due: the status line and the
# --duration check run at least this often.
IDLE_WAIT_S = 0.05
# Reading what is already queued may make a due frame this share of the deadline budget
# later (a frame counts as a miss only past the whole budget); it bounds the work per turn.
CATCH_UP_SHARE = 0.5
# A sender silent this long has stopped (recv --session-timeout): longer than a Wi-Fi fade
# or a radio's dropout at 74 % loss with bursts of 35 packets (a 5 s burst: 1.4 % of bursts).
SESSION_TIMEOUT_S = 5.0


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recv",
        help="receive, decode and record a stream (the render-side node)",
        description="Receive a stream: wait for its config (late join works), "
        "decode each frame at its playout deadline, and write BVH and/or joint "
        "positions. Several senders on one link (performers: send --performer) are "
        "decoded at once, each in a take of its own; a sender restart starts a new "
        "take. Ctrl-C writes what it has and exits 0.",
    )
    p.add_argument("--link", required=True, metavar="URL", help="where to listen (see send --help)")
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT.bvh|FOLDER/",
        help="write the decoded motion as BVH: OUT.bvh, OUT-take2.bvh, ... by take; or, "
        "with a folder (a trailing /), FOLDER/<performer>-take<N>.bvh per performer and take",
    )
    p.add_argument("--positions", metavar="OUT.npz", help="write joint positions (as convert does)")
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--frames", type=positive(int), metavar="N", help="stop after N frames")
    stop.add_argument("--duration", type=positive(), metavar="S", help="stop after S seconds")
    p.add_argument("--stats-json", metavar="FILE", help="write the receiver's statistics")
    p.add_argument(
        "--deadline-ms",
        type=positive(),
        default=1000 / 30,
        help="per-frame time budget; later frames count as misses (default 33.3)",
    )
    p.add_argument(
        "--margin-ms",
        type=between(0.0, MAX_MARGIN_S * 1000.0),
        default=100.0,
        help="playout margin for network jitter, 0-%g ms (default 100)" % (MAX_MARGIN_S * 1000),
    )
    p.add_argument(
        "--key",
        metavar="FILE",
        help="accept only packets signed with this pre-shared key (HMAC-SHA256)",
    )
    p.add_argument(
        "--session-timeout",
        type=positive(),
        default=SESSION_TIMEOUT_S,
        metavar="S",
        help="a sender that sent no data for S seconds has stopped: its take ends (its file "
        f"is written) and the others play on (default {SESSION_TIMEOUT_S:g}; longer than "
        "the link's longest outage that should not split a take)",
    )
    p.add_argument(
        "--view",
        metavar="[HOST:]PORT",
        help="serve a live 3D view in the browser at http://HOST:PORT/ (default host "
        "127.0.0.1; needs the view extra: pip install 'mocap-node[view]'): every performer's "
        "skeleton at the playout clock, each joint coloured by how it arrived, and the "
        "figures of each take",
    )
    add_vmc_args(p)
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_ready_file_arg(p)
    p.set_defaults(func=run)


def status_text(st: ReceiverStats) -> str:
    loss = 100.0 * (1 - st.keys_received_share) if st.frames else 0.0
    return (
        f"frames {st.frames}  loss {loss:.1f}%"
        f"  ldpc {100 * st.keys_recovered_share:.1f}%"
        f"  decode p50 {st.frame_ms_p50:.2f} p99 {st.frame_ms_p99:.2f} ms"
        f"  misses {st.deadline_misses}  takes {st.sessions}  performers {st.live_sessions}"
        f"  late {st.fragments_late}"
    )


def run(args: argparse.Namespace) -> int:
    key = load_key(args.key) if args.key else None
    # outputs are checked for writability before the link opens
    recorder = FileRecorder(args.output, args.positions, limit=args.frames)
    vmc = open_vmc_sink(args)  # its map file is checked before the link opens
    if args.stats_json:
        check_writable(args.stats_json)
    view = open_view(args.view) if args.view else None
    StreamReceiver.warm_up(builtin_skeleton())
    link = open_transport(args.link, "recv")
    if view is not None:
        print(f"view: {view.url}", file=sys.stderr)
    write_ready_file(args.ready_file, args.link)
    builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="decoder-build")
    rx = StreamReceiver(
        margin_s=args.margin_ms / 1000.0,
        deadline_ms=args.deadline_ms,
        verifier=Verifier(key) if key is not None else None,
        session_timeout_s=args.session_timeout,
        builder=builder,  # a newcomer's decoder is built off the loop: the others stay on time
    )
    status = StatusLine(enabled=False if args.quiet else None)
    start = time.monotonic()
    first_frame_at: float | None = None
    ended_by = "end"
    catch_up_s = CATCH_UP_SHARE * args.deadline_ms / 1000
    with StopSignals() as stop:
        try:
            while not recorder.full and stop.by is None:
                now = time.monotonic()
                if args.duration is not None and now - start >= args.duration:
                    ended_by = "duration"
                    break
                nd = rx.next_deadline()
                wait = IDLE_WAIT_S if nd is None else min(IDLE_WAIT_S, max(0.0, nd - now))
                _read_until(link, rx, now + wait, catch_up_s)
                frames = rx.poll(time.monotonic())
                if vmc is not None and frames:
                    vmc.add(frames, rx.take_of)  # never blocks: see node.vmc_sink
                if frames:
                    recorder.add(frames, rx.take_of)
                    if first_frame_at is None:
                        first_frame_at = time.monotonic()
                for take in rx.pop_ended():
                    recorder.end_take(take)
                if view is not None:
                    view.publish(frames, rx)  # never blocks: the view drops what it is behind
                if status.due():
                    status.show(status_text(rx.stats()))
        except TransportError as e:
            # the link died and could not be reopened: the take ends here, cleanly
            ended_by = f"link failed: {e}"
            print(f"mocap-node recv: {ended_by}", file=sys.stderr)
        finally:
            link.close()
            status.done()
            if view is not None:
                view.close()
            builder.shutdown(wait=False, cancel_futures=True)
            try:
                written = recorder.close()
            except (OSError, ValueError) as e:  # a full disk, say: the stats still go out
                written, ended_by = [], f"outputs not written: {e}"
                print(f"mocap-node recv: {ended_by}", file=sys.stderr)
    if stop.by is not None:
        ended_by = stop.by
    st = rx.stats()
    out = st.to_dict()
    # what the recording holds (--frames may stop it before the session's last frame)
    out["frames"] = recorder.n_frames
    out["malformed_reasons"] = dict(link.stats.malformed)
    if vmc is not None:
        out["vmc"] = vmc.close()  # bundles sent, frames dropped, send errors
    out["link"] = link.stats.as_dict()  # packets, bytes, disconnects and reconnects
    out["started_at"] = start  # time.monotonic() values: comparable across processes
    out["first_frame_s"] = None if first_frame_at is None else first_frame_at - start
    out["ended_by"] = ended_by
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(out, indent=2))
    print(
        f"received {out['frames']} frames in {st.sessions} take(s); deadline misses "
        f"{st.deadline_misses}; decode p99 {st.frame_ms_p99:.2f} ms"
        + (f"; wrote {', '.join(written)}" if written else ""),
        file=sys.stderr,
    )
    return 0


def _read_until(link: Transport, rx: StreamReceiver, until: float, catch_up_s: float) -> None:
    """Hand packets to the receive session until ``until`` (the next frame's deadline, or
    the idle wait), then what is already queued for at most ``catch_up_s`` more, and return so
    the frame is played: data that arrived in time is never left unread behind its frame,
    and under a flood the work per turn is bounded (what is not read stays in the socket's
    buffer, and the kernel drops it when that is full) instead of a deadline being missed."""
    pkt = link.recv(max(0.0, until - time.monotonic()))
    stop = max(until, time.monotonic()) + catch_up_s
    while pkt is not None:
        rx.handle(pkt, time.monotonic())
        now = time.monotonic()
        if now >= stop:
            return
        pkt = link.recv(max(0.0, until - now))
