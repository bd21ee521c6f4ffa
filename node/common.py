"""Pieces the node commands share: argument groups, presets on a motion, the link budget."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

from codec.errors import ConfigError
from codec.skeleton import Motion
from codec.stream import PRESETS, StreamConfig, preset
from codec.stream.config import FIXED16
from codec.wire import PACKET_OVERHEAD, ConfigSegment
from transports import Transport

from .sources import load_motion


def add_motion_args(p: argparse.ArgumentParser, required: bool = True) -> None:
    if required:
        p.add_argument(
            "path",
            metavar="PATH",
            help="motion: .bvh, .amc (with its .asf), or builtin:walk|jump|flip",
        )
    p.add_argument("--skeleton", metavar="ASF", help="ASF skeleton for an AMC file")
    p.add_argument("--fps", type=float, default=30.0, help="stream frame rate (default 30)")


def positive(kind: type = float) -> Callable[[str], float]:
    def check(v: str) -> float:
        try:
            x = kind(v)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from err
        if x <= 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {v}")
        return float(x) if kind is float else x

    return check


def between(lo: float, hi: float) -> Callable[[str], float]:
    """A finite number in ``[lo, hi]``."""

    def check(v: str) -> float:
        try:
            x = float(v)
        except ValueError as err:
            raise argparse.ArgumentTypeError(f"expected a number, got {v!r}") from err
        if not lo <= x <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo:g}, {hi:g}], got {v}")
        return x

    return check


def probability(v: str) -> float:
    try:
        x = float(v)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a probability, got {v!r}") from err
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {v}")
    return x


def load_stream_motion(args: argparse.Namespace) -> Motion:
    if not args.fps > 0:
        raise ConfigError(f"--fps must be positive, got {args.fps}")
    return load_motion(args.path, args.skeleton, args.fps)


def config_for(name: str, motion: Motion, max_packet_size: int | None = None) -> StreamConfig:
    """A preset on the motion's skeleton, fitted to the transport's packet size."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    kw: dict[str, object] = {"fps": motion.fps}
    if max_packet_size is not None:
        kw["max_packet_size"] = min(max_packet_size, 1200)
    return preset(name, motion.skeleton, **kw)


def link_budget(config: StreamConfig, transport: Transport, carousel_s: float) -> list[str]:
    """Lines describing the rate a config needs against what the link carries."""
    segments = ConfigSegment.split(config.to_bytes(), config.config_hash, config.max_packet_size)
    cfg_bytes = sum(PACKET_OVERHEAD + len(seg.pack()) for seg in segments)
    need = config.bytes_per_frame * config.fps + cfg_bytes / max(carousel_s, 0.1)
    lines = [
        f"stream: {config.bytes_per_frame} B/frame x {config.fps:g} fps = "
        f"{need / 1000:.1f} kB/s with the config carousel; latency {config.latency_s:.2f} s"
    ]
    hint = transport.rate_hint
    if hint is not None:
        lines.append(f"link carries about {hint / 1000:.1f} kB/s")
        if need > hint:
            fits = []
            for name in PRESETS:
                try:
                    c = preset(
                        name,
                        config.skeleton,
                        fps=config.fps,
                        max_packet_size=config.max_packet_size,
                    )
                except ConfigError:
                    continue
                if c.bytes_per_frame * c.fps < hint * 0.9:
                    fits.append(f"{name} ({c.bytes_per_frame * c.fps / 1000:.1f} kB/s)")
            low = preset(
                "simple",
                config.skeleton,
                fps=config.fps,
                quantizer=FIXED16,
                max_packet_size=config.max_packet_size,
            )
            max_fps = hint * 0.9 / max(low.bytes_per_frame, 1)
            lines.append(
                "WARNING: the config needs more than the link carries; "
                + (
                    f"presets that fit: {', '.join(fits)}"
                    if fits
                    else "no preset fits at this "
                    f"frame rate (at most about {max_fps:.0f} fps of the smallest keys)"
                )
            )
    return lines


def add_ready_file_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--ready-file",
        metavar="FILE",
        help="write FILE (JSON: pid, link) once the link is open and packets are taken, so "
        "scripts and tests can wait for it instead of sleeping",
    )


def write_ready_file(path: str | None, link: str) -> None:
    """Announce readiness: written to a temporary name and renamed, so a reader that sees
    the file always sees all of it."""
    if not path:
        return
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump({"pid": os.getpid(), "link": link}, f)
    os.replace(tmp, path)


class StatusLine:
    """A one-line live status on stderr, rewritten at most every ``period`` seconds."""

    def __init__(self, period: float = 0.5, enabled: bool | None = None) -> None:
        self.period = period
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._last = 0.0

    def due(self) -> bool:
        """Whether :meth:`show` would draw now (so callers skip building the text)."""
        return self.enabled and time.monotonic() - self._last >= self.period

    def show(self, text: str, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < self.period):
            return
        self._last = now
        print(f"\r\033[K{text}", end="", file=sys.stderr, flush=True)

    def done(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP end a node's loop the same way, so every exit path writes
    what it has: the handlers only set ``by`` (the signal's name), which the loop checks at
    least once a tick; the previous handlers come back on exit."""

    SIGNALS = tuple(
        getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n)
    )

    def __init__(self) -> None:
        self.by: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        for s in self.SIGNALS:
            self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        self.by = signal.Signals(signum).name

    def __exit__(self, *exc: object) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
