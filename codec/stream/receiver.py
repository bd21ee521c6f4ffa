"""The receive session: everything the render side does between bytes in and frames out.

``StreamReceiver`` takes packets with their arrival time (``handle``) and hands out frames at
their playout deadline (``poll``); the clock is passed in, so the render node drives it with
the wall clock and the simulator with a virtual one. It owns, in order:

1. authentication (an optional verifier hook: tag and anti-replay window);
2. parsing (once per packet, :mod:`codec.wire`);
3. config assembly from the carousel's segments, per session;
4. held data: packets of a session whose config has not arrived yet, replayed once it has
   (never decoded on a guessed config);
5. takes: a session (a sender start) or a new config of it opens a new take with its own
   :class:`~codec.stream.decoder.StreamDecoder`;
6. playout and deadline accounting, and typed statistics (:class:`ReceiverStats`).

It keeps no output frames: callers record what ``poll`` returns (the node writes files,
the simulator scores them), so a day-long take costs no memory here.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from ..errors import AuthError, FragmentError
from ..skeleton import Skeleton
from ..wire import ConfigSegment, Packet, PacketType, extend_seq
from .config import StreamConfig, preset
from .decoder import DecoderStats, OutputFrame, StreamDecoder
from .keys import JointStatus

# -- limits (each bounds memory or work that a peer on the link controls) ---------------------
# Sessions whose first arrival time is remembered (for the take's `first_packet_at`): more
# than any link carries at once; beyond it the oldest is forgotten.
MAX_SESSIONS_SEEN = 64
# Sessions whose data is held while their config is missing: a restart plus a few strays.
# Held data of more sessions is dropped, oldest session first.
MAX_HELD_SESSIONS = 4
# Packets held per session: one carousel period (<= 1 s) of the densest preset at 120 fps
# (~20 packets a frame) is ~2,400 packets.
MAX_HELD_PACKETS = 4096
# Bytes held over all sessions: 4096 full 1200-byte UDP packets are ~4.7 MiB; keep a margin.
MAX_HELD_BYTES = 8 << 20
# Configs being assembled at once (session x config hash); a complete one needs at most 255
# segments, so this bounds assembly to ~16 x 255 x 1.2 kB = 5 MiB.
MAX_PARTIAL_CONFIGS = 16
# Bytes of config segments being assembled, over all partial configs: a complete blob is at
# most ~MAX_CONFIG_JSON (it only shrinks in compression), and a few may be in flight at once.
MAX_ASSEMBLY_BYTES = 4 << 20
# A live session is never displaced: a config of another session (a sender restart, or a
# forged one on an unkeyed link) opens a take only once the current session has sent nothing
# for this long; longer than the carousel period and the link's jitter, shorter than a real
# sender restart. Until then the newcomer's data is held (bounded above).
SESSION_IDLE_S = 1.0
# Takes whose summaries are kept for the statistics (the most recent); `sessions` counts all.
MAX_TAKES_LISTED = 256
# Held data older than this when its config arrives is dropped, not replayed: five carousel
# periods of a slow radio link; it bounds the decoding a late config can set off at once.
MAX_HELD_AGE_S = 10.0
# Decode times kept for the percentiles: the most recent 2^16 frames (36 min at 30 fps);
# the statistics stay O(1) in memory however long the session runs.
MAX_TIMES_KEPT = 1 << 16


class PacketVerifier(Protocol):
    """What :class:`StreamReceiver` needs of an authenticator (:class:`codec.auth.Verifier`)."""

    forged: int
    replayed: int

    def verify(self, data: bytes) -> bytes: ...


@dataclass(frozen=True)
class Take:
    """One session (a sender start) on one config; its frames carry its ``index``."""

    index: int
    session: int
    config: StreamConfig
    started: float  # clock time of the config that opened the take
    first_packet: float  # clock time of the session's first packet


@dataclass
class TakeStats:
    session: str  # hex, as the stats JSON has always shown it
    frames: int = 0
    config_at: float = 0.0
    first_packet_at: float = 0.0
    first_frame_at: float | None = None


@dataclass
class ReceiverStats:
    """What the receiver can see of the stream; ``to_dict`` is the ``--stats-json`` form."""

    frames: int = 0
    deadline_misses: int = 0
    frames_before_config: int = 0
    frame_ms_p50: float = 0.0
    frame_ms_p99: float = 0.0
    frame_ms_max: float = 0.0
    packets_received: int = 0
    packets_malformed: int = 0
    packets_rejected: int = 0
    packets_waiting_config: int = 0
    packets_forged: int = 0
    packets_replayed: int = 0
    packets_held_dropped: int = 0
    configs_deferred: int = 0  # configs of a newcomer while the live session went on
    sessions: int = 0
    packet_loss: float = 0.0  # of the current session, RFC 3550 A.3
    keys_received_share: float = 0.0
    keys_recovered_share: float = 0.0
    fragments_late: int = 0  # of the current take
    fragments_too_far: int = 0  # of the current take: beyond the decoder's ring
    rejected_reasons: dict[str, int] = field(default_factory=dict)  # of the current take
    takes: list[TakeStats] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _SequenceCounter:
    """RFC 3550 A.3 loss estimate of one session: expected = the extended sequence range,
    lost = expected - received. Counts data and config packets alike."""

    def __init__(self, session: int) -> None:
        self.session = session
        self.received = 0
        self._first: int | None = None
        self._last: int | None = None

    def count(self, seq16: int) -> None:
        seq = extend_seq(self._last, seq16)
        self._first = seq if self._first is None else min(self._first, seq)
        self._last = seq if self._last is None else max(self._last, seq)
        self.received += 1

    @property
    def loss(self) -> float:
        if self._first is None or self._last is None:
            return 0.0
        expected = self._last - self._first + 1
        return max(0.0, 1.0 - self.received / expected)


class _ConfigAssembler:
    """Collects CONFIG segments until one config is complete (per session and hash)."""

    def __init__(self) -> None:
        self._parts: OrderedDict[tuple[int, int], dict[int, bytes]] = OrderedDict()
        self._bytes = 0

    def add(self, packet: Packet) -> tuple[int, bytes] | None:
        """``(config hash, blob)`` when the packet completes a config."""
        seg = ConfigSegment.parse(packet)
        key = (packet.session, seg.config_hash)
        parts = self._parts.setdefault(key, {})
        self._bytes += len(seg.data) - len(parts.get(seg.index, b""))
        parts[seg.index] = seg.data
        if len(parts) == seg.count:
            self._forget(key)
            try:
                return seg.config_hash, b"".join(parts[i] for i in range(seg.count))
            except KeyError as err:  # segments of one hash that disagree on the count
                raise FragmentError("config segments disagree on their count") from err
        while len(self._parts) > MAX_PARTIAL_CONFIGS or self._bytes > MAX_ASSEMBLY_BYTES:
            self._forget(next(iter(self._parts)))
        return None

    def _forget(self, key: tuple[int, int]) -> None:
        self._bytes -= sum(map(len, self._parts.pop(key).values()))


class StreamReceiver:
    """The render side's receive session (no I/O; time is passed in).

    Parameters
    ----------
    margin_s : playout margin for network jitter, added to every take's latency
    deadline_ms : a frame decoded slower than this, or output later than this past its
        deadline, counts as a deadline miss
    verifier : with a pre-shared key, checks every packet's tag and replay window before it
        is even parsed; nothing unsigned is accepted
    start_frame : the first frame of every take, when the sender's stream is known to start
        there and the receiver to have listened from the start (a recording, the
        simulator); ``None`` (a node): the start of the block of the first packet
    """

    def __init__(
        self,
        margin_s: float = 0.1,
        deadline_ms: float = 1000 / 30,
        verifier: PacketVerifier | None = None,
        start_frame: int | None = None,
    ) -> None:
        self.margin_s = margin_s
        self.deadline_ms = deadline_ms
        self.start_frame = start_frame
        self._verifier = verifier
        self._assembler = _ConfigAssembler()
        self._decoder: StreamDecoder | None = None
        self._replayed: list[OutputFrame] = []  # decoded while held data was replayed
        self._tail: list[OutputFrame] = []  # a finished take's last frames, not yet handed out
        self._takes: OrderedDict[int, Take] = OrderedDict()  # the most recent, by index
        self._take_stats: OrderedDict[int, TakeStats] = OrderedDict()
        self._n_takes = 0
        self._last_alive = 0.0  # when the current session last sent anything
        self._seq: _SequenceCounter | None = None
        self._first_seen: OrderedDict[int, float] = OrderedDict()
        self._held: OrderedDict[int, list[tuple[Packet, float]]] = OrderedDict()
        self._held_bytes = 0
        self._times = np.zeros(MAX_TIMES_KEPT)
        self._n_times = 0
        self._key_counts = np.zeros(3, dtype=np.int64)  # keys output, received, recovered
        self._stats = ReceiverStats()

    @staticmethod
    def warm_up(skeleton: Skeleton) -> None:
        """Compile (or load from numba's cache) every kernel of the receive path before the
        first packet, for both quantiser kinds and both representations: otherwise the first
        config stalls the loop for the loading (~0.6 s) while its session's packets queue."""
        for name in ("paper", "default", "simple"):
            StreamDecoder(preset(name, skeleton))

    # -- read-only views ----------------------------------------------------------------------
    @property
    def takes(self) -> tuple[Take, ...]:
        """The most recent takes (at most MAX_TAKES_LISTED), oldest first."""
        return tuple(self._takes.values())

    @property
    def take(self) -> Take | None:
        """The current take (the one ``poll`` plays), if any config has arrived."""
        return next(reversed(self._takes.values())) if self._takes else None

    @property
    def frames(self) -> int:
        return self._stats.frames

    @property
    def decoder_stats(self) -> DecoderStats | None:
        return self._decoder.stats if self._decoder is not None else None

    # -- input --------------------------------------------------------------------------------
    def handle(self, data: bytes, now: float) -> None:
        """Take one packet that arrived at ``now``. Never raises on bad input."""
        st = self._stats
        st.packets_received += 1
        if self._verifier is not None:
            try:
                data = self._verifier.verify(data)
            except AuthError:
                st.packets_rejected += 1
                return
        try:
            pkt = Packet.parse(data)
        except FragmentError:
            st.packets_malformed += 1
            return
        if pkt.session not in self._first_seen:
            self._first_seen[pkt.session] = now
            while len(self._first_seen) > MAX_SESSIONS_SEEN:
                self._first_seen.popitem(last=False)
        if self._seq is not None and pkt.session == self._seq.session:
            self._seq.count(pkt.seq)
            self._last_alive = now
        if pkt.kind == PacketType.CONFIG:
            self._handle_config(pkt, now)
        elif self._decoder is None or pkt.session != self._decoder.session_id:
            st.packets_waiting_config += 1
            self._hold(pkt, now)
        elif not self._decoder.push_packet(pkt, now):
            st.packets_rejected += 1

    def _handle_config(self, pkt: Packet, now: float) -> None:
        st = self._stats
        try:
            done = self._assembler.add(pkt)
        except FragmentError:
            st.packets_malformed += 1
            return
        if done is None:
            return
        config_hash, blob = done
        try:
            cfg = StreamConfig.from_bytes(blob)
        except ValueError:  # FragmentError, ConfigError: whatever the blob holds
            st.packets_malformed += 1
            return
        if cfg.config_hash != config_hash:
            st.packets_rejected += 1
            return
        cur = self.take
        if cur is not None and cur.session == pkt.session and cur.config.config_hash == config_hash:
            return  # the carousel repeating the current config
        if cur is not None and now - self._last_alive < SESSION_IDLE_S:
            st.configs_deferred += 1  # the live session goes on; the newcomer's data is held
            return
        try:
            self._new_take(pkt, cfg, now)
        except (ValueError, ArithmeticError):  # building its decoder failed: a bad config
            st.packets_malformed += 1

    def _hold(self, pkt: Packet, now: float) -> None:
        held = self._held.get(pkt.session)
        if held is None:
            held = self._held[pkt.session] = []
            while len(self._held) > MAX_HELD_SESSIONS:
                self._drop_held(next(iter(self._held)))
        size = len(pkt.payload)
        if len(held) >= MAX_HELD_PACKETS or self._held_bytes + size > MAX_HELD_BYTES:
            self._stats.packets_held_dropped += 1
            return
        held.append((pkt, now))
        self._held_bytes += size

    def _take_held(self, session: int) -> list[tuple[Packet, float]]:
        held = self._held.pop(session, [])
        self._held_bytes -= sum(len(p.payload) for p, _ in held)
        return held

    def _drop_held(self, session: int) -> None:
        self._stats.packets_held_dropped += len(self._take_held(session))

    def _new_take(self, pkt: Packet, cfg: StreamConfig, now: float) -> None:
        decoder = StreamDecoder(  # first: a config it cannot build on changes nothing
            cfg,
            session_id=pkt.session,
            margin_s=self.margin_s,
            generation=pkt.generation,
            start_frame=self.start_frame,
        )
        # the previous take's frames up to the last one its sender sent are played out (at
        # once: its sender is gone), not dropped with its decoder
        old = self._decoder
        if old is not None and old.last_frame is not None:
            tail = self._replayed + old.flush(old.last_frame + 1)
            self._account(tail, None)
            self._tail += tail
        first = self._first_seen.get(pkt.session, now)
        take = Take(self._n_takes, pkt.session, cfg, started=now, first_packet=first)
        self._n_takes += 1
        self._takes[take.index] = take
        self._take_stats[take.index] = TakeStats(
            f"{pkt.session:08x}", config_at=now, first_packet_at=first
        )
        while len(self._takes) > MAX_TAKES_LISTED:
            self._takes.popitem(last=False)
            self._take_stats.popitem(last=False)
        self._last_alive = now
        self._replayed = []
        self._decoder = decoder
        if self._seq is None or self._seq.session != pkt.session:
            self._seq = _SequenceCounter(pkt.session)
            self._seq.count(pkt.seq)
        held = self._take_held(pkt.session)
        fresh = [(p, t) for p, t in held if now - t <= MAX_HELD_AGE_S]
        self._stats.packets_held_dropped += len(held) - len(fresh)
        held = fresh
        # replayed on their own timeline, with the frames that fell due in between decoded
        # as they would have been had the config been known (the held data may span more
        # than the decoder's ring); they come out with the next poll, counted apart as
        # frames_before_config
        for p, t in held:
            self._replayed += self._decoder.pop(t, skip_stale=False)
            self._seq.count(p.seq)
            if not self._decoder.push_packet(p, t):
                self._stats.packets_rejected += 1
        # older sessions' data can never be decoded now
        for session in list(self._held):
            self._drop_held(session)

    # -- output -------------------------------------------------------------------------------
    def next_deadline(self) -> float | None:
        """When the next frame is due, on the caller's clock (``None``: nothing scheduled)."""
        dec = self._decoder
        if dec is None or dec.next_out is None:
            return None
        return dec.deadline(dec.next_out)

    def poll(self, now: float) -> list[OutputFrame]:
        """Every frame of the current take whose deadline has passed, in order."""
        if self._decoder is None:
            return []
        frames, self._replayed = self._replayed + self._decoder.pop(now), []
        self._account(frames, now)
        tail, self._tail = self._tail, []
        return tail + frames

    def finish(self, up_to: int) -> list[OutputFrame]:
        """The current take's frames below ``up_to`` regardless of the clock (the end of a
        recording or a simulation: nothing more will arrive)."""
        if self._decoder is None:
            return []
        frames, self._replayed = self._replayed + self._decoder.flush(up_to), []
        self._account(frames, None)
        frames, self._tail = self._tail + frames, []
        return frames

    def _account(self, frames: list[OutputFrame], now: float | None) -> None:
        if not frames or self._decoder is None or self.take is None:
            return
        st, take = self._stats, self.take
        ts = self._take_stats[take.index]
        for f in frames:
            f.take = take.index
            self._times[self._n_times % MAX_TIMES_KEPT] = f.decode_ms
            self._n_times += 1
            self._key_counts += (
                f.key_status.size,
                int(np.count_nonzero(f.key_status == JointStatus.RECEIVED)),
                int(np.count_nonzero(f.key_status == JointStatus.RECOVERED)),
            )
            if now is None:
                continue
            dl = self._decoder.deadline(f.index)
            if dl is None:
                continue
            if dl < take.started:
                # due before its session's config had even arrived: replayed from held data
                # for a complete recording, counted apart from the receiver's own misses
                st.frames_before_config += 1
                continue
            late_ms = (now - dl) * 1e3
            if f.decode_ms > self.deadline_ms or late_ms > self.deadline_ms:
                st.deadline_misses += 1
        if ts.first_frame_at is None and now is not None:
            ts.first_frame_at = now
        ts.frames += len(frames)
        st.frames += len(frames)

    def stats(self) -> ReceiverStats:
        """A snapshot of the statistics (cheap: O(1) in the session's length, but for the
        percentiles over the kept decode times)."""
        st = self._stats
        out = replace(st, takes=[replace(t) for t in self._take_stats.values()])
        n = min(self._n_times, MAX_TIMES_KEPT)
        if n:
            ms = self._times[:n]
            out.frame_ms_p50 = float(np.percentile(ms, 50))
            out.frame_ms_p99 = float(np.percentile(ms, 99))
            out.frame_ms_max = float(ms.max())
        dec = self._decoder
        if dec is not None:
            out.fragments_late = dec.stats.late
            out.fragments_too_far = dec.stats.too_far
            out.rejected_reasons = dict(dec.stats.rejected)
        if self._verifier is not None:
            out.packets_forged = self._verifier.forged
            out.packets_replayed = self._verifier.replayed
        out.sessions = self._n_takes
        out.packet_loss = self._seq.loss if self._seq is not None else 0.0
        total, received, recovered = (int(x) for x in self._key_counts)
        if total:
            out.keys_received_share = received / total
            out.keys_recovered_share = recovered / total
        return out
