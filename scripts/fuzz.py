#!/usr/bin/env python3
"""A long fuzz run (not part of the test suite): random and mutated inputs into every wire
parser and the stream decoder. Prints counts; exits non-zero on a crash or on an accepted
input that fails its checks.

Usage: python scripts/fuzz.py [N] [--hypothesis K]
    N: random and mutated inputs in all (default 1,000,000)
    --hypothesis K: then run the suite's hypothesis properties (tests/test_fuzz_parsers.py)
                    with K examples each (default 0: skip)
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from pathlib import Path

from codec.errors import FragmentError, MotionFormatError
from codec.formats import read_amc, read_asf, read_bvh
from codec.stream import StreamConfig, StreamDecoder, StreamEncoder, preset
from codec.wire import Fragments, LeadIn, Packet, PacketType
from sim.synth import builtin_motion
from transports.errors import MalformedFrame
from transports.serial import frame, unframe


def mutate(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(5)
        if op == 0 and b:
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            b[rng.randrange(len(b))] = rng.randrange(256)
        elif op == 2:
            del b[rng.randrange(len(b) + 1) :]
        elif op == 3:
            b += rng.randbytes(rng.randint(1, 16))
        elif b:
            i = rng.randrange(len(b))
            b[i:i] = rng.randbytes(rng.randint(1, 8))
    return bytes(b)


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "n", nargs="?", type=int, default=1_000_000, help="random and mutated inputs in all"
    )
    ap.add_argument(
        "--hypothesis",
        type=int,
        default=0,
        metavar="K",
        help="then the suite's hypothesis properties with K examples each (0: skip)",
    )
    ap.add_argument(
        "--preset",
        default="default",
        help="the stream whose packets are mutated and fed to its decoder (default: default; "
        "a -fec preset feeds FEC parity too)",
    )
    a = ap.parse_args()
    n, hyp = a.n, a.hypothesis
    rng = random.Random(1)
    motion = builtin_motion("flip", 30.0, 4.0)
    cfg = preset(a.preset, motion.skeleton)
    keys = cfg.layout.keys_from_motion(motion)
    enc = StreamEncoder(cfg, session_id=77)
    valid = [p for k in keys for p in enc.push(k)] + enc.flush() + enc.config_packets()
    frames = [frame(p) for p in valid]
    blob = cfg.to_bytes()
    dec = StreamDecoder(cfg, session_id=77, margin_s=0.0, start_frame=0)
    counts = {"packet": 0, "serial": 0, "config": 0, "decoder": 0, "text": 0}
    accepted_bad = 0
    t0 = time.perf_counter()
    shares = {"packet": 0.4, "serial": 0.35, "config": 0.05, "decoder": 0.195, "text": 0.005}
    for kind, share in shares.items():
        for i in range(int(n * share)):
            if kind == "packet":
                data = (
                    mutate(rng, rng.choice(valid)) if i % 2 else rng.randbytes(rng.randint(0, 200))
                )
                try:
                    p = Packet.parse(data)
                    if p.pack() != data:
                        accepted_bad += 1
                    h, lay = p.header, cfg.fragment_layout
                    try:  # the payload as the kind the header names (mutated lead-ins too)
                        if p.kind == PacketType.LEAD_IN:
                            LeadIn.parse(p.payload, h.count, lay, h.absent)
                        else:
                            Fragments.parse(p.payload, h.count, lay, h.absent)
                    except FragmentError:
                        pass
                except FragmentError:
                    pass
            elif kind == "serial":
                f = rng.choice(frames)
                data = mutate(rng, f[1:-1]) if i % 2 else rng.randbytes(rng.randint(0, 120))
                try:
                    body = unframe(data)
                    if frame(body)[1:-1] != data:
                        accepted_bad += 1
                except MalformedFrame:
                    pass
            elif kind == "config":
                data = mutate(rng, blob)
                try:
                    if StreamConfig.from_bytes(data).to_bytes() != data:
                        accepted_bad += 1
                except FragmentError:
                    pass
            elif kind == "decoder":
                data = (
                    mutate(rng, rng.choice(valid)) if i % 2 else rng.randbytes(rng.randint(0, 300))
                )
                if dec.push(data, 0.0) and data not in valid:
                    accepted_bad += 1  # a changed packet got past header, CRC and size checks
            else:
                text = mutate(
                    rng,
                    b"HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 "
                    b"Xrotation Yrotation Zrotation\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\n"
                    b"MOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0\n",
                )
                with tempfile.TemporaryDirectory() as d:
                    for name in ("m.bvh", "01.asf", "01_01.amc"):
                        (Path(d) / name).write_bytes(text)
                    for reader in (
                        lambda: read_bvh(Path(d) / "m.bvh"),
                        lambda: read_amc(Path(d) / "01_01.amc", read_asf(Path(d) / "01.asf")),
                    ):
                        try:
                            reader()
                        except MotionFormatError:
                            pass
            counts[kind] += 1
        print(f"{kind:8} {counts[kind]:>9} inputs, {time.perf_counter() - t0:7.1f} s", flush=True)
    total = sum(counts.values())
    print(f"{total} inputs, 0 crashes, {accepted_bad} accepted inputs that failed their checks")
    if accepted_bad:
        return 1
    if hyp:
        import os
        import subprocess

        here = Path(__file__).resolve().parents[1]
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "pytest",
                "-q",
                "-p",
                "no:cacheprovider",
                str(here / "tests" / "test_fuzz_parsers.py"),
            ],
            env=dict(os.environ, MOCAP_FUZZ_EXAMPLES=str(hyp)),
            cwd=here,
        )
        return r.returncode
    return 0


if __name__ == "__main__":
    sys.exit(main())
