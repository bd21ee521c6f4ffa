"""``mocap-node send``: the capture-side node."""

from __future__ import annotations

import argparse
import sys
import time

from codec.auth import SIGNED_OVERHEAD, Signer, load_key
from codec.errors import ConfigError
from codec.stream import PRESETS, StreamEncoder
from transports import TransportTimeout, open_transport

from .common import (
    StatusLine,
    add_motion_args,
    config_for,
    link_budget,
    load_stream_motion,
    positive,
)


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "send",
        help="stream a motion over a link (the capture-side node)",
        description="Stream a motion to render nodes. Frames are paced on the "
        "wall clock at the stream's rate; the stream config goes out on a "
        "carousel so receivers can join late; every start uses a new random "
        "session id.",
    )
    add_motion_args(p)
    p.add_argument(
        "--link",
        required=True,
        metavar="URL",
        help="udp://HOST:PORT, serial://DEVICE?baud=N, can://IFACE/CHANNEL, virtual://NAME",
    )
    p.add_argument(
        "--preset", default="default", choices=PRESETS, help="stream preset (default: default)"
    )
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help="a custom stream config instead of --preset (see `mocap-node config show`); its "
        "fps sets the stream rate; motion files only",
    )
    p.add_argument("--loop", action="store_true", help="repeat the motion until interrupted")
    p.add_argument("--fast", action="store_true", help="send as fast as the link allows")
    p.add_argument(
        "--carousel",
        type=positive(),
        default=None,
        metavar="S",
        help="seconds between config repeats (default 0.5; 2 on links under 20 kB/s)",
    )
    p.add_argument("--duration", type=positive(), metavar="S", help="stop after S seconds")
    p.add_argument(
        "--key",
        metavar="FILE",
        help="sign every packet with HMAC-SHA256 using this pre-shared key file",
    )
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfile = None
    if args.config:
        from .config_file import load

        cfile = load(args.config)
        args.fps = cfile.fields["fps"]  # the motion is resampled to the config's rate
    motion = load_stream_motion(args)
    signer = Signer(load_key(args.key), clock=time.time) if args.key else None
    link = open_transport(args.link, "send")
    try:
        room = link.max_packet_size - (SIGNED_OVERHEAD if signer else 0)
        config = (
            config_for(args.preset, motion, room) if cfile is None else cfile.build(motion.skeleton)
        )
        if config.max_packet_size > room:
            raise ConfigError(
                f"{args.config}: max_packet_size {config.max_packet_size} exceeds what "
                f"{args.link} carries ({room} bytes)"
            )
        if args.carousel is None:
            slow = link.rate_hint is not None and link.rate_hint < 20_000
            args.carousel = 2.0 if slow else 0.5
        enc = StreamEncoder(config)
        keys = config.layout.keys_from_motion(motion)
        for line in link_budget(config, link, args.carousel):
            print(line, file=sys.stderr)
        print(
            f"session {enc.session_id:08x}, preset {config.name}, {motion.n_frames} frames "
            f"({motion.source})",
            file=sys.stderr,
        )
        status = StatusLine(enabled=not args.quiet and None)
        period = 1.0 / config.fps
        # the carousel counts frames, not seconds, so the packet sequence is reproducible
        # (the simulator replays it exactly: see sim.experiment.simulate_stream)
        every = max(1, round(args.carousel * config.fps))
        start = time.monotonic()
        t = 0
        timeouts = 0
        sent_bytes = 0
        try:
            while True:
                now = time.monotonic()
                if args.duration is not None and now - start >= args.duration:
                    break
                if not args.loop and t >= motion.n_frames:
                    break
                out = enc.config_packets() if t % every == 0 else []
                for pkt in out + enc.push(keys[t % motion.n_frames]):
                    if signer:
                        pkt = signer.sign(pkt)
                    try:
                        link.send(pkt)
                    except TransportTimeout:
                        timeouts += 1  # a stuck line loses the packet, like a radio would
                        continue
                    sent_bytes += len(pkt)
                t += 1
                rate = sent_bytes / max(time.monotonic() - start, 1e-6)
                hint = f" of {link.rate_hint / 1000:.1f}" if link.rate_hint else ""
                status.show(
                    f"frame {t}  {rate / 1000:.1f}{hint} kB/s  packets {link.stats.packets_sent}"
                )
                if not args.fast:
                    delay = start + t * period - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
            # the rest of the last interleaving block, one frame period a tick like the rest
            # (a receiver refuses packets far ahead of its playout clock)
            tick_no = t
            for tick in [*enc.flush_ticks(), enc.config_packets()]:
                for pkt in tick:
                    if signer:
                        pkt = signer.sign(pkt)
                    try:
                        link.send(pkt)
                    except TransportTimeout:
                        timeouts += 1
                tick_no += 1
                if not args.fast:
                    delay = start + tick_no * period - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
        except KeyboardInterrupt:
            pass
        status.done()
        el = time.monotonic() - start
        print(
            f"sent {t} frames, {link.stats.packets_sent} packets, {link.stats.bytes_sent} bytes "
            f"in {el:.1f} s ({link.stats.bytes_sent / max(el, 1e-6) / 1000:.1f} kB/s)"
            + (f"; {timeouts} packets lost to send timeouts" if timeouts else ""),
            file=sys.stderr,
        )
    finally:
        link.close()
    return 0
