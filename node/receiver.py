"""``mocap-node recv``: the render-side node."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from codec.auth import AuthError, Verifier, load_key
from codec.errors import FragmentError
from codec.formats import write_bvh
from codec.fragment import TYPE_CONFIG, ConfigAssembler, parse_packet
from codec.skeleton import Motion
from codec.stream import JointStatus, OutputFrame, StreamConfig, StreamDecoder
from transports import open_transport

from .common import StatusLine, add_ready_file_arg, positive, write_ready_file


@dataclass
class Take:
    """The frames of one session (a sender start), kept apart from every other take."""

    session: int
    config: StreamConfig
    frames: list[OutputFrame] = field(default_factory=list)
    started: float = 0.0  # clock time of the config that opened the take
    first_frame: float | None = None  # clock time of its first output frame
    first_packet: float | None = None  # clock time of the session's first packet
    n_frames: int = 0


class Receiver:
    """Dispatches packets to the decoder of the current session; one take per session."""

    def __init__(
        self,
        margin_s: float = 0.1,
        deadline_ms: float = 33.3,
        max_frames_kept: int | None = None,
        key: bytes | None = None,
    ) -> None:
        # with a key, nothing unsigned is accepted: every packet passes the tag and the
        # anti-replay window before it is even parsed
        self.verifier = Verifier(key) if key is not None else None
        self.margin_s = margin_s
        self.deadline_ms = deadline_ms
        self.assembler = ConfigAssembler()
        self.decoder: StreamDecoder | None = None
        self.takes: list[Take] = []
        self.packets_received = 0
        self.packets_malformed = 0
        self.packets_rejected = 0
        self.packets_waiting_config = 0
        self.deadline_misses = 0
        self.frames_before_config = 0
        self.frame_ms: list[float] = []
        self.max_frames_kept = max_frames_kept
        self.frames_total = 0
        # data that arrived before its session's config: held (bounded), replayed once the
        # config is known; never decoded on a guessed config
        self._held: dict[int, list[tuple[bytes, float]]] = {}
        self._first_seen: dict[int, float] = {}
        self.held_limit = 4096

    @property
    def take(self) -> Take | None:
        return self.takes[-1] if self.takes else None

    def handle(self, data: bytes, now: float) -> None:
        self.packets_received += 1
        if self.verifier is not None:
            try:
                data = self.verifier.verify(data)
            except AuthError:
                self.packets_rejected += 1
                return
        try:
            pkt = parse_packet(data)
        except FragmentError:
            self.packets_malformed += 1
            return
        if pkt.session not in self._first_seen:
            self._first_seen[pkt.session] = now
            if len(self._first_seen) > 64:
                self._first_seen.pop(next(iter(self._first_seen)))
        if pkt.kind == TYPE_CONFIG:
            try:
                done = self.assembler.add(pkt)
            except FragmentError:
                self.packets_malformed += 1
                return
            if self.decoder is not None and pkt.session == self.decoder.session_id:
                self.decoder.count_sequence(pkt.seq)
            if done is None:
                return
            h, blob = done
            try:
                cfg = StreamConfig.from_bytes(blob)
            except (FragmentError, ValueError):
                self.packets_malformed += 1
                return
            if cfg.config_hash != h:
                self.packets_rejected += 1
                return
            cur = self.take
            if cur is None or cur.session != pkt.session or cur.config.config_hash != h:
                self._new_take(pkt.session, cfg, pkt.generation, now)
            return
        dec = self.decoder
        if dec is None or pkt.session != dec.session_id:
            self.packets_waiting_config += 1
            held = self._held.setdefault(pkt.session, [])
            if len(held) < self.held_limit:
                held.append((data, now))
            if len(self._held) > 4:  # bounded: forget the oldest unknown sessions
                self._held.pop(next(iter(self._held)))
            return
        if not dec.push(data, now):
            self.packets_rejected += 1

    def _new_take(self, session: int, cfg: StreamConfig, generation: int, now: float) -> None:
        self.decoder = StreamDecoder(
            cfg, session_id=session, margin_s=self.margin_s, generation=generation
        )
        self.takes.append(
            Take(session, cfg, started=now, first_packet=self._first_seen.get(session, now))
        )
        for data, t in self._held.pop(session, []):
            self.decoder.push(data, t)
        self._held.clear()  # older sessions' data can never be decoded now

    def poll(self, now: float) -> list[OutputFrame]:
        if self.decoder is None or self.take is None:
            return []
        frames = self.decoder.pop(now)
        for f in frames:
            dl = self.decoder.deadline(f.index) or now
            self.frame_ms.append(f.decode_ms)
            if dl < self.take.started:
                # due before its session's config had even arrived: replayed from held data
                # for a complete recording, counted apart from the receiver's own misses
                self.frames_before_config += 1
                continue
            late_ms = (now - dl) * 1e3
            if f.decode_ms > self.deadline_ms or late_ms > self.deadline_ms:
                self.deadline_misses += 1
        if frames and self.take.first_frame is None:
            self.take.first_frame = now
        self.take.frames.extend(frames)
        self.take.n_frames += len(frames)
        self.frames_total += len(frames)
        if self.max_frames_kept is not None and len(self.take.frames) > self.max_frames_kept:
            del self.take.frames[: len(self.take.frames) - self.max_frames_kept]
        return frames

    def next_deadline(self) -> float | None:
        if self.decoder is None or self.decoder.next_out is None:
            return None
        return self.decoder.deadline(self.decoder.next_out)

    def stats(self) -> dict[str, Any]:
        ms = np.array(self.frame_ms) if self.frame_ms else np.zeros(1)
        d = self.decoder.stats if self.decoder else None
        keys_total = sum(t.config.n_keys * len(t.frames) for t in self.takes)
        rec = sum(
            int(np.sum([f.key_status == JointStatus.RECOVERED for f in t.frames]))
            for t in self.takes
        )
        recv = sum(
            int(np.sum([f.key_status == JointStatus.RECEIVED for f in t.frames]))
            for t in self.takes
        )
        return {
            "frames": self.frames_total,
            "deadline_misses": self.deadline_misses,
            "frames_before_config": self.frames_before_config,
            "frame_ms_p50": float(np.percentile(ms, 50)),
            "frame_ms_p99": float(np.percentile(ms, 99)),
            "frame_ms_max": float(ms.max()),
            "packets_received": self.packets_received,
            "packets_malformed": self.packets_malformed,
            "packets_rejected": self.packets_rejected + (d.packets_rejected if d else 0),
            "packets_waiting_config": self.packets_waiting_config,
            "packets_forged": self.verifier.forged if self.verifier else 0,
            "packets_replayed": self.verifier.replayed if self.verifier else 0,
            "sessions": len(self.takes),
            "packet_loss": d.packet_loss if d else 0.0,
            "keys_received_share": recv / keys_total if keys_total else 0.0,
            "keys_recovered_share": rec / keys_total if keys_total else 0.0,
            "takes": [
                {
                    "session": f"{t.session:08x}",
                    "frames": t.n_frames,
                    "config_at": t.started,
                    "first_packet_at": t.first_packet,
                    "first_frame_at": t.first_frame,
                }
                for t in self.takes
            ],
        }


def write_outputs(takes: list[Take], bvh: str | None, npz: str | None) -> list[str]:
    written = []
    for i, take in enumerate(t for t in takes if t.frames):
        if bvh:
            p = Path(bvh)
            path = p if i == 0 else p.with_name(f"{p.stem}-take{i + 1}{p.suffix}")
            write_bvh(take_motion(take), path)
            written.append(str(path))
    if npz:
        kept = [t for t in takes if t.frames]
        if kept:
            first = kept[0]
            pos = np.concatenate([[f.positions for f in t.frames] for t in kept])
            idx = np.concatenate([[f.index for f in t.frames] for t in kept])
            take_no = np.concatenate([[i] * len(t.frames) for i, t in enumerate(kept)])
            sess = np.concatenate([[t.session] * len(t.frames) for t in kept])
            sk = first.config.skeleton
            np.savez(
                npz,
                positions=pos,
                names=np.array(sk.names),
                parents=np.array(sk.parents, dtype=np.int32),
                fps=np.float64(first.config.fps),
                frame_index=idx.astype(np.int64),
                take=take_no.astype(np.int32),
                session=sess.astype(np.uint32),
            )
            written.append(npz)
    return written


def take_motion(take: Take) -> Motion:
    sk = take.config.skeleton
    rot = np.array([f.rotations for f in take.frames])
    trans = np.broadcast_to(sk.offsets, (len(take.frames), sk.n_joints, 3)).copy()
    trans[:, 0] = np.array([f.root_translation for f in take.frames])
    return Motion(sk, take.config.fps, rot, trans, None, f"session {take.session:08x}")


def add_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "recv",
        help="receive, decode and record a stream (the render-side node)",
        description="Receive a stream: wait for its config (late join works), "
        "decode each frame at its playout deadline, and write BVH and/or joint "
        "positions. A sender restart starts a new take. Ctrl-C writes what it "
        "has and exits 0.",
    )
    p.add_argument("--link", required=True, metavar="URL", help="where to listen (see send --help)")
    p.add_argument("-o", "--output", metavar="OUT.bvh", help="write the decoded motion as BVH")
    p.add_argument("--positions", metavar="OUT.npz", help="write joint positions (as convert does)")
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--frames", type=positive(int), metavar="N", help="stop after N frames")
    stop.add_argument("--duration", type=positive(), metavar="S", help="stop after S seconds")
    p.add_argument("--stats-json", metavar="FILE", help="write the receiver's statistics")
    p.add_argument(
        "--deadline-ms",
        type=positive(),
        default=1000 / 30,
        help="per-frame time budget; later frames count as misses (default 33.3)",
    )
    p.add_argument(
        "--margin-ms",
        type=float,
        default=100.0,
        help="playout margin for network jitter (default 100)",
    )
    p.add_argument(
        "--key",
        metavar="FILE",
        help="accept only packets signed with this pre-shared key (HMAC-SHA256)",
    )
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_ready_file_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    key = load_key(args.key) if args.key else None
    link = open_transport(args.link, "recv")
    write_ready_file(args.ready_file, args.link)
    rx = Receiver(margin_s=args.margin_ms / 1000.0, deadline_ms=args.deadline_ms, key=key)
    status = StatusLine(enabled=False if args.quiet else None)
    start = time.monotonic()
    first_frame_at: float | None = None
    try:
        while True:
            now = time.monotonic()
            if args.duration is not None and now - start >= args.duration:
                break
            if args.frames is not None and rx.frames_total >= args.frames:
                break
            nd = rx.next_deadline()
            wait = 0.05 if nd is None else min(0.05, max(0.0, nd - now))
            pkt = link.recv(wait)
            now = time.monotonic()
            if pkt is not None:
                rx.handle(pkt, now)
                # drain what is queued without blocking
                while (pkt := link.recv(0)) is not None:
                    rx.handle(pkt, time.monotonic())
            if rx.poll(time.monotonic()) and first_frame_at is None:
                first_frame_at = time.monotonic()
            if args.frames is not None and rx.take is not None:
                over = rx.frames_total - args.frames
                if over > 0:
                    del rx.take.frames[len(rx.take.frames) - over :]
                    rx.take.n_frames -= over
                    rx.frames_total = args.frames
            # the status walks every kept frame: build it only when it will be drawn
            st = rx.stats() if status.due() else {}
            if st:
                d = rx.decoder.stats if rx.decoder else None
                loss = 100.0 * (1 - st["keys_received_share"]) if st["frames"] else 0.0
                status.show(
                    f"frames {st['frames']}  loss {loss:.1f}%"
                    f"  ldpc {100 * st['keys_recovered_share']:.1f}%"
                    f"  decode p50 {st['frame_ms_p50']:.2f} p99 {st['frame_ms_p99']:.2f} ms"
                    f"  misses {st['deadline_misses']}  takes {st['sessions']}"
                    + (f"  late {d.late}" if d else "")
                )
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
    status.done()
    written = write_outputs(rx.takes, args.output, args.positions)
    st = rx.stats()
    st["malformed_reasons"] = dict(link.stats.malformed)
    st["started_at"] = start  # time.monotonic() values: comparable across processes
    st["first_frame_s"] = None if first_frame_at is None else first_frame_at - start
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(st, indent=2))
    print(
        f"received {st['frames']} frames in {st['sessions']} take(s); deadline misses "
        f"{st['deadline_misses']}; decode p99 {st['frame_ms_p99']:.2f} ms"
        + (f"; wrote {', '.join(written)}" if written else ""),
        file=sys.stderr,
    )
    return 0
