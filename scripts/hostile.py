#!/usr/bin/env python3
"""Hostile-link run (issue 15's "Must show"; not part of the test suite).

sender -> relay (seeded loss on the genuine stream) -> recv, over UDP on 127.0.0.1 only, and
an attacker thread that sends straight to recv's port (bypassing the relay) a bounded mix of
crafted datagrams: configs with every single-field mutation class (valid CRCs and hash),
configs of other sessions, spoofed DATA for the live session id (key times far ahead, NaN and
Inf float32 values), truncated and bit-flipped copies, random garbage and a short flood; with
``--key`` also replays (the live session's packets fresh and stale, an earlier session's
around its 16-bit sequence wrap), forged tags and many other sessions.

Per mode (unkeyed, keyed) it runs the stream twice, clean and attacked, with the same
genuine loss pattern: the relay's loss is seeded and applies per packet of the genuine
stream, and the receiver's ready file is waited on before the sender starts, so both runs
lose the same packets. The attacker learns what a listener on the link would (session id,
config, packets) from the relay's ``--tap``, a copy of every packet it forwards.

Criteria: no crash in any run (exit codes, tracebacks); per attacked run at most one
deadline miss, receiver RSS growth (peak over the value when it was ready) at most 50 MB, and
the genuine take's output (npz positions and frame_index, BVH) identical to the clean run's
(the clean run's misses and RSS are printed as the baseline).
Exit status 0 only if every criterion holds.

Usage: python scripts/hostile.py [--seconds 60 | --quick] [--modes unkeyed,keyed]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from _procs import free_udp_port, rss_mb  # scripts/ is on sys.path when a script runs

from codec.auth import Signer
from codec.stream import StreamConfig, StreamEncoder
from codec.stream.encoder import pack_values
from codec.wire import (
    BLOB_HEAD,
    BLOB_MAGIC,
    CRC,
    SIGNED_OVERHEAD,
    ConfigBlob,
    ConfigSegment,
    Fragments,
    Packet,
    PacketHeader,
    PacketType,
    SignedPacket,
)
from node.common import config_for
from node.sources import load_motion

CLI = [sys.executable, "-m", "node.cli"]
MOTION = "builtin:flip"
FPS = 30.0
HOST = "127.0.0.1"
READY_S = 30.0  # bounded wait for a node's ready file
MTU = 1200
RSS_EVERY_S = 0.25
TAP_KEPT = 20_000  # genuine packets the attacker keeps (bounded)
# The attacker: at most this many datagrams a second outside the flood, and the flood
FLOOD_COUNT = 4000
FLOOD_RATE = 2000.0
ATTACK_RATE = 400.0
CRITERIA = {"max_misses": 1, "max_rss_growth_mb": 50.0}


# -- processes --------------------------------------------------------------------------------
class Procs:
    """Every node this script starts; ``close`` ends whatever still runs (by its pid)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        err = open(self.tmp / f"{name}.err", "wb")
        p = subprocess.Popen(
            [*CLI, *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err
        )
        err.close()
        self.procs[name] = p
        return p

    def stderr(self, name: str) -> str:
        f = self.tmp / f"{name}.err"
        return f.read_text(errors="replace") if f.exists() else ""

    def wait_ready(self, files: dict[str, Path]) -> None:
        deadline = time.monotonic() + READY_S
        while not all(f.exists() for f in files.values()):
            for name in files:
                p = self.procs[name]
                if p.poll() is not None:
                    raise RuntimeError(
                        f"{name} exited ({p.returncode}) before it was ready:\n"
                        f"{self.stderr(name)[-2000:]}"
                    )
            if time.monotonic() > deadline:
                raise RuntimeError(f"not ready within {READY_S:g} s: {sorted(files)}")
            time.sleep(0.02)

    def stop(self, name: str, timeout: float = 15.0) -> int | None:
        """SIGINT (every node writes what it has on it), then SIGKILL after ``timeout``."""
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


# -- what the attacker sees: the relay's tap ----------------------------------------------------
class Tap:
    """Receives the relay's copies of the genuine packets; keeps the latest TAP_KEPT."""

    def __init__(self, port: int, keyed: bool) -> None:
        self.keyed = keyed
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind((HOST, port))
        self.sock.settimeout(0.05)
        self.kept: deque[tuple[float, bytes]] = deque(maxlen=TAP_KEPT)
        self.n = 0
        self.session: int | None = None
        self.config_hash: int | None = None
        self.seq = 0
        self.generation = 0
        self.key_time = 0  # the newest DATA key time seen (mod 2^16)
        self.first_data: float | None = None  # when the first genuine DATA packet came
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                pkt = Packet.parse(SignedPacket.parse(data).packet if self.keyed else data)
            except ValueError:
                continue
            with self.lock:
                self.n += 1
                self.kept.append((time.monotonic(), data))
                self.session, self.seq, self.generation = pkt.session, pkt.seq, pkt.generation
                if pkt.kind == PacketType.CONFIG:
                    self.config_hash = ConfigSegment.parse(pkt).config_hash
                elif len(pkt.payload) >= 3:
                    if self.first_data is None:
                        self.first_data = time.monotonic()
                        self.key_time = pkt.payload[1] | pkt.payload[2] << 8
                    t16 = pkt.payload[1] | pkt.payload[2] << 8
                    if ((t16 - self.key_time) & 0xFFFF) < 0x8000:
                        self.key_time = t16

    def pick(self, rng: random.Random, older_than: float = 0.0, newer_than: float = 1e9) -> bytes:
        """A kept genuine packet received between ``newer_than`` and ``older_than`` s ago."""
        now = time.monotonic()
        with self.lock:
            ok = [d for t, d in self.kept if older_than <= now - t <= newer_than]
        return rng.choice(ok) if ok else b""

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


# -- crafted datagrams --------------------------------------------------------------------------
def blob_of(text: bytes) -> bytes:
    """A config blob with valid framing and CRC around ``text`` (zlib-compressed)."""
    return ConfigBlob(text).pack()


def config_packets(blob: bytes, session: int, seq0: int = 0) -> list[bytes]:
    """CONFIG datagrams carrying ``blob``, with its hash (SHA-256 of the blob, as a real
    config's) and valid CRCs, for ``session``."""
    h = int.from_bytes(hashlib.sha256(blob).digest()[:4], "little")
    segs = ConfigSegment.split(blob, h, MTU)
    return [
        Packet(PacketHeader(PacketType.CONFIG, session, seq0 + i, 0, s.index), s.pack()).pack()
        for i, s in enumerate(segs)
    ]


def new_session_config(blob: bytes) -> list[bytes]:
    return config_packets(blob, secrets.randbits(32))


def config_mutations(cfg: StreamConfig) -> list[tuple[str, bytes]]:
    """Single-field mutations of a real config, each as a complete blob (valid CRC)."""
    base = cfg.to_dict()
    out: list[tuple[str, bytes]] = []

    def mut(name: str, path: tuple[Any, ...], value: Any) -> None:
        d = json.loads(json.dumps(base))
        at = d
        for p in path[:-1]:
            at = at[p]
        at[path[-1]] = value
        out.append((name, blob_of(json.dumps(d, sort_keys=True).encode())))

    def raw(name: str, path: tuple[Any, ...], literal: str) -> None:
        """``path`` set to a JSON literal json.dumps cannot write (1e400, NaN, 10^5000)."""
        mark = "@@MARK@@"
        d = json.loads(json.dumps(base))
        at = d
        for p in path[:-1]:
            at = at[p]
        at[path[-1]] = mark
        text = json.dumps(d, sort_keys=True).replace(f'"{mark}"', literal)
        out.append((name, blob_of(text.encode())))

    j = len(base["skeleton"]["names"])
    for f, v in [
        ("code_seed", -1),
        ("code_seed", 2**70),
        ("syndrome_bits", 48.0),
        ("syndrome_bits", "48"),
        ("syndrome_bits", None),
        ("syndrome_bits", True),
        ("syndrome_bits", 10**6),
        ("check_bits", -3),
        ("window", 10**7),
        ("window", -1),
        ("window", 0),
        ("window", 1.5),
        ("column_weight", 96),
        ("column_weight", 0),
        ("fps", 0),
        ("fps", -30),
        ("fps", 1e9),
        ("fps", "30"),
        ("max_packet_size", 1),
        ("max_packet_size", 10**9),
        ("offsets", [10**7]),
        ("offsets", [-1]),
        ("offsets", [1, 2, 3]),
        ("offsets", "15"),
        ("strategy", "x" * 10_000),
        ("strategy", ""),
        ("name", 7),
        ("interleaver", ["spread"]),
        ("quantizer", []),
    ]:
        mut(f"{f}={str(v)[:12]}", (f,), v)
    for q, v in [("bits", 64), ("bits", 0), ("bits", 12.5), ("kind", "x" * 100), ("lo", "0")]:
        mut(f"quantizer.{q}={str(v)[:12]}", ("quantizer", q), v)
    for name, path, lit in [
        ("fps=NaN", ("fps",), "NaN"),
        ("fps=Infinity", ("fps",), "Infinity"),
        ("window=1e400", ("window",), "1e400"),
        ("window=10^5000", ("window",), "1" + "0" * 5000),
        ("quantizer.hi=1e400", ("quantizer", "hi"), "1e400"),
        ("quantizer.lo=NaN", ("quantizer", "lo"), "NaN"),
        ("parents=1e400", ("skeleton", "parents"), "1e400"),
        ("parents[1]=1e400", ("skeleton", "parents", 1), "1e400"),
        ("offsets[0][0]=NaN", ("skeleton", "offsets", 0, 0), "NaN"),
        ("code_seed=-1e400", ("code_seed",), "-1e400"),
    ]:
        raw(name, path, lit)
    mut("parents[1]=5 (cycle)", ("skeleton", "parents", 1), 5)
    mut("parents[0]=0", ("skeleton", "parents", 0), 0)
    mut("parents short", ("skeleton", "parents"), base["skeleton"]["parents"][:-1])
    mut("names duplicate", ("skeleton", "names", 1), base["skeleton"]["names"][0])
    mut("names[0] 100k chars", ("skeleton", "names", 0), "n" * 100_000)
    mut("offsets[0] 4 values", ("skeleton", "offsets", 0), [0, 0, 0, 0])
    mut("offsets[0][1]=1e300", ("skeleton", "offsets", 0, 1), 1e300)
    mut("channels[0] x1000", ("skeleton", "channels", 0), ["Xrotation"] * 1000)
    mut("channels[0] bad name", ("skeleton", "channels", 0), ["Wrotation"])
    mut("skeleton nested 6 deep", ("skeleton", "names"), [[[[[["a"]]]]]] * j)
    for n in (600, 40_000):  # past MAX_JOINTS; 40,000 was the 10.5 s O(J^2) check
        sk = {
            "names": [f"j{i}" for i in range(n)],
            "parents": [-1, *range(n - 1)],
            "offsets": [[0.0, 0.1, 0.0]] * n,
            "channels": [["Xrotation", "Yrotation", "Zrotation"]] * n,
        }
        mut(f"{n} joints", ("skeleton",), sk)
    d = dict(base)
    d["extra"] = 1
    out.append(("extra field", blob_of(json.dumps(d).encode())))
    d = dict(base)
    del d["fps"]
    out.append(("missing field", blob_of(json.dumps(d).encode())))
    for name, text in [
        ("nested 100,000 deep", b"[" * 100_000 + b"]" * 100_000),
        ("nested objects 50,000 deep", b'{"a":' * 50_000 + b"1" + b"}" * 50_000),
        ("top-level list", b"[1, 2, 3]"),
        ("top-level number", b"1e400"),
        ("not JSON", b"\xff\xfe not json at all"),
        ("empty", b""),
        ("zip bomb 64 MB of spaces", b" " * (64 << 20)),
        ("zip bomb 2 MB JSON", b'{"a": "' + b"x" * (2 << 20) + b'"}'),
    ]:
        out.append((name, blob_of(text)))
    # framing that is well formed up to its CRC: bad zlib data, a wrong length, version 2
    for name, body, version, n_delta in [
        ("blob: bad zlib", b"\x78\x9c not deflate data", 1, 0),
        ("blob: length disagrees", zlib.compress(json.dumps(base).encode()), 1, 5),
        ("blob: version 2", zlib.compress(json.dumps(base).encode()), 2, 0),
    ]:
        head = BLOB_HEAD.pack(BLOB_MAGIC, version, len(body) + n_delta) + body
        out.append((name, head + CRC.pack(zlib.crc32(head))))
    return out


def data_packet(
    cfg: StreamConfig,
    session: int,
    seq: int,
    gen: int,
    t16: int,
    value: float,
    n: int | None = None,
) -> bytes:
    """A DATA packet of ``cfg``'s layout for key time ``t16``, every value ``value``
    (float32 keys carry NaN and Inf as they are), valid CRC."""
    lay = cfg.fragment_layout
    n = min(cfg.keys_per_packet, cfg.n_keys) if n is None else n
    keys = np.full((cfg.n_keys, 3), value)
    with np.errstate(all="ignore"):
        raw, _ = pack_values(cfg, keys)
    frags = Fragments(
        np.arange(n, dtype=np.int64),
        t16 & 0xFFFF,
        raw[:n],
        np.zeros((lay.n_offsets, n, lay.redundancy_bytes), dtype=np.uint8),
    )
    return Packet(PacketHeader(PacketType.DATA, session, seq, gen, n), frags.pack()).pack()


def recorded_session(
    cfg: StreamConfig, key: bytes, signed_at: float, seq0: int, frames: int
) -> list[bytes]:
    """What a recording of an earlier keyed session holds: its config and ``frames`` frames
    of packets from sequence number ``seq0`` on (65,400 puts the 16-bit wrap inside), signed
    with the key at ``signed_at`` (wall clock) as that sender did then."""
    enc = StreamEncoder(cfg)
    enc.seq = seq0
    signer = Signer(key, clock=lambda: signed_at)
    keys = cfg.layout.keys_from_motion(load_motion(MOTION, fps=FPS))
    out = [signer.sign(p) for p in enc.config_packets()]
    for t in range(frames):
        out += [signer.sign(p) for p in enc.push(keys[t % len(keys)])]
    return out


@dataclass
class Attack:
    """The attacker thread: a fixed, shuffled plan of kinds, each built at send time from
    what the tap has seen; at most ATTACK_RATE datagrams a second, one flood of FLOOD_COUNT
    at FLOOD_RATE in the middle; it stops by itself at the end of its window."""

    target: tuple[str, int]
    tap: Tap
    cfg: StreamConfig
    key: bytes | None
    start_s: float  # after the first genuine DATA packet
    end_s: float  # after the session's first packet
    early_spoof: bool = False
    only: list[str] = field(default_factory=list)  # kinds containing one of these, if any
    skip: list[str] = field(default_factory=list)  # kinds containing one of these: not sent
    seed: int = 7
    sent: Counter[str] = field(default_factory=Counter)
    errors: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._guarded, daemon=True)

    def _guarded(self) -> None:
        try:
            self._run()
        except Exception as e:  # reported as a failure of the run, never silent
            self.errors.append(f"{type(e).__name__}: {e}")

    def _plan(self) -> list[tuple[str, Callable[[], list[bytes]]]]:
        rng, tap, cfg = self.rng, self.tap, self.cfg
        plan: list[tuple[str, Callable[[], list[bytes]]]] = []

        def live() -> tuple[int, int, int, int]:
            with tap.lock:
                return tap.session or 0, tap.seq, tap.generation, tap.key_time

        self.mutations = config_mutations(cfg)
        for name, blob in self.mutations:  # each for a new session id
            plan.append((f"config mutation ({name})", partial(new_session_config, blob)))
        genuine = cfg.to_bytes()
        other = config_for("simple", load_motion(MOTION, fps=FPS), MTU).to_bytes()
        for _ in range(20):
            plan.append(
                ("config of another session", lambda: config_packets(genuine, secrets.randbits(32)))
            )
            plan.append(
                (
                    "another config for another session",
                    lambda: config_packets(other, secrets.randbits(32)),
                )
            )
            plan.append(
                (
                    "another config for the live session",
                    lambda: config_packets(other, live()[0], live()[1]),
                )
            )

        def spoof(frames_ahead: int, value: float) -> Callable[[], list[bytes]]:
            def build() -> list[bytes]:
                s, seq, gen, t16 = live()
                return [data_packet(cfg, s, seq, gen, t16 + frames_ahead, value)]

            return build

        for ahead in (32_000, 3_000, 300, 120):  # 32,000 frames, 100 s, 10 s, 4 s ahead
            plan += [(f"spoofed DATA, key time +{ahead} frames", spoof(ahead, 0.5))] * 25
        if cfg.quantizer.kind == "float32":
            for v in (float("nan"), float("inf"), float("-inf")):
                for ahead in (0, 15, 30):  # up to 1 s ahead: inside the clock's allowance
                    plan += [(f"spoofed DATA, {v} at key time +{ahead}", spoof(ahead, v))] * 15
        plan += [
            (
                "DATA of other sessions",
                lambda: [data_packet(cfg, secrets.randbits(32), 0, 0, live()[3], 0.5)],
            )
        ] * 200

        def mangled(kind: str) -> Callable[[], list[bytes]]:
            def build() -> list[bytes]:
                p = bytearray(tap.pick(rng))
                if not p:
                    return []
                if kind == "truncated":
                    return [bytes(p[: rng.randrange(0, len(p))])]
                for _ in range(rng.randrange(1, 4)):
                    p[rng.randrange(len(p))] ^= 1 << rng.randrange(8)
                return [bytes(p)]

            return build

        plan += [("truncated genuine packet", mangled("truncated"))] * 200
        plan += [("bit-flipped genuine packet", mangled("flip"))] * 200
        plan += [("random garbage", lambda: [rng.randbytes(rng.randrange(1, 1400))])] * 400
        # replays of what the receiver got: duplicates within the freshness tolerance, and
        # packets recorded more than MAX_AGE_S (2 s) earlier
        plan += [("replay, fresh (< 1 s old)", lambda: [tap.pick(rng, newer_than=1.0)])] * 200
        plan += [("replay, recorded >= 3 s earlier", lambda: [tap.pick(rng, older_than=3.0)])] * 200
        if self.key is not None:
            key = self.key
            earlier = recorded_session(cfg, key, time.time() - 3600, 65_400, 200)
            for p in earlier:
                plan.append(
                    ("replay of an earlier session (16-bit wrap inside)", partial(list, [p]))
                )

            def forged(kind: str) -> Callable[[], list[bytes]]:
                def build() -> list[bytes]:
                    p = bytearray(tap.pick(rng, newer_than=1.0))
                    if not p:
                        return []
                    if kind == "tag":
                        p[-1 - rng.randrange(8)] ^= 0xFF
                    elif kind == "counter":  # the counter changed, the tag left
                        p[-SIGNED_OVERHEAD] ^= 0x01
                    else:  # the timestamp made now, the tag left
                        ms = int(time.time() * 1000).to_bytes(6, "little")
                        p[-SIGNED_OVERHEAD + 6 : -SIGNED_OVERHEAD + 12] = ms
                    return [bytes(p)]

                return build

            plan += [("forged tag", forged("tag"))] * 150
            plan += [("forged counter", forged("counter"))] * 150
            plan += [("forged timestamp", forged("stamp"))] * 150

            def old_sessions(age_s: float) -> Callable[[], list[bytes]]:
                def build() -> list[bytes]:  # one packet each of 20 sessions signed then
                    signer = Signer(key, clock=lambda: time.time() - age_s)
                    _, _, _, t16 = live()
                    return [
                        signer.sign(data_packet(cfg, secrets.randbits(32), 0, 0, t16, 0.5))
                        for _ in range(20)
                    ]

                return build

            plan += [("old sessions, signed 1 h earlier", old_sessions(3600))] * 10
            plan += [("old sessions, signed 3 s earlier", old_sessions(3.0))] * 10
            # recorded 0.5 s before they are replayed: still fresh, so they fill the window
            # table; the fresh replays of the live session that follow must still be refused
            plan += [("other sessions, signed 0.5 s earlier", old_sessions(0.5))] * 10
            plan += [("replay, fresh (< 1 s old)", lambda: [tap.pick(rng, newer_than=1.0)])] * 200
        if self.only:
            plan = [p for p in plan if any(w in p[0] for w in self.only)]
        plan = [p for p in plan if not any(w in p[0] for w in self.skip)]
        rng.shuffle(plan)
        return plan

    def _run(self) -> None:
        plan = self._plan()
        # datagrams of the plan (configs are several segments each), for the pacing
        room = MTU - 13 - 5
        total = sum(-(-len(b) // room) for _, b in self.mutations) + len(plan)
        t0 = time.monotonic()
        # wait (bounded) until the tap has seen the live session and its config ...
        while self.tap.session is None or self.tap.config_hash is None:
            if self.stop.wait(0.01) or time.monotonic() - t0 > READY_S:
                self.errors.append("the tap saw no genuine session")
                return
        if self.tap.config_hash != self.cfg.config_hash:
            self.errors.append("the config the attacker built is not the genuine one")
        begin = time.monotonic()
        if self.early_spoof:
            # between the session's config and its first DATA (3.5 s for `paper`): the
            # decoder has no playout clock yet to range-check a key time against
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for _ in range(5):
                    with self.tap.lock:
                        live = (self.tap.session or 0, self.tap.seq, self.tap.generation)
                    pkt = data_packet(self.cfg, *live, 3000, 0.5)
                    self._send(s, pkt, "spoofed DATA before the first genuine DATA, +3000")
                    self.stop.wait(0.05)
        # ... and its first DATA packet (the decoder's clock is anchored on it)
        while self.tap.first_data is None:
            if self.stop.wait(0.01) or time.monotonic() - t0 > READY_S:
                self.errors.append("the tap saw no genuine DATA")
                return
        if self.stop.wait(self.start_s):
            return
        # the plan spread over the window less the flood's time, at most ATTACK_RATE a second
        length = self.end_s - (time.monotonic() - begin) - FLOOD_COUNT / FLOOD_RATE
        gap = max(1.0 / ATTACK_RATE, length / (1.2 * total))
        flood_at = len(plan) // 2
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.setblocking(False)
            slot = time.monotonic()
            for i, (kind, build) in enumerate(plan):
                if self.stop.is_set() or time.monotonic() - begin > self.end_s:
                    self.sent["(plan items left unsent at the window's end)"] = len(plan) - i
                    break
                if i == flood_at:
                    self._flood(s)
                    slot = time.monotonic()
                for d in build():
                    slot = max(slot + gap, time.monotonic())
                    if self.stop.wait(max(0.0, slot - time.monotonic())):
                        return
                    self._send(s, d, kind)

    def _flood(self, s: socket.socket) -> None:
        t = time.monotonic()
        for i in range(FLOOD_COUNT):
            if self.stop.is_set():
                return
            lag = t + i / FLOOD_RATE - time.monotonic()
            if lag > 0:
                time.sleep(lag)
            self._send(s, self.rng.randbytes(self.rng.randrange(1, 1400)), "flood (garbage)")

    def _send(self, s: socket.socket, data: bytes, kind: str) -> None:
        if not data:
            return
        try:
            s.sendto(data, self.target)
            self.sent[kind.split(" (")[0] if kind.startswith("config mutation") else kind] += 1
        except (BlockingIOError, ConnectionRefusedError):
            self.sent["(send buffer full: not sent)"] += 1


# -- one run ------------------------------------------------------------------------------------
@dataclass
class Result:
    name: str
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    tracebacks: list[str] = field(default_factory=list)
    rss: dict[str, float] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    sent: dict[str, int] = field(default_factory=dict)
    relay: str = ""
    session: int | None = None
    positions: np.ndarray | None = None
    frame_index: np.ndarray | None = None
    bvh: bytes = b""
    errors: list[str] = field(default_factory=list)


def run_once(args: argparse.Namespace, keyed: bool, attacked: bool, out: Path) -> Result:
    name = f"{'keyed' if keyed else 'unkeyed'} {'attacked' if attacked else 'clean'}"
    res = Result(name)
    tmp = out / name.replace(" ", "-")
    tmp.mkdir(parents=True)
    procs = Procs(tmp)
    # the sender fits its config to the room a packet leaves (a keyed one: less the trailer)
    room = MTU - SIGNED_OVERHEAD if keyed else MTU
    cfg = config_for(args.preset, load_motion(MOTION, fps=FPS), room)
    key: bytes | None = None
    key_args: list[str] = []
    if keyed:
        key = secrets.token_hex(32).encode()
        (tmp / "key").write_bytes(key)
        key_args = ["--key", str(tmp / "key")]
    relay_port, recv_port, tap_port = free_udp_port(HOST), free_udp_port(HOST), free_udp_port(HOST)
    tap = Tap(tap_port, keyed)
    attack: Attack | None = None
    n_frames = int(args.seconds * FPS)
    stream_s = args.seconds + cfg.latency_s + 10  # the sender outlasts the receiver's frames
    rss: list[float] = []
    stop_rss = threading.Event()
    try:
        procs.start(
            "recv",
            "recv",
            "--link",
            f"udp://{HOST}:{recv_port}",
            "--frames",
            str(n_frames),
            "--margin-ms",
            str(args.margin_ms),
            "-o",
            str(tmp / "r.bvh"),
            "--positions",
            str(tmp / "r.npz"),
            "--stats-json",
            str(tmp / "s.json"),
            "--quiet",
            "--ready-file",
            str(tmp / "recv.ready"),
            *key_args,
        )
        procs.start(
            "relay",
            "relay",
            "--listen",
            f"udp://{HOST}:{relay_port}",
            "--forward",
            f"udp://{HOST}:{recv_port}",
            "--tap",
            f"udp://{HOST}:{tap_port}",
            "--loss",
            args.loss,
            "--seed",
            str(args.seed),
            "--duration",
            str(stream_s + 30),
            "--ready-file",
            str(tmp / "relay.ready"),
        )
        procs.wait_ready({"recv": tmp / "recv.ready", "relay": tmp / "relay.ready"})
        rx = procs.procs["recv"]

        def watch() -> None:
            while not stop_rss.is_set():
                v = rss_mb(rx.pid)
                if v is not None:
                    rss.append(v)
                stop_rss.wait(RSS_EVERY_S)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        procs.start(
            "send",
            "send",
            MOTION,
            "--link",
            f"udp://{HOST}:{relay_port}",
            "--preset",
            args.preset,
            "--fps",
            str(FPS),
            "--loop",
            "--duration",
            f"{stream_s:.1f}",
            "--quiet",
            *key_args,
        )
        if attacked:
            # from 0.5 s after the first genuine DATA packet to 3 s before the receiver
            # plays its last frame
            end = args.seconds + cfg.latency_s - 3
            only = [w for w in args.only.split(",") if w]
            skip = [w for w in args.skip.split(",") if w]
            attack = Attack(
                (HOST, recv_port), tap, cfg, key, 0.5, end, args.early_spoof, only, skip
            )
            attack.thread.start()
        t0 = time.monotonic()
        limit = stream_s + 30
        last = t0
        while rx.poll() is None and time.monotonic() - t0 < limit:
            time.sleep(0.2)
            if not args.no_progress and time.monotonic() - last >= 10:
                last = time.monotonic()
                sent = sum(attack.sent.values()) if attack else 0
                print(
                    f"  {name}: {last - t0:5.0f} s, tap {tap.n} genuine packets, "
                    f"attack {sent} sent, recv RSS {rss[-1] if rss else 0:.1f} MB",
                    flush=True,
                )
        if rx.poll() is None:
            res.errors.append(f"recv did not finish its {n_frames} frames within {limit:.0f} s")
        res.exit_codes["recv"] = procs.stop("recv")
        res.exit_codes["send"] = procs.stop("send")
        res.exit_codes["relay"] = procs.stop("relay")
    finally:
        stop_rss.set()
        if attack is not None:
            attack.stop.set()
            attack.thread.join(10)
        procs.close()
        tap.close()
    if attack is not None:
        res.sent = dict(attack.sent)
        res.errors += attack.errors
    for n in ("recv", "relay", "send"):
        err = procs.stderr(n)
        if "Traceback" in err:
            res.tracebacks.append(f"{n}:\n{err[err.index('Traceback') :][:3000]}")
        if n == "relay":
            res.relay = err.strip().splitlines()[-1] if err.strip() else ""
        if n == "send":
            for line in err.splitlines():
                if line.startswith("session "):
                    res.session = int(line.split()[1].rstrip(","), 16)
    if rss:
        res.rss = {"start": rss[0], "peak": max(rss), "end": rss[-1]}
    if (tmp / "s.json").exists():
        res.stats = json.loads((tmp / "s.json").read_text())
    if (tmp / "r.npz").exists():
        with np.load(tmp / "r.npz") as d:
            mine = d["session"] == (res.session if res.session is not None else -1)
            res.positions = d["positions"][mine]
            res.frame_index = d["frame_index"][mine]
            res.stats["npz_rows"] = int(len(d["session"]))
            res.stats["npz_other_session_rows"] = int((~mine).sum())
    if (tmp / "r.bvh").exists():
        res.bvh = (tmp / "r.bvh").read_bytes()
    res.stats["bvh_files"] = sorted(p.name for p in tmp.glob("r*.bvh"))
    return res


def compare(clean: Result, att: Result) -> tuple[bool, str]:
    a, b = clean, att
    if a.positions is None or b.positions is None or a.frame_index is None or b.frame_index is None:
        return False, "an npz is missing"
    same_idx = np.array_equal(a.frame_index, b.frame_index)
    same_pos = a.positions.shape == b.positions.shape and np.array_equal(a.positions, b.positions)
    same_bvh = a.bvh == b.bvh and bool(a.bvh)
    if same_idx and same_pos and same_bvh:
        return True, f"identical ({len(a.frame_index)} frames, BVH {len(a.bvh)} bytes)"
    parts = [
        f"frame_index {'equal' if same_idx else 'differs'}",
        f"positions {'equal' if same_pos else 'differ'}",
        f"BVH {'equal' if same_bvh else 'differs'}",
        f"frames {len(a.frame_index)} vs {len(b.frame_index)}",
    ]
    common, ia, ib = np.intersect1d(a.frame_index, b.frame_index, return_indices=True)
    if len(common):
        err = np.linalg.norm(a.positions[ia] - b.positions[ib], axis=-1).max(axis=1) * 1000
        bad = np.flatnonzero(err > 0)
        parts.append(f"{len(bad)} of {len(common)} common frames differ, max {err.max():.3f} mm")
        if len(bad):
            parts.append(f"first differing frames {common[bad[:8]].tolist()}")
    return False, "; ".join(parts)


STAT_KEYS = (
    "frames",
    "deadline_misses",
    "frame_ms_p99",
    "frame_ms_max",
    "packets_received",
    "packets_malformed",
    "packets_rejected",
    "packets_forged",
    "packets_replayed",
    "packets_waiting_config",
    "packets_held_dropped",
    "configs_deferred",
    "sessions",
    "fragments_late",
    "fragments_too_far",
    "rejected_reasons",
    "ended_by",
    "npz_rows",
    "npz_other_session_rows",
    "bvh_files",
)


def report(r: Result) -> None:
    print(f"\n== {r.name}")
    print(f"  exit codes {r.exit_codes}; tracebacks {len(r.tracebacks)}")
    for t in r.tracebacks:
        print("  " + t.replace("\n", "\n  "))
    if r.rss:
        print(
            f"  recv RSS MB: start {r.rss['start']:.1f}, peak {r.rss['peak']:.1f}, "
            f"end {r.rss['end']:.1f} (growth {r.rss['peak'] - r.rss['start']:+.1f})"
        )
    print(f"  {r.relay}")
    print("  recv stats: " + json.dumps({k: r.stats.get(k) for k in STAT_KEYS}))
    if r.sent:
        print(f"  attack datagrams sent: {sum(r.sent.values())}")
        for k, v in sorted(r.sent.items()):
            print(f"    {v:6d}  {k}")
    for e in r.errors:
        print(f"  ERROR: {e}")


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument(
        "--seconds",
        type=float,
        default=60.0,
        help="frames of stream recorded, in seconds at 30 fps (default 60)",
    )
    ap.add_argument("--quick", action="store_true", help="10 s of stream instead")
    ap.add_argument("--modes", default="unkeyed,keyed", help="unkeyed,keyed (default both)")
    ap.add_argument(
        "--preset",
        default="paper",
        help="stream preset (default paper: float32 values, so NaN/Inf spoofs)",
    )
    ap.add_argument("--loss", default="ge:0.1,5", help="the relay's loss spec (default ge:0.1,5)")
    ap.add_argument("--seed", type=int, default=1, help="the relay's loss seed")
    ap.add_argument("--margin-ms", type=float, default=300.0, help="recv playout margin")
    ap.add_argument(
        "--early-spoof",
        action="store_true",
        help="also send 5 spoofed DATA packets (key time +3000 frames) between the session's "
        "config and its first DATA packet (shows the defect in the README's Hardening)",
    )
    ap.add_argument(
        "--only",
        default="",
        metavar="WORDS",
        help="comma-separated: send only the attack kinds whose name contains one (to find "
        "which kind changed the output); the flood is always sent",
    )
    ap.add_argument(
        "--skip", default="", metavar="WORDS", help="comma-separated: kinds not to send"
    )
    ap.add_argument("--keep", metavar="DIR", help="keep the runs' files in DIR")
    ap.add_argument("--no-progress", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    if args.quick:
        args.seconds = 10.0
    if args.seconds < 10:
        ap.error("--seconds: at least 10")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in ("unkeyed", "keyed") for m in modes):
        ap.error("--modes: unkeyed, keyed or both")
    out = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hostile-"))
    out.mkdir(parents=True, exist_ok=True)
    # SIGTERM/SIGHUP end the script like Ctrl-C: every run's finally kills its nodes
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, _interrupt)
    ok = True
    summary: list[str] = []
    try:
        for mode in modes:
            runs = []
            for attacked in (False, True):
                print(
                    f"-- {mode} {'attacked' if attacked else 'clean'}: {args.seconds:g} s "
                    f"of {args.preset} over {args.loss} (seed {args.seed})",
                    flush=True,
                )
                r = run_once(args, mode == "keyed", attacked, out)
                report(r)
                runs.append(r)
            clean, att = runs
            same, how = compare(clean, att)
            checks = {}
            for r in runs:
                checks[f"{r.name}: no crash"] = (
                    all(c == 0 for c in r.exit_codes.values())
                    and not r.tracebacks
                    and not r.errors
                    and r.stats.get("ended_by") == "end"
                )
                misses = r.stats.get("deadline_misses", 10**9)
                g = r.rss["peak"] - r.rss["start"] if r.rss else float("inf")
                if r is clean:  # the baseline: its misses and RSS are reported, not judged
                    print(f"  ({r.name}: {misses} deadline misses, RSS growth {g:.1f} MB)")
                    continue
                checks[f"{r.name}: deadline misses {misses} <= {CRITERIA['max_misses']}"] = (
                    misses <= CRITERIA["max_misses"]
                )
                checks[f"{r.name}: RSS growth {g:.1f} MB <= {CRITERIA['max_rss_growth_mb']:g}"] = (
                    g <= CRITERIA["max_rss_growth_mb"]
                )
            checks[f"{mode}: genuine output vs clean run: {how}"] = same
            print(f"\n== {mode}: criteria")
            for k, v in checks.items():
                print(f"  {'PASS' if v else 'FAIL'}  {k}")
                summary.append(f"{'PASS' if v else 'FAIL'}  {k}")
                ok &= v
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except RuntimeError as e:
        print(f"FAILED: {e}", file=sys.stderr)
        return 1
    finally:
        if not args.keep:
            shutil.rmtree(out, ignore_errors=True)
    print("\n" + "\n".join(summary))
    print("OK" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
