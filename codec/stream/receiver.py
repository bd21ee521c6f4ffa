"""The receive session: everything the render side does between bytes in and frames out.

``StreamReceiver`` takes packets with their arrival time (``handle``) and hands out frames at
their playout deadline (``poll``); the clock is passed in, so the render node drives it with
the wall clock and the simulator with a virtual one. It owns, in order:

1. authentication (an optional verifier hook: tag and anti-replay window);
2. parsing (once per packet, :mod:`codec.wire`);
3. config assembly from the carousel's segments, per session;
4. held data: packets of a session whose config has not arrived yet, replayed once it has
   (never decoded on a guessed config);
5. sessions and takes: every live session (a sender start: one performer) is decoded at
   once, each in a take of its own with its own :class:`~codec.stream.decoder.StreamDecoder`,
   up to MAX_LIVE_SESSIONS and MAX_LIVE_KEYS_PER_S of them; a session that goes silent ends
   (its frames up to its sender's last are played out) without touching the others;
6. playout and deadline accounting, and typed statistics (:class:`ReceiverStats`, with a
   :class:`TakeStats` per take).

It keeps no output frames: callers record what ``poll`` returns (the node writes files,
the simulator scores them), so a day-long take costs no memory here.
"""

from __future__ import annotations

from collections import Counter, OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor, Future
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from ..errors import AuthError, FragmentError
from ..skeleton import Skeleton
from ..wire import ConfigSegment, Packet, PacketType, extend_seq
from .config import StreamConfig, preset
from .decoder import DecoderStats, OutputFrame, StreamDecoder, check_margin
from .keys import JointStatus

# -- limits (each bounds memory or work that a peer on the link controls) ---------------------
# Sessions whose first arrival time is remembered (for the take's `first_packet_at`): more
# than any link carries at once; beyond it the oldest is forgotten.
MAX_SESSIONS_SEEN = 64
# Sessions whose data is held while their config is missing: a few performers joining at
# once plus a few strays. Held data of more sessions is dropped, oldest session first.
MAX_HELD_SESSIONS = 8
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
# Sessions decoded at once (performers): a stage rarely has more; each costs a decoder (a
# few MB at most) and its frames' decoding, so a flood of forged sessions on an unkeyed link
# cannot grow either past this. A newcomer beyond it waits, its data held (bounded above).
MAX_LIVE_SESSIONS = 8
# ...and keys decoded per second over the live sessions: the costliest single config the
# limits allow (255 keys at 240 fps, which `bench decode`'s limits case keeps within its
# deadlines), or many ordinary ones (8 performers of 31 keys at 30 fps are 7,440).
MAX_LIVE_KEYS_PER_S = 255 * 240
# A live session is never displaced while it sends: a config of another session of the same
# performer (a sender restart, or a forged one on an unkeyed link) ends the old one only once
# it has sent nothing for this long; a newcomer finding every slot taken takes the slot of a
# session whose last accepted data is this old. Longer than the carousel period and the
# link's jitter, shorter than a real sender restart.
SESSION_IDLE_S = 1.0
# Takes whose summaries are kept for the statistics (the most recent); `sessions` counts all.
MAX_TAKES_LISTED = 256
# Held data older than this when its config arrives is dropped, not replayed: five carousel
# periods of a slow radio link; it bounds the decoding a late config can set off at once.
MAX_HELD_AGE_S = 10.0
# Decode times kept for the percentiles: the most recent 2^16 frames (36 min at 30 fps);
# the statistics stay O(1) in memory however long the session runs.
MAX_TIMES_KEPT = 1 << 16
# ...and per take, for its own figures (the live view's panel): 2 min at 30 fps.
MAX_TIMES_PER_TAKE = 1 << 12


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

    @property
    def performer(self) -> str:
        return self.config.performer


@dataclass
class TakeStats:
    session: str  # hex, as the stats JSON has always shown it
    performer: str = ""
    frames: int = 0
    config_at: float = 0.0
    first_packet_at: float = 0.0
    first_frame_at: float | None = None
    ended_at: float | None = None  # when its session ended (None: live, or the end of input)
    deadline_misses: int = 0
    packet_loss: float = 0.0  # RFC 3550 A.3, of its session
    keys_received_share: float = 0.0
    keys_recovered_share: float = 0.0
    frame_ms_p50: float = 0.0  # of its most recent MAX_TIMES_PER_TAKE frames
    frame_ms_p99: float = 0.0
    latency_s: float = 0.0  # capture to playout: the config's latency plus the margin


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
    live_sessions: int = 0  # sessions being decoded now
    packet_loss: float = 0.0  # of the live sessions together, RFC 3550 A.3
    keys_received_share: float = 0.0
    keys_recovered_share: float = 0.0
    fragments_late: int = 0  # of every take
    fragments_too_far: int = 0  # of every take: beyond the decoder's ring
    # of every take: recovered keys (ML guesses) that a genuine packet, come after the
    # decode, showed wrong: the wrong decodes the receiver can see (each was replaced in the
    # ring; a frame already played was shown wrong)
    keys_corrected: int = 0
    rejected_reasons: dict[str, int] = field(default_factory=dict)  # of every take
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
    def expected(self) -> int:
        if self._first is None or self._last is None:
            return 0
        return self._last - self._first + 1

    @property
    def loss(self) -> float:
        expected = self.expected
        return max(0.0, 1.0 - self.received / expected) if expected else 0.0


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


class _Session:
    """One live session (a sender start, one performer): its take, decoder and figures."""

    def __init__(self, take: Take, decoder: StreamDecoder, stats: TakeStats, now: float) -> None:
        self.take, self.decoder, self.stats = take, decoder, stats
        self.seq = _SequenceCounter(take.session)
        cfg = take.config
        self.load = cfg.n_keys * cfg.fps  # keys to decode per second
        self.own_budget = decoder.recover_budget
        self.own_joint_us = decoder.joint_budget_us
        self.last_data = now  # when its decoder last accepted a data packet (or it opened)
        self.had_data = False
        self.pending: list[OutputFrame] = []  # decoded while its held data was replayed
        self.times = np.zeros(MAX_TIMES_PER_TAKE)
        self.n_times = 0
        self.key_counts = np.zeros(3, dtype=np.int64)  # keys output, received, recovered

    def figures(self) -> TakeStats:
        """Its TakeStats with the figures filled in from the counters."""
        ts = self.stats
        ts.packet_loss = self.seq.loss
        total, received, recovered = (int(x) for x in self.key_counts)
        if total:
            ts.keys_received_share = received / total
            ts.keys_recovered_share = recovered / total
        n = min(self.n_times, MAX_TIMES_PER_TAKE)
        if n:
            ts.frame_ms_p50 = float(np.percentile(self.times[:n], 50))
            ts.frame_ms_p99 = float(np.percentile(self.times[:n], 99))
        return ts


class StreamReceiver:
    """The render side's receive session (no I/O; time is passed in).

    Every live session is decoded at once, each in its own take (several performers on one
    link); frames of all of them come out of ``poll`` in one list, each carrying its take's
    index (:meth:`take_of`).

    Sessions end when they go silent (no data accepted): after ``session_timeout_s``, or,
    without one (a recording, the simulator, where the link may fade for long), once they
    have been silent SESSION_IDLE_S while a newer session of the same performer is live (a
    sender restart). An ending session plays its frames up to its sender's last one at their
    deadlines, then its take is done (:meth:`pop_ended`).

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
    session_timeout_s : a session that sent no data for this long ends (``None``: see above)
    builder : where a new session's decoder is built (its LDPC codes take ~30 ms, which
        would make the other sessions' frames late): an executor whose thread builds it
        while the session's data is held, the take opening at the first ``poll`` after;
        ``None``: at once, in the caller's thread (the simulator: deterministic)
    """

    def __init__(
        self,
        margin_s: float = 0.1,
        deadline_ms: float = 1000 / 30,
        verifier: PacketVerifier | None = None,
        start_frame: int | None = None,
        session_timeout_s: float | None = None,
        builder: Executor | None = None,
    ) -> None:
        self.margin_s = check_margin(margin_s)
        self.deadline_ms = deadline_ms
        self.start_frame = start_frame
        self.session_timeout_s = session_timeout_s
        self._verifier = verifier
        self._builder = builder
        # decoders being built (by session): future, the config's last packet, its load
        self._building: dict[int, tuple[Future[StreamDecoder], Packet, float]] = {}
        self._assembler = _ConfigAssembler()
        self._last_now = 0.0  # the latest clock time handed in
        self._live: OrderedDict[int, _Session] = OrderedDict()  # by session id, oldest first
        self._draining: list[_Session] = []  # ended: playing out up to their sender's last
        self._ended: list[Take] = []  # takes done since the last pop_ended
        self._tail: list[OutputFrame] = []  # frames of sessions finished at once, not yet out
        self._takes: OrderedDict[int, Take] = OrderedDict()  # the most recent, by index
        self._take_stats: OrderedDict[int, TakeStats] = OrderedDict()
        self._n_takes = 0
        self._last_decoder_stats: DecoderStats | None = None
        self._done = DecoderStats()  # ended sessions' rejections, summed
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
        """The newest live take (else the newest take), if any config has arrived."""
        if self._live:
            return next(reversed(self._live.values())).take
        return next(reversed(self._takes.values())) if self._takes else None

    @property
    def live(self) -> tuple[Take, ...]:
        """The takes being decoded now (their sessions live), oldest first."""
        return tuple(s.take for s in self._live.values())

    @property
    def decoders(self) -> tuple[StreamDecoder, ...]:
        """The live sessions' decoders, oldest first (their statistics and stage timers)."""
        return tuple(s.decoder for s in self._live.values())

    def take_of(self, frame: OutputFrame) -> Take:
        """The take a frame that ``poll`` or ``finish`` returned belongs to (a live take is
        found even when MAX_TAKES_LISTED newer ones have pushed it off the list)."""
        take = self._takes.get(frame.take)
        if take is not None:
            return take
        for s in (*self._live.values(), *self._draining):
            if s.take.index == frame.take:
                return s.take
        raise KeyError(f"no take {frame.take}")

    def pop_ended(self) -> list[Take]:
        """Takes whose sessions ended, with all their frames handed out, since the last call."""
        waiting = {f.take for f in self._tail}  # finished at once: out with the next poll
        ended = [t for t in self._ended if t.index not in waiting]
        self._ended = [t for t in self._ended if t.index in waiting]
        return ended

    @property
    def frames(self) -> int:
        return self._stats.frames

    @property
    def decoder_stats(self) -> DecoderStats | None:
        """The newest live session's decoder statistics (else the last one's)."""
        if self._live:
            return next(reversed(self._live.values())).decoder.stats
        return self._last_decoder_stats

    # -- input --------------------------------------------------------------------------------
    def handle(self, data: bytes, now: float) -> None:
        """Take one packet that arrived at ``now``. Never raises on bad input."""
        st = self._stats
        self._last_now = now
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
        s = self._live.get(pkt.session)
        if s is not None:
            s.seq.count(pkt.seq)
        if pkt.kind == PacketType.CONFIG:
            self._handle_config(pkt, now)
        elif s is None:
            st.packets_waiting_config += 1
            self._hold(pkt, now)
        elif s.decoder.push_packet(pkt, now):
            first = not s.had_data
            s.last_data, s.had_data = now, True
            if first:  # (it shares the decode budget from its first data on)
                self._share_budget()
        else:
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
        cur = self._live.get(pkt.session)
        if cur is not None:
            # the carousel repeating it, or another config of a session that sends (forged,
            # on an unkeyed link: a live take is never displaced); a sender that changed its
            # config gets a new take once its old one ends (its data no longer fits)
            if cur.take.config.config_hash != config_hash:
                st.configs_deferred += 1
            return
        if pkt.session in self._building:
            return  # its decoder is being built (the builder's thread)
        if self._victims(cfg.n_keys * cfg.fps, now) is None:
            st.configs_deferred += 1  # every slot taken by a session that sends: it waits, held
            return

        def build() -> StreamDecoder:
            return StreamDecoder(
                cfg,
                session_id=pkt.session,
                margin_s=self.margin_s,
                generation=pkt.generation,
                start_frame=self.start_frame,
            )

        if self._builder is None:
            self._opened(pkt, build, now)
        else:  # off the caller's thread: building a decoder takes ~30 ms (its LDPC codes)
            self._building[pkt.session] = (self._builder.submit(build), pkt, cfg.n_keys * cfg.fps)

    def _opened(self, pkt: Packet, build: Callable[[], StreamDecoder], now: float) -> None:
        """Open the take of ``pkt``'s session on the decoder ``build`` returns, if it builds
        (a config it cannot build on changes nothing) and the limits still allow it."""
        try:
            decoder = build()
        except (ValueError, ArithmeticError):  # building its decoder failed: a bad config
            self._stats.packets_malformed += 1
            return
        cfg = decoder.config
        victims = self._victims(cfg.n_keys * cfg.fps, now, building=False)
        if victims is None:  # taken meanwhile: the carousel tries again
            self._stats.configs_deferred += 1
            return
        for v in victims:
            self._end(v, now)
        self._open(pkt, decoder, now)

    def _open_built(self, now: float) -> None:
        for session, (future, pkt, _) in list(self._building.items()):
            if future.done():
                del self._building[session]
                self._opened(pkt, future.result, now)

    def _victims(self, load: float, now: float, building: bool = True) -> list[_Session] | None:
        """The sessions to end so a newcomer of ``load`` keys a second fits the limits (those
        whose last data is oldest, if at least SESSION_IDLE_S old), or ``None``; with
        ``building``, the decoders being built count as live."""
        live = sorted(self._live.values(), key=lambda s: s.last_data)
        n, total = len(live), sum(s.load for s in live) + load
        if building:
            n += len(self._building)
            total += sum(load for _, _, load in self._building.values())
        out: list[_Session] = []
        for s in live:
            if n < MAX_LIVE_SESSIONS and total <= MAX_LIVE_KEYS_PER_S:
                break
            if now - s.last_data < SESSION_IDLE_S:
                return None
            out.append(s)
            n, total = n - 1, total - s.load
        return out if n < MAX_LIVE_SESSIONS and total <= MAX_LIVE_KEYS_PER_S else None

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

    def _open(self, pkt: Packet, decoder: StreamDecoder, now: float) -> None:
        cfg = decoder.config
        first = self._first_seen.get(pkt.session, now)
        take = Take(self._n_takes, pkt.session, cfg, started=now, first_packet=first)
        self._n_takes += 1
        self._takes[take.index] = take
        ts = TakeStats(
            f"{pkt.session:08x}",
            performer=cfg.performer,
            config_at=now,
            first_packet_at=first,
            latency_s=cfg.latency_s + self.margin_s,
        )
        self._take_stats[take.index] = ts
        while len(self._takes) > MAX_TAKES_LISTED:
            self._takes.popitem(last=False)
            self._take_stats.popitem(last=False)
        s = self._live[pkt.session] = _Session(take, decoder, ts, now)
        self._share_budget()
        s.seq.count(pkt.seq)
        held = self._take_held(pkt.session)
        fresh = [(p, t) for p, t in held if now - t <= MAX_HELD_AGE_S]
        self._stats.packets_held_dropped += len(held) - len(fresh)
        # replayed on their own timeline, with the frames that fell due in between decoded
        # as they would have been had the config been known (the held data may span more
        # than the decoder's ring); they come out with the next poll, counted apart as
        # frames_before_config
        for p, t in fresh:
            s.pending += decoder.pop(t, skip_stale=False)
            s.seq.count(p.seq)
            if decoder.push_packet(p, t):
                s.had_data = True
            else:
                self._stats.packets_rejected += 1
        if s.had_data:
            self._share_budget()

    def _share_budget(self) -> None:
        """The syndrome-decoding budget of a frame period (see ``recover_budget``) is shared
        by the live sessions that have sent data, so several of them cost no more time than
        one (a session of a config alone, which anyone on an unkeyed link can open, takes no
        share: spoofed configs for new sessions had halved the genuine one's, fourteenth
        session, `scripts/hostile.py --quick`)."""
        n = max(1, sum(s.had_data for s in self._live.values()))
        for s in self._live.values():
            s.decoder.recover_budget = max(1, s.own_budget // n)
            s.decoder.joint_budget_us = s.own_joint_us / n

    def _end(self, s: _Session, now: float) -> None:
        """Session ``s`` is done: it plays out up to its sender's last frame, then its take
        ends; at most MAX_LIVE_SESSIONS play out at once (the oldest is finished at once)."""
        del self._live[s.take.session]
        self._share_budget()
        s.stats.ended_at = now
        self._draining.append(s)
        if len(self._draining) > MAX_LIVE_SESSIONS:
            old = self._draining[0]
            # (inside the live loop: bounded, without the early pass)
            self._tail += self._drained(old, self._flush(old, early=False))

    def _flush(self, s: _Session, early: bool = True) -> list[OutputFrame]:
        dec = s.decoder
        last = dec.last_frame
        frames = s.pending + (dec.flush(last + 1, early) if last is not None else [])
        s.pending = []
        self._account(s, frames, None)
        return frames

    def _drained(self, s: _Session, frames: list[OutputFrame]) -> list[OutputFrame]:
        self._draining.remove(s)
        s.figures()
        dec = s.decoder.stats
        self._done.late += dec.late
        self._done.too_far += dec.too_far
        self._done.keys_corrected += dec.keys_corrected
        self._done.rejected.update(dec.rejected)
        self._last_decoder_stats = dec
        self._ended.append(s.take)
        return frames

    def _expire(self, now: float) -> None:
        """End the sessions that went silent (see the class docstring)."""
        live = list(self._live.values())
        for i, s in enumerate(live):
            # before its first data, its config's latency too (a long interleaving window
            # puts the first packet seconds after the config)
            silent = now - s.last_data - (0.0 if s.had_data else s.take.config.latency_s)
            timed_out = self.session_timeout_s is not None and silent >= self.session_timeout_s
            restarted = silent >= SESSION_IDLE_S and any(
                n.take.config.performer == s.take.config.performer and n.had_data
                for n in live[i + 1 :]
            )
            if timed_out or restarted:
                self._end(s, now)

    # -- output -------------------------------------------------------------------------------
    def next_deadline(self) -> float | None:
        """When the next frame is due, on the caller's clock (``None``: nothing scheduled)."""
        due = [
            dl
            for s in (*self._live.values(), *self._draining)
            if s.decoder.next_out is not None
            and (dl := s.decoder.deadline(s.decoder.next_out)) is not None
        ]
        return min(due, default=None)

    def poll(self, now: float) -> list[OutputFrame]:
        """Every frame of every take whose deadline has passed, in order within each take."""
        self._last_now = now
        self._open_built(now)
        out, self._tail = self._tail, []
        for s in list(self._live.values()):
            frames, s.pending = s.pending + s.decoder.pop(now), []
            self._account(s, frames, now)
            out += frames
        for s in list(self._draining):
            dec, last = s.decoder, s.decoder.last_frame
            frames, s.pending = s.pending + (dec.pop(now) if last is not None else []), []
            frames = [f for f in frames if last is not None and f.index <= last]
            self._account(s, frames, now)
            out += frames
            if last is None or dec.next_out is None or dec.next_out > last:
                self._drained(s, [])
        self._expire(now)
        return out

    def finish(self, up_to: int) -> list[OutputFrame]:
        """Every take's frames regardless of the clock (the end of a recording or a
        simulation: nothing more will arrive): the newest live take's below ``up_to``, the
        others' up to their sender's last."""
        for future, _, _ in self._building.values():
            future.exception()  # wait for it: nothing more will arrive
        self._open_built(self._last_now)
        out, self._tail = self._tail, []
        newest = self.take if self._live else None
        for s in [*self._draining, *self._live.values()]:
            if newest is not None and s.take is newest:
                frames, s.pending = s.pending + s.decoder.flush(up_to), []
                self._account(s, frames, None)
            else:
                frames = self._flush(s)
            out += frames
        return out

    def _account(self, s: _Session, frames: list[OutputFrame], now: float | None) -> None:
        if not frames:
            return
        st, take, ts = self._stats, s.take, s.stats
        for f in frames:
            f.take = take.index
            self._times[self._n_times % MAX_TIMES_KEPT] = f.decode_ms
            self._n_times += 1
            s.times[s.n_times % MAX_TIMES_PER_TAKE] = f.decode_ms
            s.n_times += 1
            counts = (
                f.key_status.size,
                int(np.count_nonzero(f.key_status == JointStatus.RECEIVED)),
                int(np.count_nonzero(f.key_status == JointStatus.RECOVERED)),
            )
            self._key_counts += counts
            s.key_counts += counts
            if now is None:
                continue
            dl = s.decoder.deadline(f.index)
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
                ts.deadline_misses += 1
        if ts.first_frame_at is None and now is not None:
            ts.first_frame_at = now
        ts.frames += len(frames)
        st.frames += len(frames)

    def stats(self) -> ReceiverStats:
        """A snapshot of the statistics (cheap: O(1) in the session's length, but for the
        percentiles over the kept decode times)."""
        st = self._stats
        for s in (*self._live.values(), *self._draining):
            s.figures()
        out = replace(st, takes=[replace(t) for t in self._take_stats.values()])
        n = min(self._n_times, MAX_TIMES_KEPT)
        if n:
            ms = self._times[:n]
            out.frame_ms_p50 = float(np.percentile(ms, 50))
            out.frame_ms_p99 = float(np.percentile(ms, 99))
            out.frame_ms_max = float(ms.max())
        late, too_far, rejected = self._done.late, self._done.too_far, Counter(self._done.rejected)
        corrected = self._done.keys_corrected
        for s in (*self._live.values(), *self._draining):
            late += s.decoder.stats.late
            too_far += s.decoder.stats.too_far
            corrected += s.decoder.stats.keys_corrected
            rejected.update(s.decoder.stats.rejected)
        out.fragments_late, out.fragments_too_far = late, too_far
        out.keys_corrected = corrected
        out.rejected_reasons = dict(rejected)
        if self._verifier is not None:
            out.packets_forged = self._verifier.forged
            out.packets_replayed = self._verifier.replayed
        out.sessions = self._n_takes
        out.live_sessions = len(self._live)
        expected = sum(s.seq.expected for s in self._live.values())
        received = sum(s.seq.received for s in self._live.values())
        out.packet_loss = max(0.0, 1.0 - received / expected) if expected else 0.0
        total, got, recovered = (int(x) for x in self._key_counts)
        if total:
            out.keys_received_share = got / total
            out.keys_recovered_share = recovered / total
        return out
