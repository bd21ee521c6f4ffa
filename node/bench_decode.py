"""``bench decode``: the receive path's time for its worst frame.

Every 6th frame loses all of its own packets while the packets carrying its redundancy
arrive, so that frame needs the whole path: parse, deinterleave, interpolate every key,
LDPC-decode every key, IK. Timed per frame period: the packets that arrive in it plus the
``poll`` that outputs the frame, through the receive session the render node runs. With
``performers`` > 1, that many sessions of the same stream are decoded side by side (one
receive session each, as several render nodes in one process) and a period's time is theirs
together.

Besides the presets, the case ``limits`` is the costliest config a peer may send (the most
keys, float32 values, the longest syndromes at every offset, the densest parity matrix: see
:mod:`codec.stream.schema`): a hostile config must not make the receiver miss deadlines.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from codec.quantize import Quantizer
from codec.skeleton import Motion, Skeleton, motion_from_euler, resample
from codec.stream import PRESETS, StreamConfig, StreamEncoder, StreamReceiver, preset
from codec.stream.schema import MAX_COLUMN_WEIGHT
from codec.wire import MAX_KEYS, MAX_REDUNDANCY_OFFSETS, Fragments, Packet, PacketType
from sim.synth import builtin_motion

LIMITS = "limits"


def limits_case(fps: float, seconds: float) -> tuple[Motion, StreamConfig]:
    """A chain of joints with as many keys as a stream carries, on the costliest settings
    the config checks let through, and a motion that bends every joint."""
    n = MAX_KEYS - 2  # a chain's root adds a rotation key: MAX_KEYS - 1 keys in all
    names = tuple(f"j{i}" for i in range(n))
    parents = (-1, *range(n - 1))
    offsets = np.zeros((n, 3))
    offsets[1:, 1] = 0.01
    rot = ("Zrotation", "Xrotation", "Yrotation")
    channels = (("Xposition", "Yposition", "Zposition", *rot),) + (rot,) * (n - 1)
    sk = Skeleton(names, parents, offsets, channels)
    f = int(round(seconds * fps))
    t = np.arange(f)[:, None] / fps
    euler = np.zeros((f, n, 3))
    euler[:, :, 0] = 3 * np.sin(2 * np.pi * (0.7 * t + np.arange(n) / 37))
    euler[:, :, 1] = 2 * np.cos(2 * np.pi * (0.5 * t + np.arange(n) / 23))
    trans = np.broadcast_to(offsets, (f, n, 3)).copy()
    trans[:, 0, 0] = 0.3 * np.sin(2 * np.pi * 0.2 * t[:, 0])
    motion = motion_from_euler(sk, fps, euler, trans, "limits chain")
    cfg = StreamConfig(
        sk,
        fps=fps,
        strategy="ildpc",
        interleaver="spread",
        window=12,
        offsets=tuple(range(13 - MAX_REDUNDANCY_OFFSETS, 13)),  # every offset, D_L <= D_I
        syndrome_bits=96,
        column_weight=MAX_COLUMN_WEIGHT,
        quantizer=Quantizer("float32"),
        name=LIMITS,
    )
    return motion, cfg


def _frame_of(packet: bytes, config: StreamConfig) -> int | None:
    p = Packet.parse(packet)
    if p.kind != PacketType.DATA:
        return None
    return Fragments.parse(p.payload, p.header.count, config.fragment_layout).key_time


def time_worst_frames(
    motion: Motion, cfg: StreamConfig, performers: int = 1, every: int = 6
) -> dict[str, Any]:
    """One case: the worst-frame pattern on ``motion`` with ``cfg``."""
    keys = cfg.layout.keys_from_motion(motion)
    encs = [StreamEncoder(cfg, session_id=i + 1) for i in range(performers)]
    rxs = [StreamReceiver(margin_s=0.0, start_frame=0) for _ in range(performers)]
    for enc, rx in zip(encs, rxs):
        for p in enc.config_packets():
            rx.handle(p, 0.0)
    warm = 2 * cfg.window + cfg.lead + 30
    times, all_lost = [], []
    for t in range(motion.n_frames):
        now = t / cfg.fps
        due = [
            [p for p in enc.push(keys[t]) if not _is_target(_frame_of(p, cfg), warm, every)]
            for enc in encs
        ]
        t0 = time.perf_counter()
        outs = []
        for rx, pk in zip(rxs, due):
            for p in pk:
                rx.handle(p, now)
            outs += rx.poll(now)
        dt = (time.perf_counter() - t0) * 1e3
        hit = [o for o in outs if _is_target(o.index, warm, every)]
        if hit:
            times.append(dt)
            all_lost.append(all(o.key_status.min() > 0 for o in hit))
    ms = np.array(times) if times else np.zeros(1)
    st = [rx.decoder_stats for rx in rxs]
    lost = sum(s.keys_lost for s in st if s is not None)
    rec = sum(s.keys_recovered for s in st if s is not None)
    return {
        "preset": cfg.name,
        "keys_per_frame": cfg.n_keys,
        "fps": cfg.fps,
        "performers": performers,
        "frames_timed": len(times),
        "frame_ms_p50": float(np.percentile(ms, 50)),
        "frame_ms_p99": float(np.percentile(ms, 99)),
        "frame_ms_max": float(ms.max()),
        "deadline_ms": 1000.0 / cfg.fps,
        "all_keys_lost": bool(all(all_lost)),
        "recovered_share": rec / max(lost, 1),
    }


def _looped(m: Motion, n: int) -> Motion:
    idx = np.arange(n) % m.n_frames
    euler = None if m.euler is None else m.euler[idx]
    return Motion(m.skeleton, m.fps, m.rotations[idx], m.translations[idx], euler, m.source)


def _is_target(frame: int | None, warm: int, every: int) -> bool:
    return frame is not None and frame >= warm and frame % every == 0


def run_decode_bench(
    clip: str | None = None,
    fps: float = 30.0,
    presets: list[str] | None = None,
    performers: int = 1,
    seconds: float = 40.0,
    every: int = 6,
) -> dict[str, object]:
    """Every preset (or ``presets``; ``limits`` among them) on ``clip`` (looped to
    ``seconds``) or the built-in flip, at ``fps``."""
    from .sources import load_motion

    if clip is None:
        motion = resample(builtin_motion("flip", seconds=seconds), fps)
        label = f"builtin:flip ({seconds:g} s)"
    else:
        motion = _looped(load_motion(clip, None, fps), int(seconds * fps))
        label = f"{clip} (looped to {motion.n_frames} frames at {fps:g} fps)"
    names = presets or [*PRESETS, LIMITS]
    cases = []
    for name in names:
        if name == LIMITS:
            m, cfg = limits_case(fps, min(seconds, 20.0))
        else:
            m, cfg = motion, preset(name, motion.skeleton, fps=fps)
        cases.append(time_worst_frames(m, cfg, performers, every))
    return {"clip": label, "cases": cases}
