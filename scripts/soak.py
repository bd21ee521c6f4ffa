#!/usr/bin/env python3
"""Soak (not part of the test suite): an hour of stream at 30 fps in virtual time through the
render node's whole path: encoder with its config carousel -> Gilbert-Elliott 74 % / 35 ->
receive session (StreamReceiver) -> the recv node's file sinks (BVH and npz written to disk
as frames come). Checks that memory stays flat (within 20 MB of its value after the first
minute), that no output is NaN, that the frame count is exact, and that the files written
read back with every frame. Prints RSS as it goes.

Usage: python scripts/soak.py [MINUTES] [PRESET]   (default 60 minutes, preset default)
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from codec.formats import read_bvh
from codec.skeleton import resample
from codec.stream import OutputFrame, StreamEncoder, StreamReceiver, preset
from node.sinks import FileRecorder
from sim.channel import parse_loss
from sim.synth import builtin_motion

FLAT_MB = 20.0


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("minutes", nargs="?", type=float, default=60.0, help="(default 60)")
    ap.add_argument("preset", nargs="?", default="default", help="(default default)")
    a = ap.parse_args()
    minutes, name = a.minutes, a.preset
    if not minutes > 1:
        ap.error(f"minutes must be over 1 (memory is checked against minute 1): {minutes}")
    clip = resample(builtin_motion("flip", seconds=20.0), 30)
    cfg = preset(name, clip.skeleton)
    keys = cfg.layout.keys_from_motion(clip)
    n = int(minutes * 60 * cfg.fps)
    every = int(0.5 * cfg.fps)  # the sender node's carousel
    enc = StreamEncoder(cfg, session_id=3)
    rx = StreamReceiver(margin_s=0.0, start_frame=0)
    out_dir = Path(tempfile.mkdtemp(prefix="soak-"))
    rec = FileRecorder(str(out_dir / "soak.bvh"), str(out_dir / "soak.npz"))
    loss = parse_loss("ge:0.74,35", 1)
    expect = 0
    bad = 0
    t0 = time.perf_counter()
    start_rss: float | None = None
    peak = 0.0

    def take(frames: list[OutputFrame]) -> int:
        nonlocal expect, bad
        for f in frames:
            if f.index != expect:
                raise SystemExit(f"frame {f.index} out of order (expected {expect})")
            bad += int(not np.isfinite(f.positions).all())
            expect += 1
        if frames and rx.take is not None:
            rec.add(frames, rx.take)
        return len(frames)

    for t in range(n):
        now = t / cfg.fps
        packets = (enc.config_packets() if t % every == 0 else []) + enc.push(
            keys[t % clip.n_frames]
        )
        for p in packets:
            if not loss.lost():
                rx.handle(p, now)
        take(rx.poll(now))
        if t == 30 * 60:  # after one minute: the buffers are warm
            start_rss = rss_mb()
            print(f"after 1 min: RSS {start_rss:.1f} MB", flush=True)
        if t % (30 * 60) == 0:
            peak = max(peak, rss_mb())
        if t % (30 * 600) == 0 and t:
            print(
                f"{t / 1800:5.0f} min of stream, {time.perf_counter() - t0:6.1f} s, "
                f"RSS {rss_mb():.1f} MB",
                flush=True,
            )
    for i, tick in enumerate(enc.flush_ticks()):
        for p in tick:
            if not loss.lost():
                rx.handle(p, (n + i) / cfg.fps)
        take(rx.poll((n + i) / cfg.fps))
    take(rx.finish(n))
    end_rss = rss_mb()
    written = rec.close()
    back = read_bvh(out_dir / "soak.bvh")
    npz_frames = len(np.load(out_dir / "soak.npz")["frame_index"])
    st = rx.stats()
    print(
        f"{minutes:g} min of stream ({n} frames) in {time.perf_counter() - t0:.1f} s: "
        f"{expect} frames out, {bad} with NaN, RSS after 1 min {start_rss} MB, peak "
        f"{peak:.1f}, end {end_rss:.1f} MB; wrote {', '.join(written)} ({back.n_frames} BVH "
        f"frames, {npz_frames} npz rows); {st.keys_recovered_share:.1%} of keys recovered"
    )
    ok = (
        expect == n
        and bad == 0
        and back.n_frames == npz_frames == n
        and start_rss is not None
        and max(peak, end_rss) < start_rss + FLAT_MB
    )
    print("OK" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
