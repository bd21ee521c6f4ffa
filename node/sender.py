"""The capture side: :class:`Sender`, the API a capture program embeds, and ``mocap-node send``,
which drives it from a motion file, a built-in motion, a VMC source or standard input.

Embedding (see README "Live: sources and VMC")::

    from node.sender import Sender

    with Sender(skeleton, fps=30, preset="interactive", link="udp://127.0.0.1:9000") as tx:
        for positions in capture():      # (J, 3) global joint positions, metres, Y up
            tx.push_positions(positions)  # once per frame period: the caller is the clock
        tx.finish()                       # the rest of the interleaving block, paced

Without a link, every ``push_*`` returns the packets due at that frame period and
:meth:`Sender.finish_ticks` the ones still owed, one list per period, for a transport of the
caller's own.
"""

from __future__ import annotations

import argparse
import sys
import time
from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from codec.auth import SIGNED_OVERHEAD, Signer, load_key
from codec.errors import ConfigError, InputError
from codec.rotations import matrix_to_euler
from codec.skeleton import Skeleton, ik_plan, inverse_kinematics
from codec.stream import PRESETS, StreamConfig, StreamEncoder, preset
from transports import Transport, TransportTimeout, open_transport

from .common import (
    StatusLine,
    add_motion_args,
    add_ready_file_arg,
    link_budget,
    load_stream_motion,
    positive,
    write_ready_file,
)

FloatArray = NDArray[np.float64]
#: seconds between config repeats unless told (links under 20 kB/s: SLOW_CAROUSEL_S)
CAROUSEL_S, SLOW_CAROUSEL_S = 0.5, 2.0
#: largest packet a stream uses on any link (a UDP datagram that does not fragment)
MAX_STREAM_PACKET = 1200


def non_negative(v: str) -> float:
    try:
        x = float(v)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from err
    if not 0 <= x <= 10_000:
        raise argparse.ArgumentTypeError(f"must be in [0, 10000], got {v}")
    return x


def live_preset() -> str:
    """The preset live sources use unless told: ``live`` where it exists, else ``interactive``."""
    return "live" if "live" in PRESETS else "interactive"


class Sender:
    """One stream from a capture program: frames of joint positions in, packets out.

    Parameters
    ----------
    skeleton : the performer's joint tree (metres, Y up, right-handed); the receiver rebuilds
        local rotations on it by IK
    fps : frames per second; call a ``push_*`` method once per frame period
    preset : a stream preset (``mocap-node send --help`` lists them); ignored with ``config``
    link : a :class:`~transports.Transport` or a URL (``udp://HOST:PORT``, ...) to send on;
        ``None``: nothing is sent, the packets are only returned
    key : a pre-shared key: every packet gets an HMAC-SHA256 tag
    carousel_s : seconds between config repeats (default 0.5; 2 on links under 20 kB/s)
    performer : a name carried in the config, so a receiver of several senders tells them apart
    config : a ready :class:`~codec.stream.StreamConfig` on ``skeleton`` instead of a preset
    session_id : fixed session id (tests); a random one by default

    Raises
    ------
    ConfigError
        for a preset or config that cannot work with the skeleton or the link.
    """

    def __init__(
        self,
        skeleton: Skeleton,
        *,
        fps: float = 30.0,
        preset: str = "interactive",
        link: Transport | str | None = None,
        key: bytes | None = None,
        carousel_s: float | None = None,
        performer: str = "",
        config: StreamConfig | None = None,
        session_id: int | None = None,
    ) -> None:
        self._owns_link = isinstance(link, str)
        self.link: Transport | None = (
            open_transport(link, "send") if isinstance(link, str) else link
        )
        try:
            self.signer = Signer(key, clock=time.time) if key is not None else None
            self.config = config or _config(skeleton, fps, preset, self.link, key, performer)
            if not self.config.skeleton.same_as(skeleton):
                raise ConfigError("the config is not on the sender's skeleton")
        except BaseException:
            self.close()
            raise
        if carousel_s is None:
            hint = self.link.rate_hint if self.link is not None else None
            carousel_s = SLOW_CAROUSEL_S if hint is not None and hint < 20_000 else CAROUSEL_S
        self.carousel_s = carousel_s
        self.encoder = StreamEncoder(self.config, session_id=session_id)
        self._every = max(1, round(carousel_s * self.config.fps))
        self._plan = ik_plan(self.config.skeleton)
        self.frames = 0
        self.packets_sent = 0
        self.bytes_sent = 0
        self.send_timeouts = 0
        self._finished = False

    @property
    def session_id(self) -> int:
        return self.encoder.session_id

    @staticmethod
    def warm_up() -> None:
        """Compile (or load from numba's cache) the kernels a live frame goes through (FK,
        IK, quantiser, syndromes) before the source opens: otherwise the first frame stalls
        the loop for a second while the source's datagrams pile up (and overflow)."""
        from codec.skeleton import forward_kinematics
        from sim.synth import builtin_motion

        motion = builtin_motion("walk").slice(0, 2)
        pos = forward_kinematics(motion)[0]
        for name in (live_preset(), "default"):
            tx = Sender(motion.skeleton, fps=motion.fps, preset=name)
            tx.push_positions(pos[0])
            tx.push_positions(pos[1], np.eye(3))

    # -- frames in ------------------------------------------------------------------------------
    def push_positions(
        self, positions: FloatArray, root_rotation: FloatArray | None = None
    ) -> list[bytes]:
        """Add the next frame: ``(J, 3)`` global joint positions in metres (End Sites too);
        ``root_rotation`` ``(3, 3)``, the root's orientation, where the capture knows it
        (needed only by a skeleton whose root children do not span a plane, else found by
        IK). Returns the packets due now (already sent when the sender has a link).

        Raises
        ------
        InputError
            for a wrong shape or non-finite values (nothing is sent then).
        """
        sk = self.config.skeleton
        pos = np.asarray(positions, dtype=np.float64)
        if pos.shape != (sk.n_joints, 3) or not np.isfinite(pos).all():
            raise InputError(
                f"positions must be finite, of shape ({sk.n_joints}, 3), got {pos.shape}"
            )
        lay = self.config.layout
        if lay.representation == "fk":
            motion = inverse_kinematics(sk, pos[None], self.config.fps, self._plan)
            return self.push_keys(lay.keys_from_motion(motion)[0])
        keys = pos[list(lay.joints)]
        rot = lay.is_rotation()
        if rot.any():
            if root_rotation is None:
                motion = inverse_kinematics(sk, pos[None], self.config.fps, self._plan)
                root_rotation = motion.rotations[0, 0]
            keys[rot] = matrix_to_euler(np.asarray(root_rotation, dtype=np.float64), "ZXY")
        return self.push_keys(keys)

    def push_keys(self, keys: FloatArray) -> list[bytes]:
        """Add the next frame as key values ``(K, 3)`` (``config.layout.keys_from_motion``
        makes them from a motion); returns the packets due now."""
        if self._finished:
            raise ConfigError("the stream is finished: make a new Sender for a new take")
        out = self.encoder.config_packets() if self.frames % self._every == 0 else []
        out = self._out(out + self.encoder.push(keys))
        self.frames += 1
        return out

    # -- the end of the stream ------------------------------------------------------------
    def finish_ticks(self) -> list[list[bytes]]:
        """The packets still owed after the last frame, one list per frame period (the rest
        of the interleaving block, then the config once more); a caller with its own
        transport sends one list per period. Nothing is sent here."""
        self._finished = True
        ticks = [*self.encoder.flush_ticks(), self.encoder.config_packets()]
        return [[self.signer.sign(p) if self.signer else p for p in t] for t in ticks]

    def finish(self, pace: bool = True) -> list[bytes]:
        """Send what :meth:`finish_ticks` returns, one frame period apart unless ``pace`` is
        False (a receiver refuses packets far ahead of its playout clock); returns them.
        Without a link nothing is sent and nothing waits: pace :meth:`finish_ticks` then."""
        out: list[bytes] = []
        period = 1.0 / self.config.fps
        start = time.monotonic()
        for i, tick in enumerate(self.finish_ticks()):
            if self.link is not None:
                for pkt in tick:
                    self._send(pkt)
            out += tick
            delay = start + (i + 1) * period - time.monotonic()
            if pace and self.link is not None and delay > 0:
                time.sleep(delay)
        return out

    def close(self) -> None:
        """Close the link if the sender opened it from a URL."""
        if self._owns_link and self.link is not None:
            self.link.close()
            self.link = None

    def __enter__(self) -> Sender:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- packets out ----------------------------------------------------------------------------
    def _out(self, packets: list[bytes]) -> list[bytes]:
        if self.signer is not None:
            packets = [self.signer.sign(p) for p in packets]
        if self.link is not None:
            for pkt in packets:
                self._send(pkt)
        return packets

    def _send(self, pkt: bytes) -> None:
        assert self.link is not None
        try:
            self.link.send(pkt)
        except TransportTimeout:
            self.send_timeouts += 1  # a stuck line loses the packet, like a radio would
            return
        self.packets_sent += 1
        self.bytes_sent += len(pkt)


def _config(
    skeleton: Skeleton,
    fps: float,
    name: str,
    link: Transport | None,
    key: bytes | None,
    performer: str,
) -> StreamConfig:
    room = MAX_STREAM_PACKET
    if link is not None:
        room = min(room, link.max_packet_size - (SIGNED_OVERHEAD if key is not None else 0))
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    extra = {"performer": performer} if performer else {}
    # a preset that asks for smaller packets than the link carries keeps them (short packets
    # lose less of a frame each); the others fill the link's room
    own = preset(name, skeleton, fps=fps).max_packet_size
    return preset(name, skeleton, fps=fps, max_packet_size=min(room, own), **extra)


# -- mocap-node send ------------------------------------------------------------------------


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "send",
        help="stream a motion or a live capture over a link (the capture-side node)",
        description="Stream a motion to render nodes. Frames are paced on the "
        "wall clock at the stream's rate; the stream config goes out on a "
        "carousel so receivers can join late; every start uses a new random "
        "session id. SOURCE is a motion file, a built-in motion, vmc://HOST:PORT "
        "(listen for a VMC capture app) or - (JSON lines on standard input; see README "
        "'Live: sources and VMC').",
    )
    p.add_argument(
        "path",
        metavar="SOURCE",
        help=".bvh, .amc (with its .asf), builtin:walk|jump|flip, vmc://HOST:PORT, or -",
    )
    add_motion_args(p, required=False)
    p.add_argument(
        "--link",
        required=True,
        metavar="URL",
        help="udp://HOST:PORT, serial://DEVICE?baud=N, can://IFACE/CHANNEL, virtual://NAME",
    )
    p.add_argument(
        "--preset",
        default=None,
        choices=PRESETS,
        help=f"stream preset (default: default for files, {live_preset()} for live sources)",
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
        "--source-timeout",
        type=positive(),
        default=5.0,
        metavar="S",
        help="live sources: a source silent this long ends the session (its last frame is "
        "held until then; default 5)",
    )
    p.add_argument(
        "--source-lag-ms",
        type=non_negative,
        default=None,
        metavar="MS",
        help="VMC: each tick shows the newest frame stamped this long before it, so frames "
        "that arrive late by up to this (plus half a frame) still keep their place; costs as "
        "much latency (default: one frame period)",
    )
    p.add_argument("--performer", default="", metavar="NAME", help="performer name in the config")
    p.add_argument(
        "--key",
        metavar="FILE",
        help="sign every packet with HMAC-SHA256 using this pre-shared key file",
    )
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_ready_file_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.path == "-" or args.path.startswith("vmc://"):
        from .live_send import run_live

        if args.config:
            raise ConfigError("--config works with motion files; live sources take --preset")
        return run_live(args)
    cfile = None
    if args.config:
        from .config_file import load

        cfile = load(args.config)
        args.fps = cfile.fields["fps"]  # the motion is resampled to the config's rate
    motion = load_stream_motion(args)
    key = load_key(args.key) if args.key else None
    performer = {"performer": args.performer} if args.performer else {}
    with Sender(
        motion.skeleton,
        fps=motion.fps,
        preset=args.preset or "default",
        link=args.link,
        key=key,
        carousel_s=args.carousel,
        performer=args.performer,
        config=cfile.build(motion.skeleton, **performer) if cfile else None,
    ) as tx:
        assert tx.link is not None
        room = tx.link.max_packet_size - (SIGNED_OVERHEAD if key is not None else 0)
        if cfile and tx.config.max_packet_size > room:
            raise ConfigError(
                f"{args.config}: max_packet_size {tx.config.max_packet_size} exceeds what "
                f"{args.link} carries ({room} bytes)"
            )
        write_ready_file(args.ready_file, args.link)
        keys = tx.config.layout.keys_from_motion(motion)
        for line in link_budget(tx.config, tx.link, tx.carousel_s):
            print(line, file=sys.stderr)
        print(
            f"session {tx.session_id:08x}, preset {tx.config.name}, {motion.n_frames} frames "
            f"({motion.source})",
            file=sys.stderr,
        )
        status = StatusLine(enabled=not args.quiet and None)
        period = 1.0 / tx.config.fps
        start = time.monotonic()
        try:
            while True:
                now = time.monotonic()
                if args.duration is not None and now - start >= args.duration:
                    break
                if not args.loop and tx.frames >= motion.n_frames:
                    break
                tx.push_keys(keys[tx.frames % motion.n_frames])
                warn_clipped(tx, status)
                show_status(status, tx, start)
                if not args.fast:
                    delay = start + tx.frames * period - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
            tx.finish(pace=not args.fast)
        except KeyboardInterrupt:
            pass
        status.done()
        print_summary(tx, start)
    return 0


def _quantiser_range(tx: Sender) -> str:
    q = tx.config.quantizer
    return f"the quantiser's range ({q.lo:g} .. {q.hi:g} m)"


def _clipped_note(tx: Sender) -> str:
    return (
        f"{tx.encoder.frames_clipped} frames (the first: frame {tx.encoder.first_clipped}) had "
        f"positions outside {_quantiser_range(tx)} and were sent clipped to it "
        "(a config with a wider quantizer range carries them: `mocap-node config show`)"
    )


def warn_clipped(tx: Sender, status: StatusLine) -> None:
    """Say so once, when the first frame is sent clipped."""
    if tx.encoder.frames_clipped == 1 and tx.encoder.first_clipped == tx.frames - 1:
        status.done()
        print(f"warning: frame {tx.frames - 1} has positions outside {_quantiser_range(tx)}: "
              "sent clipped", file=sys.stderr)  # fmt: skip


def show_status(status: StatusLine, tx: Sender, start: float, extra: str = "") -> None:
    if not status.due() or tx.link is None:
        return
    rate = tx.bytes_sent / max(time.monotonic() - start, 1e-6)
    hint = f" of {tx.link.rate_hint / 1000:.1f}" if tx.link.rate_hint else ""
    status.show(
        f"frame {tx.frames}  {rate / 1000:.1f}{hint} kB/s  packets {tx.packets_sent}{extra}"
    )


def print_summary(tx: Sender, start: float, extra: str = "") -> None:
    el = time.monotonic() - start
    print(
        f"sent {tx.frames} frames, {tx.packets_sent} packets, {tx.bytes_sent} bytes "
        f"in {el:.1f} s ({tx.bytes_sent / max(el, 1e-6) / 1000:.1f} kB/s)"
        + (f"; {tx.send_timeouts} packets lost to send timeouts" if tx.send_timeouts else "")
        + (f"; {_clipped_note(tx)}" if tx.encoder.frames_clipped else "")
        + extra,
        file=sys.stderr,
    )
