"""``bench decode``: the receive path's time for its worst frame, every preset.

Every 6th frame loses all of its own packets while the packets carrying its redundancy
arrive, so that frame needs the whole path: parse, deinterleave, interpolate every key,
LDPC-decode every key, IK. Timed per frame period: the packets that arrive in it plus the
``pop`` that outputs the frame.
"""

from __future__ import annotations

import time

import numpy as np

from codec.skeleton import resample
from codec.stream import PRESETS, StreamConfig, StreamDecoder, StreamEncoder, preset
from codec.wire import Fragments, Packet
from sim.synth import builtin_motion


def _frame_of(packet: bytes, config: StreamConfig) -> int:
    p = Packet.parse(packet)
    return Fragments.parse(p.payload, p.header.count, config.fragment_layout).key_time


def run_decode_bench(every: int = 6, seconds: float = 40.0) -> dict[str, object]:
    motion = resample(builtin_motion("flip", seconds=seconds), 30)
    clip = f"builtin:flip ({seconds:g} s)"
    cases = []
    for name in PRESETS:
        cfg = preset(name, motion.skeleton)
        keys = cfg.layout.keys_from_motion(motion)
        enc = StreamEncoder(cfg, session_id=1)
        dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
        warm = 2 * cfg.window + cfg.lead + 30

        def target(f: int, warm: int = warm) -> bool:
            return f >= warm and f % every == 0

        times = []
        all_lost = []
        for t in range(motion.n_frames):
            now = t / cfg.fps
            pk = [p for p in enc.push(keys[t]) if not target(_frame_of(p, cfg))]
            t0 = time.perf_counter()
            for p in pk:
                dec.push(p, now)
            out = dec.pop(now)
            dt = (time.perf_counter() - t0) * 1e3
            if any(target(o.index) for o in out):
                times.append(dt)
                all_lost.append(all(o.key_status.min() > 0 for o in out if target(o.index)))
        ms = np.array(times)
        cases.append(
            {
                "preset": name,
                "frames_timed": len(ms),
                "keys_per_frame": cfg.n_keys,
                "frame_ms_p50": float(np.percentile(ms, 50)),
                "frame_ms_p99": float(np.percentile(ms, 99)),
                "frame_ms_max": float(ms.max()),
                "all_keys_lost": bool(all(all_lost)),
                "recovered_share": dec.stats.keys_recovered / max(dec.stats.keys_lost, 1),
            }
        )
    return {"clip": clip, "cases": cases}
