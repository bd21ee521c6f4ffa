#!/usr/bin/env python3
"""Soak (not part of the test suite): an hour of stream at 30 fps in virtual time through the
full codec (encoder -> Gilbert-Elliott 74 % / 35 -> decoder -> IK), checking that memory
stays flat, no output is NaN and the frame count is exact. Prints RSS as it goes.

Usage: python scripts/soak.py [MINUTES] [PRESET]   (default 60 minutes, preset default)
"""

from __future__ import annotations

import resource
import sys
import time

import numpy as np

from codec.skeleton import resample
from codec.stream import StreamDecoder, StreamEncoder, preset
from sim.channel import parse_loss
from sim.synth import builtin_motion


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> int:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    name = sys.argv[2] if len(sys.argv) > 2 else "default"
    clip = resample(builtin_motion("flip", seconds=20.0), 30)
    cfg = preset(name, clip.skeleton)
    keys = cfg.layout.keys_from_motion(clip)
    n = int(minutes * 60 * cfg.fps)
    enc = StreamEncoder(cfg, session_id=3)
    dec = StreamDecoder(cfg, margin_s=0.0, start_frame=0)
    loss = parse_loss("ge:0.74,35", 1)
    out = 0
    bad = 0
    t0 = time.perf_counter()
    start_rss = None
    for t in range(n):
        now = t / cfg.fps
        for p in enc.push(keys[t % clip.n_frames]):
            if not loss.lost():
                dec.push(p, now)
        for f in dec.pop(now):
            if f.index != out:
                print(f"frame {f.index} out of order (expected {out})")
                return 1
            bad += int(not np.isfinite(f.positions).all())
            out += 1
        if t == 30 * 60:  # after one minute: the buffers are warm
            start_rss = rss_mb()
            print(f"after 1 min: RSS {start_rss:.1f} MB", flush=True)
        if t % (30 * 600) == 0 and t:
            print(
                f"{t / 1800:5.0f} min of stream, {time.perf_counter() - t0:6.1f} s, "
                f"RSS {rss_mb():.1f} MB",
                flush=True,
            )
    for i, tick in enumerate(enc.flush_ticks()):
        for p in tick:
            if not loss.lost():
                dec.push(p, (n + i) / cfg.fps)
    for f in dec.flush(n):
        bad += int(not np.isfinite(f.positions).all())
        out += 1
    end_rss = rss_mb()
    print(
        f"{minutes:g} min of stream ({n} frames) in {time.perf_counter() - t0:.1f} s: "
        f"{out} frames out, {bad} with NaN, RSS {start_rss} -> {end_rss:.1f} MB"
    )
    ok = out == n and bad == 0 and start_rss is not None and end_rss < start_rss + 20
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
