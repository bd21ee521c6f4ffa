"""``bench decode``: the receive path's time for its worst frame.

Every n-th frame loses all of its own packets while packets carrying its redundancy arrive,
so that frame needs the whole path: parse, deinterleave, interpolate every key,
LDPC-decode every key, IK. The pattern is chosen per config (:func:`worst_pattern`) so that
a target is left the redundancy of one offset: one slice (the costliest rc decode, ML over
a coset) rather than two that pin the key down on arrival. Where the offsets allow it, the
carriers lost with a target are targets too (n divides their offsets: :func:`worst_every`);
where they do not (trailing -8, -16, -24: whatever n divides two of them divides the
third), the packets of the frames that carry the other offsets are dropped as well, and
those frames' keys are lost with them. Timed per frame period: the packets that arrive in
it plus the ``poll`` that outputs the frame, through the receive session the render node
runs, on the wall clock and on the thread's CPU clock (which a busy machine's other
processes do not inflate), with the time of each stage of the path. With ``performers`` >
1, that many sessions of the same stream are decoded by one receive session (one render
node with several performers, sharing its decode budget) and a period's time is theirs
together.

``grow_rig`` widens any clip's rig (copies of its limbs) to a given number of keys;
``receiver_cpu`` is the render node's CPU per second of stream at a given loss, for sizing a
render node (``bench decode --cpu``).

Besides the presets, the case ``limits`` is the costliest config a peer may send (the most
keys, float32 values, the longest syndromes at every offset, the densest parity matrix: see
:mod:`codec.stream.schema`): a hostile config must not make the receiver miss deadlines.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from codec.quantize import Quantizer
from codec.skeleton import Motion, Skeleton, motion_from_euler
from codec.stream import PRESETS, StreamConfig, StreamDecoder, StreamEncoder, StreamReceiver, preset
from codec.stream.decoder import STAGES
from codec.stream.schema import MAX_COLUMN_WEIGHT
from codec.wire import MAX_KEYS, MAX_REDUNDANCY_OFFSETS, Fragments, Packet, PacketType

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


def grow_rig(motion: Motion, n_keys: int) -> Motion:
    """``motion`` on a wider rig of about ``n_keys`` position keys (never more than a stream
    carries): copies of the root's limbs (each subtree below the root, in turn; then the
    largest subtrees that still fit) hang beside the originals, shifted sideways and moving
    with them, as the extra chains of a production rig (fingers, props, cloth) would."""
    from codec.stream.keys import KeyLayout

    sk = motion.skeleton
    names, parents = list(sk.names), list(sk.parents)
    offsets, channels = [*sk.offsets], list(sk.channels)
    src = list(range(sk.n_joints))  # the joint each new joint copies
    kids = [i for i, p in enumerate(sk.parents) if p == 0]

    def subtree(r: int) -> list[int]:
        out = [r]
        for j in range(r + 1, sk.n_joints):
            if sk.parents[j] in out:
                out.append(j)
        return out

    def n_of(nm: list[str], par: list[int], off: list[np.ndarray], ch: list[Any]) -> int:
        return KeyLayout.build(
            Skeleton(tuple(nm), tuple(par), np.array(off), tuple(ch)), "positions"
        ).n_keys

    copy = 0
    while True:
        have = n_of(names, parents, offsets, channels)
        room = min(n_keys, MAX_KEYS - 1) - have
        # whole limbs first (the root's subtrees in turn), then the largest subtree that fits
        # (a subtree has at least as many joints as keys, so the stream's limit holds)
        limb = kids[copy % len(kids)] if kids else -1
        fits = [j for j in range(1, sk.n_joints) if len(subtree(j)) <= room]
        if have >= n_keys or not fits:
            break
        r = limb if limb in fits else max(fits, key=lambda j: len(subtree(j)))
        copy += 1
        new_of: dict[int, int] = {}
        for j in subtree(r):
            new_of[j] = len(names)
            names.append(f"{sk.names[j]}_copy{copy}")
            parents.append(sk.parents[r] if j == r else new_of[sk.parents[j]])
            off = sk.offsets[j].copy()
            if j == r:
                off[0] += 0.02 * copy  # sideways, so the copies do not coincide
            offsets.append(off)
            channels.append(sk.channels[j])
            src.append(j)
    wide = Skeleton(tuple(names), tuple(parents), np.array(offsets), tuple(channels))
    idx = np.array(src)
    trans = motion.translations[:, idx].copy()
    trans[:, sk.n_joints :] = wide.offsets[sk.n_joints :]
    has_pos = np.array([sk.has_position(j) for j in src])
    trans[:, has_pos] = motion.translations[:, idx[has_pos]]
    return Motion(
        wide, motion.fps, motion.rotations[:, idx], trans, None, f"{motion.source} (wide)"
    )


def _frame_of(packet: bytes, config: StreamConfig) -> int | None:
    p = Packet.parse(packet)
    if p.kind != PacketType.DATA:
        return None
    return Fragments.parse(
        p.payload, p.header.count, config.fragment_layout, p.header.absent
    ).key_time


# the breakdown's stages: the receive session's packet handling (header, CRC, routing), the
# decoder's stages (codec.stream.decoder.STAGES), and the session's per-frame accounting
BREAKDOWN = ("packet", *STAGES, "session")


def worst_every(offsets: tuple[int, ...]) -> int:
    """The target period n (2-12) for ``offsets``: the most offsets divisible by it (those
    carriers are lost with their target) while at least one is not; 6 when none is."""
    best, hits = 6, 0
    for n in range(2, 13):
        k = sum(d % n == 0 for d in offsets)
        if hits <= k < len(offsets) and k > 0:
            best, hits = n, k
    return best


@dataclass(frozen=True)
class WorstPattern:
    """Which frames' packets the worst-frame bench drops: every ``every``-th frame (a
    target: its own packets), and the packets that carry a target's redundancy at the
    offsets ``dropped`` (those frames' own keys go with them: collateral frames, decoded
    too, in other periods or the same). A target is left the redundancy of one offset."""

    every: int
    dropped: tuple[int, ...] = ()
    # the pattern starts this many frames before the first timed target, so that every
    # timed target's carriers at the offsets n divides are lost too (they are targets)
    span: int = 0

    def lost(self, frame: int | None, warm: int) -> bool:
        if frame is None:
            return False
        hit = self._hit
        return hit(frame, warm - self.span) or any(hit(frame + d, warm) for d in self.dropped)

    def target(self, frame: int | None, warm: int) -> bool:
        return frame is not None and self._hit(frame, warm)

    def _hit(self, frame: int, warm: int) -> bool:
        return frame >= warm and frame % self.every == 0


# the longest target period the search tries (a sparser pattern times too few frames)
MOST_EVERY = 64


def worst_pattern(offsets: tuple[int, ...]) -> WorstPattern:
    """The worst frame for ``offsets``: each target left one offset's redundancy (the
    costliest rc decode: an ML search over its coset). First worst_every's pattern, whose
    lost carriers are targets themselves (no collateral frames), where it leaves one
    offset; else (offsets whose differences share every factor with each other: the
    trailing -8, -16, -24) the densest period and kept offset for which dropping the other
    offsets' carriers leaves each target exactly one."""
    n = worst_every(offsets)
    span = max((abs(d) for d in offsets), default=0)
    if not offsets or sum(d % n == 0 for d in offsets) == len(offsets) - 1:
        return WorstPattern(n, (), span)
    for n in range(2, MOST_EVERY + 1):
        for keep in sorted(offsets, key=abs):
            pat = WorstPattern(n, tuple(d for d in offsets if d != keep), span)
            # target 0's carrier at `keep` (frame -keep) must arrive: not a target, and
            # carrying no target's redundancy at a dropped offset
            if not pat.lost(-keep, -(1 << 30)):
                return pat
    return WorstPattern(worst_every(offsets), (), span)


def time_worst_frames(
    motion: Motion, cfg: StreamConfig, performers: int = 1, every: int | None = None
) -> dict[str, Any]:
    """One case: the worst-frame pattern on ``motion`` with ``cfg``, ``performers`` sessions
    of it decoded by one receive session (as one render node with several performers)."""
    keys = cfg.layout.keys_from_motion(motion)
    span = max((abs(d) for d in cfg.offsets), default=0)
    pat = worst_pattern(cfg.offsets) if every is None else WorstPattern(every, (), span)
    # one performer each (a receiver ends a session that falls silent while a newer one of
    # the same performer is live: a sender restart)
    encs = [
        StreamEncoder(
            replace(cfg, performer=f"performer {i + 1}") if performers > 1 else cfg, i + 1
        )
        for i in range(performers)
    ]
    rx = StreamReceiver(margin_s=0.0, start_frame=0)
    for enc in encs:
        for p in enc.config_packets():
            rx.handle(p, 0.0)
    decoders = rx.decoders
    warm = 2 * cfg.window + cfg.lead + cfg.trail + 30
    wall, cpu, all_lost = [], [], []
    stages: dict[str, list[float]] = {s: [] for s in BREAKDOWN}
    load = os.getloadavg()[0]
    pc, tt = time.perf_counter, time.thread_time
    for t in range(motion.n_frames):
        now = t / cfg.fps
        due = [
            p for enc in encs for p in enc.push(keys[t]) if not pat.lost(_frame_of(p, cfg), warm)
        ]
        before = _stage_sum(decoders)
        c0, t0 = tt(), pc()
        for p in due:
            rx.handle(p, now)
        t1 = pc()
        outs = rx.poll(now)
        t2, c2 = pc(), tt()
        if not any(pat.target(o.index, warm) for o in outs):
            continue
        wall.append((t2 - t0) * 1e3)
        cpu.append((c2 - c0) * 1e3)
        after = _stage_sum(decoders)
        d = {s: (after[s] - before[s]) * 1e3 for s in STAGES}
        stages["packet"].append((t1 - t0) * 1e3 - d["parse"] - d["ring"])
        frame_stages = sum(v for s, v in d.items() if s not in ("parse", "ring"))
        stages["session"].append((t2 - t1) * 1e3 - frame_stages)
        for s in STAGES:
            stages[s].append(d[s])
        hit = [o for o in outs if pat.target(o.index, warm)]
        all_lost.append(all(o.key_status.min() > 0 for o in hit))
    ms = np.array(wall) if wall else np.zeros(1)
    cpu_ms = np.array(cpu) if cpu else np.zeros(1)
    st = [d.stats for d in decoders]
    lost = sum(s.keys_lost for s in st)
    rec = sum(s.keys_recovered for s in st)
    return {
        "preset": cfg.name,
        "keys_per_frame": cfg.n_keys,
        "fps": cfg.fps,
        "performers": performers,
        "live_sessions": len(rx.decoders),  # all of them, to the end
        "frames_timed": len(wall),
        "pattern": {"every": pat.every, "dropped_offsets": list(pat.dropped)},
        "frame_ms_p50": float(np.percentile(ms, 50)),
        "frame_ms_p99": float(np.percentile(ms, 99)),
        "frame_ms_max": float(ms.max()),
        "frame_cpu_ms_p50": float(np.percentile(cpu_ms, 50)),
        "frame_cpu_ms_p99": float(np.percentile(cpu_ms, 99)),
        "deadline_ms": 1000.0 / cfg.fps,
        "stages": {
            s: {
                "ms_p50": float(np.percentile(v, 50)) if v else 0.0,
                "ms_p99": float(np.percentile(v, 99)) if v else 0.0,
            }
            for s, v in stages.items()
        },
        "all_keys_lost": bool(all(all_lost)),
        "recovered_share": rec / max(lost, 1),
        "load_1min": load,
    }


def _stage_sum(decoders: tuple[StreamDecoder, ...]) -> dict[str, float]:
    return {s: sum(d.stage_s[s] for d in decoders) for s in STAGES}


def _looped(m: Motion, n: int) -> Motion:
    idx = np.arange(n) % m.n_frames
    euler = None if m.euler is None else m.euler[idx]
    return Motion(m.skeleton, m.fps, m.rotations[idx], m.translations[idx], euler, m.source)


def bench_motion(
    clip: str | None, fps: float, seconds: float, keys: int | None = None
) -> tuple[Motion, str]:
    """The motion a bench streams: ``clip`` (default the built-in flip) at ``fps``, looped to
    ``seconds``, on a rig grown to about ``keys`` keys if given; and its label."""
    from .sources import load_motion

    m = load_motion(clip or "builtin:flip", None, fps)
    m = _looped(m, int(round(seconds * fps)))
    label = f"{clip or 'builtin:flip'} (looped to {m.n_frames} frames at {fps:g} fps)"
    if keys is not None:
        m = grow_rig(m, keys)
        label += f", rig grown to {preset('default', m.skeleton).n_keys} keys"
    return m, label


def run_decode_bench(
    clip: str | None = None,
    fps: float = 30.0,
    presets: list[str] | None = None,
    performers: int = 1,
    seconds: float = 40.0,
    every: int | None = None,
    keys: int | None = None,
) -> dict[str, object]:
    """Every preset (or ``presets``; ``limits`` among them) on ``clip`` (looped to
    ``seconds``) or the built-in flip, at ``fps``."""
    motion, label = bench_motion(clip, fps, seconds, keys)
    names = presets or [*PRESETS, LIMITS]
    cases = []
    for name in names:
        if name == LIMITS:
            m, cfg = limits_case(fps, min(seconds, 20.0))
        else:
            m, cfg = motion, preset(name, motion.skeleton, fps=fps)
        cases.append(time_worst_frames(m, cfg, performers, every))
    return {"clip": label, "cases": cases}


def receiver_cpu(
    motion: Motion, cfg: StreamConfig, loss: str = "ge:0.3,5", seed: int = 1
) -> dict[str, Any]:
    """CPU seconds the render node's receive session spends per second of stream (packets
    in, frames out; the sender and the channel not counted), ``motion`` through ``loss``."""
    from sim.channel import parse_loss

    keys = cfg.layout.keys_from_motion(motion)
    enc = StreamEncoder(cfg, session_id=1)
    rx = StreamReceiver(margin_s=0.0, start_frame=0)
    for p in enc.config_packets():
        rx.handle(p, 0.0)
    model = parse_loss(loss, seed)
    cpu = 0.0
    frames = 0
    pt = time.process_time
    for t in range(motion.n_frames):
        now = t / cfg.fps
        due = [p for p in enc.push(keys[t]) if not model.lost_at(now)]
        c0 = pt()
        for p in due:
            rx.handle(p, now)
        frames += len(rx.poll(now))
        cpu += pt() - c0
    stream_s = frames / cfg.fps
    return {
        "preset": cfg.name,
        "joints": sum(not e for e in motion.skeleton.end_site),  # as `info` counts them
        "end_sites": sum(motion.skeleton.end_site),
        "keys_per_frame": cfg.n_keys,
        "fps": cfg.fps,
        "loss": loss,
        "stream_s": stream_s,
        "cpu_s": cpu,
        "cpu_s_per_stream_s": cpu / max(stream_s, 1e-9),
        "us_per_frame": cpu / max(frames, 1) * 1e6,
    }


# The CPU table's rows: (clip under the shared CMU folder, or a builtin; fps; grown keys)
CPU_ROWS: tuple[tuple[str, float, int | None], ...] = (
    ("07_05-walk.amc", 30.0, None),
    ("07_05-walk.amc", 60.0, None),
    ("07_05-walk.amc", 120.0, None),
    ("003_01.bvh", 30.0, None),
    ("003_01.bvh", 60.0, None),
    ("003_01.bvh", 120.0, None),
    ("003_01.bvh", 30.0, 250),
    ("003_01.bvh", 120.0, 250),
)


def run_cpu_bench(
    data_dir: str, name: str = "default", loss: str = "ge:0.3,5", seconds: float = 30.0
) -> dict[str, object]:
    """The receiver's CPU per second of stream for ``name`` at ``loss``, for a 31-joint and a
    100-joint clip at 30, 60 and 120 fps and a rig grown to 250 keys (median of 3 runs)."""
    rows = []
    for clip, fps, keys in CPU_ROWS:
        m, label = bench_motion(os.path.join(data_dir, clip), fps, seconds, keys)
        cfg = preset(name, m.skeleton, fps=fps)
        receiver_cpu(m.slice(0, int(fps * 3)), cfg, loss)  # kernels loaded
        runs = [receiver_cpu(m, cfg, loss, seed) for seed in (1, 2, 3)]
        row = sorted(runs, key=lambda r: r["cpu_s_per_stream_s"])[1]
        row["clip"] = label
        rows.append(row)
    return {"preset": name, "loss": loss, "rows": rows, "load_1min": os.getloadavg()[0]}
