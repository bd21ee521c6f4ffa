"""Latency from a VMC message in to the VMC message out, at zero loss, through real processes:

    VMC player (python-osc) -> mocap-node send vmc:// -> UDP -> mocap-node recv --vmc -> here

The player moves the Hips 1 mm along X per frame, so every bundle that comes out says which
frame it shows (rounded to the millimetre; the 16-bit positions have 0.5 mm steps); a frame's
latency is the first bundle showing it minus the time its bundle went in. Prints the median,
p90 and max per preset (JSON with --json), with the parts the config and the options imply.

    python scripts/vmc_latency.py [--presets interactive,live] [--seconds 10]
        [--source-lag-ms MS] [--margin-ms MS] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_packet import OscPacket

from codec.stream import PRESETS

CLI = [sys.executable, "-m", "node.cli"]
FPS = 30
# a small avatar (Unity local positions, metres)
BONES = {
    "Hips": (0.0, 1.0, 0.0),
    "Spine": (0.0, 0.1, 0.0),
    "Chest": (0.0, 0.2, 0.0),
    "Neck": (0.0, 0.25, 0.0),
    "Head": (0.0, 0.1, 0.0),
    "LeftUpperArm": (-0.2, 0.2, 0.0),
    "LeftLowerArm": (-0.3, 0.0, 0.0),
    "RightUpperArm": (0.2, 0.2, 0.0),
    "RightLowerArm": (0.3, 0.0, 0.0),
    "LeftUpperLeg": (-0.1, -0.05, 0.0),
    "LeftLowerLeg": (0.0, -0.45, 0.0),
    "RightUpperLeg": (0.1, -0.05, 0.0),
    "RightLowerLeg": (0.0, -0.45, 0.0),
}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bundle(k: int) -> bytes:
    bb = OscBundleBuilder(IMMEDIATELY)

    def msg(address: str, *args: str | float) -> None:
        mb = OscMessageBuilder(address)
        for a in args:
            mb.add_arg(a)
        bb.add_content(mb.build())

    msg("/VMC/Ext/OK", 1)
    msg("/VMC/Ext/T", k / FPS)
    for name, (x, y, z) in BONES.items():
        if name == "Hips":
            x = k / 1000.0
        msg("/VMC/Ext/Bone/Pos", name, x, y, z, 0.0, 0.0, 0.0, 1.0)
    return bb.build().dgram


def wait_file(path: Path, proc: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"{proc.args!r}: not ready")
        time.sleep(0.02)


def measure(
    preset: str, seconds: float, tmp: Path, lag_ms: float | None, margin_ms: float
) -> dict[str, object]:
    link = f"udp://127.0.0.1:{free_port()}"
    vmc_in, vmc_out = free_port(), free_port()
    out_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out_sock.bind(("127.0.0.1", vmc_out))
    out_sock.settimeout(0.2)
    seen: dict[int, float] = {}
    done = threading.Event()

    def listen() -> None:
        while not done.is_set():
            try:
                dgram = out_sock.recv(65536)
            except TimeoutError:
                continue
            now = time.monotonic()
            for m in OscPacket(dgram).messages:
                a = m.message.params
                if m.message.address == "/VMC/Ext/Bone/Pos" and a[0] == "Hips":
                    seen.setdefault(round(float(a[1]) * 1000), now)

    stats = tmp / f"recv-{preset}.json"
    rx = subprocess.Popen(
        [*CLI, "recv", "--link", link, "--vmc", f"127.0.0.1:{vmc_out}", "--quiet"]
        + ["--margin-ms", str(margin_ms)]
        + ["--stats-json", str(stats), "--ready-file", str(tmp / "rx.json")],
        stdin=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    tx = subprocess.Popen(
        [*CLI, "send", f"vmc://127.0.0.1:{vmc_in}", "--link", link, "--preset", preset]
        + ["--quiet", "--source-timeout", "0.5", "--ready-file", str(tmp / "tx.json")]
        + ([] if lag_ms is None else ["--source-lag-ms", str(lag_ms)]),
        stdin=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    thread = threading.Thread(target=listen)
    thread.start()
    sent: dict[int, float] = {}
    try:
        wait_file(tmp / "rx.json", rx)
        wait_file(tmp / "tx.json", tx)
        n = int(seconds * FPS)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            t0 = time.monotonic()
            for k in range(n):
                delay = t0 + k / FPS - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                sent[k] = time.monotonic()
                s.sendto(bundle(k), ("127.0.0.1", vmc_in))
        _, err = tx.communicate(timeout=120)
        deadline = time.monotonic() + 10
        while len(seen) < n and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        done.set()
        thread.join()
        out_sock.close()
        for p in (rx, tx):
            if p.poll() is None:
                p.terminate()
                p.wait(30)
        for f in ("rx.json", "tx.json"):
            (tmp / f).unlink(missing_ok=True)
    lat = np.array([seen[k] - sent[k] for k in sent if k in seen]) * 1000
    from codec.stream import preset as make_preset
    from sim.synth import builtin_skeleton

    cfg = make_preset(preset, builtin_skeleton(), fps=FPS)
    recv_stats = json.loads(stats.read_text()) if stats.exists() else {}
    return {
        "preset": preset,
        "frames_in": len(sent),
        "frames_out": int(len(lat)),
        "latency_ms_p50": float(np.median(lat)) if len(lat) else None,
        "latency_ms_p90": float(np.percentile(lat, 90)) if len(lat) else None,
        "latency_ms_max": float(lat.max()) if len(lat) else None,
        "config_latency_ms": 1000 * cfg.latency_s,
        # half a period + --source-lag-ms (default one period)
        "tick_phase_ms": 1000 * 0.5 / FPS + (1000 / FPS if lag_ms is None else lag_ms),
        "recv_margin_ms": margin_ms,
        "deadline_misses": recv_stats.get("deadline_misses"),
        "packet_loss": recv_stats.get("packet_loss"),
        "sender": err.decode(errors="replace").strip().splitlines()[-2:],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    default = ",".join(p for p in ("interactive", "live") if p in PRESETS)
    ap.add_argument("--presets", default=default, help=f"comma-separated (default {default})")
    ap.add_argument("--seconds", type=float, default=10.0, help="VMC stream length per preset")
    ap.add_argument("--source-lag-ms", type=float, help="send --source-lag-ms (default: its own)")
    ap.add_argument("--margin-ms", type=float, default=100.0, help="recv --margin-ms (default 100)")
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as d:
        for p in args.presets.split(","):
            results.append(measure(p, args.seconds, Path(d), args.source_lag_ms, args.margin_ms))
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for r in results:
            print(
                f"{r['preset']}: VMC in -> VMC out p50 {r['latency_ms_p50']:.0f} ms, p90 "
                f"{r['latency_ms_p90']:.0f} ms, max {r['latency_ms_max']:.0f} ms over "
                f"{r['frames_out']}/{r['frames_in']} frames (config {r['config_latency_ms']:.0f}"
                f" ms + tick phase {r['tick_phase_ms']:.0f} ms + recv margin "
                f"{r['recv_margin_ms']:.0f} ms); recv misses {r['deadline_misses']}, loss "
                f"{r['packet_loss']}"
            )
    print(f"load: {os.getloadavg()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
