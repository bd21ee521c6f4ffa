"""A take ends at its sender's last frame: the packets of a stream's last frames say where
it ends (slots flagged absent for frames after it, and trailing lead-outs), so the
receiver does not coast on with invented frames until the session falls silent (it played
86-146 frames past a 300-frame walk before, for every preset with redundancy)."""

from __future__ import annotations

import numpy as np
import pytest

from codec.stream import StreamConfig, StreamEncoder, StreamReceiver, preset
from codec.wire import LeadIn, Packet, PacketHeader, PacketType
from sim.synth import builtin_motion
from tests.codec import LEADING_RC

WALK = builtin_motion("walk", 30.0, 10.0)


def _ticks(cfg: StreamConfig) -> list[list[bytes]]:
    enc = StreamEncoder(cfg, session_id=7)
    keys = cfg.layout.keys_from_motion(WALK)
    ticks = [enc.config_packets() + enc.push(keys[t]) for t in range(WALK.n_frames)]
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
    "name", ["default", "leading", "interactive", "live", "paper", "default-copy", "default-fec"]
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
