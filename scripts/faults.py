#!/usr/bin/env python3
"""Fault run (not part of the test suite): sender -> relay -> receiver over UDP on loopback,
with the link down for 10 s in the middle (the relay replays a loss trace that drops
everything for 300 packets) and a bounded flood of garbage datagrams at the receiver's port
during the outage. Reports the receiver's deadline misses and RSS, and checks the output
against the clip outside the frames the outage lost.

Usage: python scripts/faults.py [PRESET]   (default interactive)
"""

from __future__ import annotations

import argparse
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _procs import free_udp_port, rss_mb  # scripts/ is on sys.path when a script runs

from codec.skeleton import positions
from node.sources import load_motion

CLI = [sys.executable, "-m", "node.cli"]


def wait_ready(nodes: dict[Path, subprocess.Popen[bytes]], timeout: float = 30.0) -> None:
    """Until every node has written its ready file (its link is open), at most ``timeout``."""
    deadline = time.monotonic() + timeout
    while not all(f.exists() for f in nodes):
        for f, proc in nodes.items():
            if proc.poll() is not None:
                sys.exit(f"{f.stem} exited ({proc.returncode}) before it was ready")
        if time.monotonic() > deadline:
            sys.exit(f"not ready within {timeout:g} s: {[f.stem for f in nodes if not f.exists()]}")
        time.sleep(0.02)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("preset", nargs="?", default="interactive", help="(default interactive)")
    preset = ap.parse_args().preset
    tmp = Path(tempfile.mkdtemp())
    a, b = free_udp_port(), free_udp_port()
    # per packet: 1 = lost. ~35 packets/s with the carousel: 5 s up, ~10 s down, then up
    trace = "0\n" * 180 + "1\n" * 350 + "0\n" * 100000
    (tmp / "trace.txt").write_text(trace)
    rx = subprocess.Popen(
        [
            *CLI,
            "recv",
            "--link",
            f"udp://127.0.0.1:{b}",
            "--duration",
            "34",
            "--stats-json",
            str(tmp / "s.json"),
            "--positions",
            str(tmp / "r.npz"),
            "--quiet",
            "--ready-file",
            str(tmp / "recv.ready"),
        ]
    )
    relay = subprocess.Popen(
        [
            *CLI,
            "relay",
            "--listen",
            f"udp://127.0.0.1:{a}",
            "--forward",
            f"udp://127.0.0.1:{b}",
            "--loss",
            f"trace:{tmp / 'trace.txt'}",
            "--duration",
            "34",
            "--ready-file",
            str(tmp / "relay.ready"),
        ]
    )
    # the sender starts once both links are open, so the loss trace lines up with its packets
    wait_ready({tmp / "recv.ready": rx, tmp / "relay.ready": relay})
    tx = subprocess.Popen(
        [
            *CLI,
            "send",
            "builtin:flip",
            "--link",
            f"udp://127.0.0.1:{a}",
            "--preset",
            preset,
            "--loop",
            "--duration",
            "28",
            "--quiet",
        ]
    )
    rss: list[float] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            rss.append(rss_mb(rx.pid) or float("nan"))
            time.sleep(0.5)

    def flood() -> None:
        time.sleep(9.0)  # during the outage
        rng = random.Random(3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for i in range(20_000):  # bounded: 20,000 datagrams over about 5 s
                s.sendto(rng.randbytes(rng.randrange(1, 1200)), ("127.0.0.1", b))
                if i % 200 == 0:
                    time.sleep(0.05)

    threads = [threading.Thread(target=watch), threading.Thread(target=flood)]
    for th in threads:
        th.start()
    tx.wait(60)
    rx.wait(60)
    relay.wait(60)
    stop.set()
    for th in threads:
        th.join()
    st = json.loads((tmp / "s.json").read_text())
    d = np.load(tmp / "r.npz")
    m = load_motion("builtin:flip", fps=30)
    ref = positions(m)[d["frame_index"] % m.n_frames]
    err = np.linalg.norm(d["positions"] - ref, axis=-1).mean(axis=1) * 1000
    bad = err > 1.0
    print(
        json.dumps(
            {
                k: st[k]
                for k in (
                    "frames",
                    "deadline_misses",
                    "frame_ms_p99",
                    "frame_ms_max",
                    "packets_received",
                    "packets_malformed",
                    "packets_rejected",
                )
            }
        )
    )
    rs = [r for r in rss if r == r]
    # the baseline 4 s into the stream (samples every 0.5 s): the receiver has opened its take
    # and loaded its kernels, and the outage has not begun
    base = rs[8]
    print(f"receiver RSS: start {base:.1f} MB, max {max(rs):.1f} MB, end {rs[-1]:.1f} MB")
    runs = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(int), [0]])))
    print(
        f"frames off by more than 1 mm: {int(bad.sum())} of {len(err)}, in runs "
        f"{[(int(s), int(e)) for s, e in zip(runs[::2], runs[1::2])]}"
    )
    # the outage dropped packets 180..530; at ~1.07 packets per frame that is frames ~168..495,
    # plus the interpolation's reach on each side; frames after the sender's last (it stops
    # after 28 s while the receiver listens on) have nothing to show but the held pose
    last_sent = int(28 * 30) - 1
    idx = d["frame_index"]
    outside = bad & ~((idx >= 180 / 1.07 - 30) & (idx <= 530 / 1.07 + 60)) & (idx < last_sent)
    print(f"frames off outside the outage and before the stream's end: {int(outside.sum())}")
    ok = st["deadline_misses"] == 0 and max(rs) - base < 50 and not outside.any()
    print("OK" if ok else "FAILED")
    os.system(f"rm -rf {tmp}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
