"""What a run could have been, and what it got wrong: the genie bound and wrong decodes.

* The genie bound of a preset's schedule: on the same loss pattern, a key is restored
  exactly whenever any packet carrying it or its redundancy (a syndrome or a copy, at any
  offset) arrived; the rest is interpolated as the decoder does. No syndrome decoder is
  involved: the recorded pattern says which packets arrived, the schedule says which
  (frame, key group) each carried or protected, and the copy stream on the same schedule
  (same delay, so the same look-ahead) delivers exactly the restored groups, without
  redundancy, to the nodes' own decoder, whose interpolation is the real one. Each
  restored group reaches it when the first packet that restores it came (never before its
  own data packet's send tick), so the genie is causal: a trailing copy is its own genie.
  Until the fifteenth session it came at its data packet's send tick, which for trailing
  redundancy knew a frame up to |D_L| ticks before any packet carrying it was in (the
  `live-copy` stream decoded to 2.46 mm on 07_05 at 30 %/5, seed 1, its genie then 1.65).
  For ``fec`` (an MDS erasure code: a group is rebuilt exactly when enough of it arrives)
  and the strategies without redundancy, the run is its own genie.
* The bound of a preset's delay (``span``): a whole frame is restored whenever any packet
  came between its capture and its playout, whatever the schedule put in it.
* ``wrong_share``: keys the decoder accepted as recovered that are not the truth the
  encoder sent (after quantisation), over all recovered keys.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from codec.skeleton import Motion, positions
from codec.stream import JointStatus, StreamConfig
from codec.wire import PACKET_OVERHEAD, Fragments, LeadIn, Packet, PacketHeader, PacketType

from .channel import LossModel, TraceReplay

if TYPE_CHECKING:
    from .experiment import StreamRun

FloatArray = NDArray[np.float64]


class Recorder(LossModel):
    """A loss model that remembers its decisions, to replay them on the genie's stream."""

    def __init__(self, inner: LossModel) -> None:
        self.inner = inner
        self.decisions: list[bool] = []

    def lost(self) -> bool:
        v = self.inner.lost()
        self.decisions.append(v)
        return v

    def lost_at(self, t: float) -> bool:
        v = self.inner.lost_at(t)
        self.decisions.append(v)
        return v

    @property
    def expected_loss(self) -> float:
        return self.inner.expected_loss

    def replay(self) -> TraceReplay | None:
        if not self.decisions:
            return None
        return TraceReplay(np.array(self.decisions, dtype=bool), "recorded loss pattern")


def genie_config(config: StreamConfig) -> StreamConfig | None:
    """The copy stream whose decoder, fed the restored key groups only, plays the genie of
    ``config``'s schedule (``None``: the strategy is its own genie): the same quantisers,
    interleaver, offsets (so the same delay and look-ahead) and keys per packet, so each of
    its packets carries the keys of one packet of ``config``."""
    if config.strategy not in ("ildpc", "duplicate"):
        return None
    per = config.keys_per_packet
    g = config.replace(strategy="duplicate", syndrome_code="ldpc", name=f"{config.name}-genie")
    return g.replace(max_packet_size=PACKET_OVERHEAD + per * g.fragment_size)


def _check_count(packets: list[list[bytes]], decisions: list[bool]) -> list[int]:
    """Each packet's tick, once the genie's copy of the stream sends as many as the run."""
    ticks = [i for i, tick in enumerate(packets) for _ in tick]
    if len(ticks) != len(decisions):
        raise AssertionError(
            f"the genie's copy of the stream has {len(ticks)} packets, the run sent "
            f"{len(decisions)}: the loss pattern would hit other keys"
        )
    return ticks


def _restored(
    g: StreamConfig, packets: list[list[bytes]], decisions: list[bool]
) -> dict[tuple[int, int], int]:
    """The (frame, key group) pairs some arriving packet carried or protected, each with
    the tick of the first such packet."""
    per = g.keys_per_packet
    out: dict[tuple[int, int], int] = {}
    flat = [p for tick in packets for p in tick]
    for tick, p, lost in zip(_check_count(packets, decisions), flat, decisions):
        if lost:
            continue
        pkt = Packet.parse(p)
        if pkt.kind == PacketType.LEAD_IN:  # frame -j before the stream: redundancy only
            h = pkt.header
            lead = LeadIn.parse(pkt.payload, h.count, g.fragment_layout, h.absent)
            # (trailing offsets: a frame after the stream's end, its key time the frame's)
            t = lead.key_time if g.trail else -lead.key_time
            grp = lead.first // per
        else:
            t = int.from_bytes(pkt.payload[1:3], "little")  # key time: frame < 2^16 here
            grp = pkt.payload[0] // per
            out.setdefault((t, grp), tick)
        for i, d in enumerate(g.offsets):
            if not pkt.header.absent >> i & 1:
                out.setdefault((t + d, grp), tick)
    return out


def _restored_in_span(
    g: StreamConfig, packets: list[list[bytes]], decisions: list[bool], n_frames: int
) -> dict[tuple[int, int], int]:
    """Every key group of frame ``t`` whenever any packet at all was sent and arrived in
    ticks ``t .. t + L - 1`` (L = ``g.latency_frames``: a packet sent before frame ``t``
    was captured cannot carry it, and the delay model gives the last packet of a frame one
    period to arrive, so no config sends its data or redundancy after that), whatever
    it carried, with the first such tick: the bound of every scheme with that delay and
    these packets' loss."""
    came = np.zeros(len(packets) + g.latency_frames, dtype=bool)
    for i, lost in zip(_check_count(packets, decisions), decisions):
        came[i] |= not lost
    ticks = np.flatnonzero(came)
    groups = -(-g.n_keys // g.keys_per_packet)
    out: dict[tuple[int, int], int] = {}
    for t in range(n_frames):
        j = int(np.searchsorted(ticks, t))  # the first tick from t on with a packet in
        if j < len(ticks) and ticks[j] < t + g.latency_frames:
            out.update(((t, grp), int(ticks[j])) for grp in range(groups))
    return out


def genie_mpjpe(
    motion: Motion,
    config: StreamConfig,
    recorder: Recorder,
    run: StreamRun,
    span: bool = False,
    causal: bool = True,
) -> float:
    """MPJPE (mm) of the genie of ``config``'s schedule on the loss pattern ``recorder``
    saw while ``run`` streamed ``motion``: a key group of a frame is restored whenever a
    packet carrying it or its redundancy arrived; the copy stream on the same schedule
    delivers exactly those groups (each packet of a restored group arrives with its
    redundancy flagged absent, every other packet is lost) to the nodes' own decoder, which
    interpolates the rest, each restored key from when the first packet that restored it
    came (never before its own data packet's send tick) on.

    ``span``: the bound of the preset's delay instead of its schedule: a whole frame is
    restored whenever any packet came in the ticks between its capture and its playout
    (``_restored_in_span``). For a schedule that sends a frame's data at its capture
    (``live-copy``) it is what any scheme with this delay, these packets and this loss
    could give; a frame is known no earlier than its data packet's send tick, so for a
    leading or interleaved schedule it is a little pessimistic. NaN for the
    strategies without redundancy (``fec`` among them), whose packets carry no copy
    stream to play it.

    ``causal`` off: each restored group comes at its data packet's send tick, as before
    the fifteenth session (it knows a frame a trailing copy restores up to |D_L| ticks
    before the copy came, too early to be a bound on a real decoder)."""
    from codec.stream import StreamEncoder, StreamReceiver

    from .experiment import evaluate
    from .metrics import position_metrics

    g = genie_config(config)
    decisions = recorder.decisions
    if g is None and span:  # (no copy stream to play it: the class's copy preset gives it)
        return float("nan")
    if g is None or not decisions:
        return evaluate(run, motion).mpjpe_mm
    if motion.n_frames + 2 * g.window + g.lead + g.trail >= 1 << 16:
        raise ValueError("the genie reads key times as frame numbers: clip too long")
    keys = g.layout.keys_from_motion(motion)
    enc = StreamEncoder(g, session_id=1)
    ticks = [enc.push(keys[t]) for t in range(motion.n_frames)] + enc.flush_ticks()
    restored = (
        _restored_in_span(g, ticks, decisions, motion.n_frames)
        if span
        else _restored(g, ticks, decisions)
    )
    rx = StreamReceiver(margin_s=0.0, start_frame=0)
    for p in enc.config_packets():
        rx.handle(p, 0.0)
    for dec in rx.decoders:  # (its slots flagged absent say nothing of the stream's end)
        dec.infer_end = False
        if causal:  # its first packet may come up to L - 1 ticks after it was sent
            dec.max_early_s = max(dec.max_early_s, (g.latency_frames + 1) / g.fps)
    none = (1 << len(g.offsets)) - 1
    per = g.keys_per_packet
    out = []
    due: dict[int, list[bytes]] = {}  # tick -> the bare packets that come then
    # the run's decoder plays nothing before its first DATA packet came, then the frames
    # overdue by then at once, knowing what came so far; the genie's starts there too (it
    # had played those frames on time, and the run beat it: 07_05 at 10 %/100 ms, seed 9,
    # `live` 3.95 mm against a genie of 5.43, the fifteenth session's review)
    kinds = [Packet.parse(p).kind for tick in ticks for p in tick]
    start = next(
        (i for i, k, lost in zip(_check_count(ticks, decisions), kinds, decisions)
         if k == PacketType.DATA and not lost),
        len(ticks),
    )  # fmt: skip
    for i, tick in enumerate(ticks):
        now = i / g.fps
        for p in tick:
            pkt = Packet.parse(p)
            if pkt.kind != PacketType.DATA:  # lead-in: what it protects comes as DATA
                continue
            first = restored.get(
                (int.from_bytes(pkt.payload[1:3], "little"), pkt.payload[0] // per)
            )
            if first is not None:
                h = pkt.header
                f = Fragments.parse(pkt.payload, h.count, g.fragment_layout, h.absent)
                bare = PacketHeader(h.kind, h.session, h.seq, h.generation, h.count, none)
                payload = Fragments(f.key_ids, f.key_time, f.values, f.redundancy, none).pack()
                due.setdefault(max(first, i) if causal else i, []).append(
                    Packet(bare, payload).pack()
                )
        for p in due.pop(i, []):
            rx.handle(p, now)
        if i >= start:
            out += rx.poll(now)
    out += rx.finish(motion.n_frames)
    idx = np.array([o.index for o in out], dtype=np.int64)
    pos = np.array([o.positions for o in out]).reshape(len(out), -1, 3)
    return position_metrics(pos, positions(motion)[idx])[0]


def expected_keys(config: StreamConfig, truth: FloatArray) -> FloatArray:
    """The key values the encoder sent (``truth`` after quantisation), ``(F, K, 3)``."""
    rot = config.layout.is_rotation()
    exp = truth.copy()
    exp[:, ~rot] = config.quantizer.round_trip(truth[:, ~rot])
    exp[:, rot] = config.angle_quantizer.round_trip(truth[:, rot])
    return exp


def wrong_share(run: StreamRun, motion: Motion) -> float:
    """Recovered keys that are not exactly what was sent, over recovered keys (0 if none)."""
    rec = run.key_status == JointStatus.RECOVERED
    n = int(rec.sum())
    if not n:
        return 0.0
    truth = run.config.layout.keys_from_motion(motion)[run.frame_index]
    exact = np.all(run.keys == expected_keys(run.config, truth), axis=-1)
    return float((rec & ~exact).sum() / n)
