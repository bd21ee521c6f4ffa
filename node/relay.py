"""``mocap-node relay``: forwards packets between two transports through a lossy link model."""

from __future__ import annotations

import argparse
import heapq
import sys
import time

from sim.channel import ChannelSpecError, Impairments, LinkModel, parse_loss
from transports import UrlError, open_transport
from transports.errors import TransportError

from .common import add_ready_file_arg, positive, probability, write_ready_file


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "relay",
        help="forward packets through a loss model (no root, no netem)",
        description="Forward every packet from --listen to --forward, losing, "
        "delaying, reordering, duplicating and corrupting them as the options "
        "say, so two real processes can be tested over a realistic link.",
    )
    p.add_argument("--listen", required=True, metavar="URL", help="where packets arrive")
    p.add_argument("--forward", required=True, metavar="URL", help="where they go on")
    p.add_argument(
        "--loss",
        default="none",
        metavar="SPEC",
        help="ge:LOSS,BURST (burst in packets) | ge-ms:LOSS,BURST_MS (burst in milliseconds "
        "of the packets' arrival times at the relay) | ge:P,R,1-H,1-K | bernoulli:P | "
        "trace:FILE | none",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the loss and impairments")
    p.add_argument("--delay-ms", type=float, default=0.0, help="fixed delay")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="uniform extra delay")
    p.add_argument("--reorder", type=probability, default=0.0, help="share held back")
    p.add_argument("--duplicate", type=probability, default=0.0, help="share sent twice")
    p.add_argument("--corrupt", type=probability, default=0.0, help="share with a byte changed")
    p.add_argument(
        "--tap",
        metavar="URL",
        help="also send a copy of every packet forwarded (after the link model) to URL, "
        "e.g. to watch or record what the far end got",
    )
    p.add_argument("--duration", type=positive(), metavar="S", help="stop after S seconds")
    add_ready_file_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        link = LinkModel(
            parse_loss(args.loss, args.seed),
            Impairments(
                args.delay_ms, args.jitter_ms, args.reorder, 20.0, args.duplicate, args.corrupt
            ),
            args.seed,
        )
    except ChannelSpecError as e:
        raise UrlError(str(e)) from None
    src = open_transport(args.listen, "recv")
    dst = open_transport(args.forward, "send")
    tap = open_transport(args.tap, "send") if args.tap else None
    # both ends are open: packets arriving from now on are queued by the listening link
    write_ready_file(args.ready_file, args.listen)
    queue: list[tuple[float, int, bytes]] = []
    n = 0
    tap_failed = 0
    start = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - start < args.duration:
            wait = 0.05 if not queue else max(0.0, min(0.05, queue[0][0] - time.monotonic()))
            pkt = src.recv(wait)
            now = time.monotonic()
            if pkt is not None:
                for t, data in link.apply(pkt, now):
                    n += 1
                    heapq.heappush(queue, (t, n, data))
            while queue and queue[0][0] <= time.monotonic():
                data = heapq.heappop(queue)[2]
                if len(data) <= dst.max_packet_size:
                    dst.send(data)
                if tap is not None and len(data) <= tap.max_packet_size:
                    try:
                        tap.send(data)
                    except TransportError:
                        tap_failed += 1  # nobody listening: the tap never stops the relay
    except KeyboardInterrupt:
        pass
    finally:
        src.close()
        dst.close()
        if tap is not None:
            tap.close()
    print(
        f"relay: {src.stats.packets_received} in, {link.dropped} dropped, "
        f"{dst.stats.packets_sent} out"
        + (f", {tap.stats.packets_sent} tapped" if tap is not None else "")
        + (f" ({tap_failed} tap sends failed)" if tap_failed else ""),
        file=sys.stderr,
    )
    return 0
