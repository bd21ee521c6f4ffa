"""A take ends at its sender's last frame: the packets of a stream's last frames say where
it ends (slots flagged absent for frames after it, and trailing lead-outs), so the
receiver does not coast on with invented frames until the session falls silent (it played
86-146 frames past a 300-frame walk before, for every preset with redundancy). The fec
baselines have no offsets: the parity of their last block carries its frame count instead
(codec.wire; they played 12-145 frames past the end before)."""

from __future__ import annotations

import numpy as np
import pytest

from codec.errors import FragmentError
from codec.skeleton import Motion
from codec.stream import StreamConfig, StreamEncoder, StreamReceiver, preset
from codec.wire import LeadIn, Packet, PacketHeader, PacketType
from sim.synth import builtin_motion
from tests.codec import LEADING_RC

WALK = builtin_motion("walk", 30.0, 10.0)


def _ticks(cfg: StreamConfig, motion: Motion = WALK) -> list[list[bytes]]:
    enc = StreamEncoder(cfg, session_id=7)
    keys = cfg.layout.keys_from_motion(motion)
    ticks = [enc.config_packets() + enc.push(keys[t]) for t in range(motion.n_frames)]
    return ticks + enc.flush_ticks() + [enc.config_packets()]


def _play(cfg: StreamConfig, ticks: list[list[bytes]]) -> list[int]:
    """Every packet at its send tick, then the clock on until the session has timed out:
    the indices of the frames played."""
    rx = StreamReceiver(margin_s=0.1, session_timeout_s=5.0)
    out = []
    for t in range(len(ticks) + 12 * round(cfg.fps)):
        now = t / cfg.fps
        for p in ticks[t] if t < len(ticks) else []:
            rx.handle(p, now)
        out += [f.index for f in rx.poll(now)]
    assert len(rx.pop_ended()) == 1
    return out


@pytest.mark.parametrize(
    "name",
    [
        "default",
        "leading",
        "interactive",
        "live",
        "paper",
        "default-copy",
        "default-fec",
        "interactive-fec",
        "live-fec",
    ],
)
def test_a_take_plays_to_its_sender_s_last_frame_and_no_further(name: str) -> None:
    cfg = (
        preset("default", WALK.skeleton, **LEADING_RC)
        if name == "leading"
        else preset(name, WALK.skeleton)
    )
    assert _play(cfg, _ticks(cfg)) == list(range(WALK.n_frames))


def test_a_spoofed_end_does_not_cut_the_stream_short() -> None:
    """A packet that claims the stream ends mid-way (a lead-out, CRC valid, unsigned) must
    fit the clock, so it can claim no end before the frames about to be sent: frame 118 at
    tick 152 (sent at 153; frames up to 117 were out by then). It holds only frames no keys
    have reached, the keys of frame 118 prove it wrong a tick later, long before it plays,
    and every frame plays."""
    cfg = preset("default", WALK.skeleton)
    ticks = _ticks(cfg)
    red = np.zeros((len(cfg.offsets), 4, cfg.redundancy_bytes), dtype=np.uint8)
    head = PacketHeader(PacketType.LEAD_IN, 7, 60000, 0, 4, 0)
    spoof = Packet(head, LeadIn(118, 0, red, 0).pack()).pack()
    assert cfg.schedule.tick_of(118) == 153
    rx = StreamReceiver(margin_s=0.1, session_timeout_s=5.0)
    out, claimed = [], {}
    for t in range(len(ticks) + 12 * round(cfg.fps)):
        now = t / cfg.fps
        for p in (ticks[t] if t < len(ticks) else []) + ([spoof] if t == 152 else []):
            rx.handle(p, now)
        if rx.decoders:
            claimed[t] = rx.decoders[0].stream_end
        out += [f.index for f in rx.poll(now)]
    assert claimed[152] == 118 and claimed[153] is None  # (taken, then proved wrong)
    assert out == list(range(WALK.n_frames))


def test_without_the_lead_outs_the_take_ends_where_its_packets_did() -> None:
    """The lead-outs lost, the session falls silent after its last DATA packet, while its
    frames are still seconds from playing (10 s of delay), and it then plays out to the
    newest frame a packet carried: the same take."""
    cfg = preset("default", WALK.skeleton)
    ticks = [
        [p for p in t if Packet.parse(p).kind != PacketType.LEAD_IN] if i >= WALK.n_frames else t
        for i, t in enumerate(_ticks(cfg))
    ]
    assert _play(cfg, ticks) == list(range(WALK.n_frames))


# the fourteenth session's second review: three ways the end was misread, each mended
def test_after_a_clock_spoof_before_the_stream_the_take_still_ends_at_its_last_frame() -> None:
    """A spoofed DATA packet of frame 3000 before the genuine stream sets the clock; the
    genuine stream re-anchors it (test_hostile_packets), and the end the spoof's keys had
    put out of reach (no end below the newest keys is taken) is taken again: _reanchor
    forgets them (the review found the take coasting on to frame 440)."""
    from tests.codec.test_hostile_packets import ZERO, _spoof

    cfg = preset("interactive", WALK.skeleton)
    ticks = _ticks(cfg)
    rx = StreamReceiver(margin_s=0.2, session_timeout_s=5.0)
    for p in ticks[0]:
        rx.handle(p, 0.0)
    rx.handle(_spoof(cfg, 7, 3000, ZERO), 0.0)
    out = []
    for t in range(len(ticks) + 12 * round(cfg.fps)):
        now = t / cfg.fps
        for p in ticks[t] if 0 < t < len(ticks) else []:
            rx.handle(p, now)
        out += [f.index for f in rx.poll(now)]
    assert rx.decoder_stats is not None and rx.decoder_stats.reanchored == 1
    assert out == list(range(WALK.n_frames)), (len(out), out[-1])


def test_one_spoof_during_an_outage_does_not_freeze_the_playout() -> None:
    """`live` (leading 1, 2, 3): during a 1 s outage of the genuine link, one CRC-valid
    unsigned DATA packet of an already-sent frame t = N - 2 (N the newest frame received)
    flags offset 3 absent, which would make stream_end N + 1 and hold the playout there
    until genuine data returned, then play the held frames in one late burst (the review's
    finding). No end is taken from a packet the sender's schedule sent before the newest
    keys, so the playout coasts through the outage one frame a period, as without the
    spoof."""
    cfg = preset("live", WALK.skeleton)
    ticks = _ticks(cfg)
    outage = range(100, 130)

    def run(spoof: bool) -> tuple[list[int], int, int]:
        rx = StreamReceiver(margin_s=0.1)
        out, most = [], 0
        for t in range(WALK.n_frames):
            now = t / cfg.fps
            for p in ticks[t] if t not in outage else []:
                rx.handle(p, now)
            if spoof and t == outage[0] + 1:
                n = rx.decoders[0].last_frame
                assert n is not None
                rx.handle(_absent_spoof(cfg, n - 2, absent=0b100), now)
            got = [f.index for f in rx.poll(now)]
            most = max(most, len(got))
            out += got
        return out, most, rx.stats().deadline_misses

    clean, most_clean, miss_clean = run(False)
    out, most, miss = run(True)
    assert out == clean
    assert most <= most_clean, (most, most_clean)
    assert miss == miss_clean, (miss, miss_clean)


def _absent_spoof(cfg, frame: int, absent: int) -> bytes:  # type: ignore[no-untyped-def]
    """A DATA packet any host on an unkeyed link could forge (right CRC, live session id 7),
    with the slots of ``absent`` left out."""
    from codec.stream.encoder import pack_values
    from codec.wire import Fragments

    n = min(cfg.keys_per_packet, cfg.n_keys)
    frags = Fragments(
        np.arange(n, dtype=np.int64),
        frame,
        pack_values(cfg, np.zeros((cfg.n_keys, 3)))[0][:n],
        np.zeros((len(cfg.offsets), n, cfg.redundancy_bytes), dtype=np.uint8),
        absent,
    )
    return Packet(PacketHeader(PacketType.DATA, 7, 0, 0, n, absent), frags.pack()).pack()


def test_a_clean_end_counts_no_frames_skipped() -> None:
    """pop's catch-up (skip_stale) ran before its stream_end check: once a take's clock was
    MAX_CATCH_UP_S past stream_end it moved next_out on at every poll, counting frames the
    sender never had in DecoderStats.frames_skipped (57-116 for a 300-frame walk)."""
    cfg = preset("default", WALK.skeleton)
    seen = []
    real = StreamReceiver.pop_ended

    def spy(self):
        seen.append(self.decoder_stats)
        return real(self)

    StreamReceiver.pop_ended = spy  # type: ignore[method-assign]
    try:
        assert _play(cfg, _ticks(cfg)) == list(range(WALK.n_frames))
    finally:
        StreamReceiver.pop_ended = real  # type: ignore[method-assign]
    assert seen[-1] is not None and seen[-1].frames_skipped == 0, seen[-1].frames_skipped


def test_a_fec_stream_s_last_block_says_how_many_of_its_frames_were_captured() -> None:
    """Only the last block's parity carries a count (its frames: the stream's end), and a
    count over the block's frames is refused as malformed."""
    from codec.stream.fec import FecReceiver

    cfg = preset("interactive-fec", WALK.skeleton)
    w = cfg.schedule.window
    cut = builtin_motion("walk", 30.0, 9.9)
    assert cut.n_frames % w  # (the last block is cut short)
    fec = [Packet.parse(p) for tick in _ticks(cfg, cut) for p in tick]
    fec = [p for p in fec if p.kind == PacketType.FEC]
    counted = {p.header.count for p in fec if p.header.count}
    assert counted == {cut.n_frames % w}
    rx = FecReceiver(cfg)
    last = next(p for p in fec if p.header.count)
    assert rx.check_parity(last).block_time == cut.n_frames - cut.n_frames % w
    assert _play(cfg, _ticks(cfg, cut)) == list(range(cut.n_frames))
    h = last.header
    forged = Packet(PacketHeader(h.kind, h.session, h.seq, h.generation, w + 1, 0), last.payload)
    with pytest.raises(FragmentError, match="over its"):
        rx.check_parity(Packet.parse(forged.pack()))


def test_a_spoofed_fec_end_does_not_cut_the_stream_short() -> None:
    """A forged count on a parity share of the block in flight (block 135, at tick 150,
    when frames up to 146 had keys): its claim, the end after frame 146, is taken, and
    the keys of frame 147 a few ticks later prove it wrong before it plays; one claiming
    an end before frames whose keys came is not taken at all. Every frame plays."""
    from codec.stream.fec import FecReceiver

    cfg = preset("interactive-fec", WALK.skeleton)
    ticks = _ticks(cfg)
    fec = [Packet.parse(p) for p in ticks[150] if Packet.parse(p).kind == PacketType.FEC]
    share = FecReceiver(cfg).check_parity(fec[0])
    # (a mark is checked as sent with its block's last packets: tick 163, not yet due)
    assert share.block_time == 135 and FecReceiver(cfg).last_tick(135) == 163
    h = fec[0].header

    def forged(count: int) -> bytes:
        head = PacketHeader(h.kind, h.session, 60000 + count, h.generation, count, 0)
        return Packet(head, fec[0].payload).pack()

    rx = StreamReceiver(margin_s=0.1, session_timeout_s=5.0)
    out, claimed = [], {}
    for t in range(len(ticks) + 12 * round(cfg.fps)):
        now = t / cfg.fps
        extra = [forged(1), forged(12)] if t == 150 else []
        for p in (ticks[t] if t < len(ticks) else []) + extra:
            rx.handle(p, now)
        if rx.decoders:
            claimed[t] = rx.decoders[0].stream_end
        out += [f.index for f in rx.poll(now)]
    assert claimed[150] == 147  # (the count of 1, an end at 136, was not taken)
    assert claimed[160] is None
    assert out == list(range(WALK.n_frames))


@pytest.mark.parametrize(
    ("name", "fps", "seconds", "over"),
    [
        ("live-fec", 30.0, 10.0, {"fec_parity": 50}),  # one share a block, at its first tick
        ("live-fec", 30.0, 10.0, {"window": 1}),  # every block's parity with its one frame
        ("live-fec", 30.0, 9.9, {"window": 1}),
        ("default-fec", 60.0, 10.0, {}),  # a 300-frame last block: the mark's high byte
        ("default-fec", 60.0, 9.9, {}),  # 294 frames of it
    ],
)
def test_every_fec_stream_marks_its_end(
    name: str, fps: float, seconds: float, over: dict[str, object]
) -> None:
    """The review's misses: a stream that ends with a block had sent that block's first
    parity with its last frame, before it knew it was the last, and with one frame a block
    (or one share a block) no marked share went out at all; a count over 255 wrapped in
    the header's count byte. Each such take played 145-146 frames on."""
    walk = builtin_motion("walk", fps, seconds)
    cfg = preset(name, walk.skeleton, fps=fps, **over)
    assert _play(cfg, _ticks(cfg, walk)) == list(range(walk.n_frames))
