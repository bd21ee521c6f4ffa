"""Spoofed DATA packets for the live session (session ids are cleartext on an unkeyed link):
they must not move the playout clock, crash the decoder or reach the output."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from codec.stream import OutputFrame, StreamConfig, StreamEncoder, StreamReceiver, preset
from codec.stream.decoder import MAX_CATCH_UP_S, MAX_EARLY_S, recover_budget
from codec.stream.encoder import pack_values
from codec.stream.receiver import (
    MAX_ASSEMBLY_BYTES,
    MAX_HELD_BYTES,
    MAX_LIVE_SESSIONS,
    MAX_TAKES_LISTED,
    SESSION_IDLE_S,
)
from codec.wire import ConfigSegment, Fragments, Packet, PacketHeader, PacketType
from sim.channel import parse_loss
from sim.synth import builtin_motion

MOTION = builtin_motion("walk", 30.0, 12.0)


def _spoof(cfg: StreamConfig, session: int, frame: int, values: np.ndarray) -> bytes:
    """A DATA packet any host on the link could forge: right CRC, live session id."""
    n = min(cfg.keys_per_packet, cfg.n_keys)
    frags = Fragments(
        np.arange(n, dtype=np.int64),
        frame,
        pack_values(cfg, np.broadcast_to(values, (cfg.n_keys, 3)))[0][:n],
        np.zeros((len(cfg.offsets), n, cfg.redundancy_bytes), dtype=np.uint8),
    )
    return Packet(PacketHeader(PacketType.DATA, session, 0, 0, n), frags.pack()).pack()


def _run(
    name: str, spoof: Callable[[int, StreamConfig], list[int]], values: np.ndarray
) -> tuple[list[OutputFrame], int, StreamReceiver]:
    """Stream at 30 % loss; at every 7th frame period, spoof packets of the frames
    ``spoof(t, config)`` names."""
    cfg = preset(name, MOTION.skeleton)
    keys = cfg.layout.keys_from_motion(MOTION)
    enc = StreamEncoder(cfg, session_id=0x5EED)
    rx = StreamReceiver(margin_s=0.05)
    loss = parse_loss("ge:0.3,5", 3)
    out: list[OutputFrame] = []
    most_at_once = 0
    for t in range(MOTION.n_frames):
        now = t / cfg.fps
        for p in (enc.config_packets() if t % 15 == 0 else []) + enc.push(keys[t]):
            if not loss.lost():
                rx.handle(p, now)
        if t > cfg.latency_frames + 10 and t % 7 == 0:
            for f in spoof(t, cfg):
                rx.handle(_spoof(cfg, 0x5EED, f, values), now)
        got = rx.poll(now)
        most_at_once = max(most_at_once, len(got))
        out += got
    return out, most_at_once, rx


ZERO = np.zeros(3)


def _no_spoof(t: int, cfg: StreamConfig) -> list[int]:
    return []


@pytest.mark.parametrize("ahead", [32_000, 3_000, 200])
def test_a_key_time_far_ahead_does_not_move_the_playout_clock(ahead: int) -> None:
    clean, most_clean, _ = _run("interactive", _no_spoof, ZERO)
    out, most, rx = _run("interactive", lambda t, c: [t + ahead], ZERO)
    assert most == most_clean == 1  # never a burst of frames played at once
    assert [f.index for f in out] == [f.index for f in clean]
    assert rx.stats().deadline_misses == 0
    assert rx.decoder_stats is not None
    assert rx.decoder_stats.rejected["key time ahead of the clock"] > 0


def test_spoofs_just_ahead_cannot_drag_the_clock_along() -> None:
    """Packets each a little earlier than the last could walk a naive least-delay anchor
    backwards without bound; the anchor moves at most max_early_s from its first value."""
    clean, _, _ = _run("interactive", _no_spoof, ZERO)
    step = [0]

    def creeping(t: int, cfg: StreamConfig) -> list[int]:
        step[0] += 3  # 0.1 s further ahead each time
        return [t + step[0]]

    out, most, _ = _run("interactive", creeping, ZERO)
    assert most <= 1 + MAX_EARLY_S * 30  # one bounded catch-up at most (2 s: the cap)
    assert len(out) >= len(clean) - 1 - MAX_EARLY_S * 30


@pytest.mark.parametrize("name", ["paper", "duplicate", "simple"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_values_never_reach_the_output(name: str, value: float) -> None:
    # frames whose packets are on the wire now: the spoofs pass the clock check
    out, _, rx = _run(name, lambda t, c: [t - c.latency_frames], np.full(3, value))
    assert len(out) > 100
    assert all(np.isfinite(f.positions).all() and np.isfinite(f.rotations).all() for f in out)
    assert rx.decoder_stats is not None
    assert rx.decoder_stats.rejected["non-finite key values"] > 0


def _live_with_intruders(
    intruders: list[StreamEncoder], stop: int | None = None, timeout: float | None = None
) -> tuple[list[OutputFrame], StreamReceiver]:
    """The live session 1 (interactive) until frame ``stop``, with configs of
    ``intruders`` (and no data) every 5 frames."""
    cfg = preset("interactive", MOTION.skeleton)
    keys = cfg.layout.keys_from_motion(MOTION)
    live = StreamEncoder(cfg, session_id=1)
    rx = StreamReceiver(margin_s=0.0, session_timeout_s=timeout)
    played: list[OutputFrame] = []
    for t in range(MOTION.n_frames):
        now = t / cfg.fps
        if stop is None or t < stop:
            for p in (live.config_packets() if t % 15 == 0 else []) + live.push(keys[t]):
                rx.handle(p, now)
        if t % 5 == 0:
            for enc in intruders:
                for p in enc.config_packets():
                    rx.handle(p, now)
        played += rx.poll(now)
    return played, rx


def test_a_valid_config_of_another_session_does_not_disturb_the_live_one() -> None:
    """On an unkeyed link anybody can send a well-formed config for a new session: it gets a
    take of its own (it could be another performer), which plays nothing without data; the
    live take plays exactly what it plays alone. A newer session of the same performer ends
    a silent one after SESSION_IDLE_S (a sender restart) only once it has sent data: before
    the fourteenth session a config alone did, and a spoofed config for a new session id
    ended the genuine session at its first second-long loss burst (`scripts/hostile.py
    --quick --modes unkeyed --only mutation`: 36 of 240 frames changed)."""
    stop = 200  # the live sender stops here
    alone, _ = _live_with_intruders([], stop)
    intruder = StreamEncoder(preset("default", MOTION.skeleton), session_id=2)
    played, rx = _live_with_intruders([intruder], stop)
    st = rx.stats()
    assert [tk.session for tk in st.takes] == ["00000001", "00000002"]
    assert all(f.take == 0 for f in played)  # the intruder's take played nothing
    first = [f for f in alone if f.index < stop]
    assert [f.index for f in played if f.index < stop] == [f.index for f in first]
    assert all(
        np.array_equal(a.positions, b.positions)
        for a, b in zip([f for f in played if f.index < stop], first)
    )
    assert len(played) >= stop - 29  # interactive's latency: 29 frames
    assert st.takes[0].ended_at is None  # silent for seconds, not ended by a config
    assert rx.live == (rx.takes[0], rx.takes[1])
    assert SESSION_IDLE_S < (MOTION.n_frames - stop) / 30  # (silent long enough to be)


def test_configs_of_more_sessions_than_the_receiver_decodes_wait_without_disturbing_it() -> None:
    """Configs of 2 x MAX_LIVE_SESSIONS sessions that send no data: at most MAX_LIVE_SESSIONS
    are live at once, the rest are deferred (their configs cost no decoder), and the
    genuine session plays exactly what it plays alone."""
    alone, _ = _live_with_intruders([])
    intruders = [
        StreamEncoder(preset("default", MOTION.skeleton, performer=f"p{i}"), session_id=100 + i)
        for i in range(2 * MAX_LIVE_SESSIONS)
    ]
    played, rx = _live_with_intruders(intruders)
    st = rx.stats()
    assert st.live_sessions <= MAX_LIVE_SESSIONS and st.configs_deferred > 0
    assert [f.index for f in played] == [f.index for f in alone]
    assert all(np.array_equal(a.positions, b.positions) for a, b in zip(played, alone))
    # the genuine one never lost its slot; config-only ones were ended to make room
    assert rx.takes[0].session == 1 and 1 in [t.session for t in rx.live]


def test_a_live_take_outlasts_any_number_of_takes_opened_beside_it() -> None:
    """Configs of a new session every frame (cheap ``simple`` ones, no data), each ending
    after a short timeout: far more takes than MAX_TAKES_LISTED open beside the live one,
    whose frames still play as alone and still name their take."""
    cfg = preset("interactive", MOTION.skeleton)
    keys = cfg.layout.keys_from_motion(MOTION)

    def run(intruders: bool) -> tuple[list[OutputFrame], StreamReceiver]:
        live = StreamEncoder(cfg, session_id=1)
        rx = StreamReceiver(margin_s=0.0, session_timeout_s=0.2)
        out: list[OutputFrame] = []
        for t in range(MOTION.n_frames):
            now = t / cfg.fps
            for p in (live.config_packets() if t % 15 == 0 else []) + live.push(keys[t]):
                rx.handle(p, now)
            if intruders:
                other = StreamEncoder(preset("simple", MOTION.skeleton), session_id=1000 + t)
                for p in other.config_packets():
                    rx.handle(p, now)
            out += rx.poll(now)
        return out, rx

    alone, _ = run(False)
    out, rx = run(True)
    assert rx.stats().sessions > MAX_TAKES_LISTED + 20
    assert [f.index for f in out] == [f.index for f in alone]
    assert {rx.take_of(f).index for f in out} == {0}  # off the list, still found


def test_config_assembly_is_bounded_in_bytes() -> None:
    """Partial configs of many sessions, each segment a large datagram: the assembler keeps
    at most MAX_ASSEMBLY_BYTES, then forgets the oldest."""
    rx = StreamReceiver()
    seg = b"\0" * 60_000
    for s in range(200):
        payload = ConfigSegment(s, 0, 2, seg).pack()  # segment 0 of 2: never complete
        rx.handle(Packet(PacketHeader(PacketType.CONFIG, s, 0, 0, 0), payload).pack(), 0.0)
    held = sum(len(d) for parts in rx._assembler._parts.values() for d in parts.values())
    assert 0 < held <= MAX_ASSEMBLY_BYTES
    assert rx.stats().packets_malformed == 0


def test_the_costliest_config_a_peer_may_send_is_decoded_within_a_bounded_budget() -> None:
    """255 keys of float32 with 96-bit syndromes at every offset, column weight 4, 120 fps: each
    frame syndrome-decodes at most recover_budget keys, the rest are interpolated."""
    from node.bench_decode import limits_case, time_worst_frames

    motion, cfg = limits_case(120.0, 3.0)
    budget = recover_budget(cfg)
    assert 0 < budget < cfg.n_keys
    res = time_worst_frames(motion, cfg, every=6)
    assert res["frames_timed"] > 0 and res["all_keys_lost"]
    # what came back is at most the budget per timed frame
    assert 0 < res["recovered_share"] <= budget / cfg.n_keys + 1e-9


def test_non_finite_spoofs_just_ahead_leave_the_output_unchanged() -> None:
    """A NaN packet for a frame a little ahead is refused before it can move the clock (it
    used to set the anchor first and be refused after)."""
    clean, _, _ = _run("paper", _no_spoof, ZERO)
    out, _, rx = _run("paper", lambda t, c: [t + 15, t + 30], np.full(3, np.nan))
    assert rx.decoder_stats is not None
    assert rx.decoder_stats.rejected["non-finite key values"] > 0
    assert [f.index for f in out] == [f.index for f in clean]
    assert all(np.array_equal(a.positions, b.positions) for a, b in zip(out, clean))


def test_a_spoof_before_the_genuine_stream_cannot_hold_its_clock() -> None:
    """A spoofed DATA packet (far-off key time) right after the config, before the first
    genuine one, sets the clock and the playout point; the genuine stream then fits neither,
    and after REANCHOR_S both are set again from the packets that agree, which are replayed:
    the genuine stream plays whole, as if the spoof had never come."""
    cfg = preset("interactive", MOTION.skeleton)
    keys = cfg.layout.keys_from_motion(MOTION)
    enc = StreamEncoder(cfg, session_id=9)
    rx = StreamReceiver(margin_s=0.05)
    for p in enc.config_packets():
        rx.handle(p, 0.0)

    def run(spoof: bool) -> tuple[list[OutputFrame], StreamReceiver]:
        enc = StreamEncoder(cfg, session_id=9)
        rx = StreamReceiver(margin_s=0.2)
        for p in enc.config_packets():
            rx.handle(p, 0.0)
        if spoof:
            rx.handle(_spoof(cfg, 9, 3000, ZERO), 0.0)
        out: list[OutputFrame] = []
        for t in range(MOTION.n_frames):
            for p in enc.push(keys[t]):
                rx.handle(p, t / cfg.fps)
            out += rx.poll(t / cfg.fps)
        return out, rx

    clean, _ = run(False)
    out, rx = run(True)
    assert rx.decoder_stats is not None and rx.decoder_stats.reanchored == 1
    genuine = [f for f in out if f.index < MOTION.n_frames]
    assert [f.index for f in genuine] == [f.index for f in clean]
    assert all(np.array_equal(a.positions, b.positions) for a, b in zip(genuine, clean))


def test_data_held_for_sessions_without_a_config_is_bounded_in_bytes() -> None:
    """Three sessions send big DATA packets and never a config: what is held for them stays
    within MAX_HELD_BYTES (it was capped by count only: 4,096 packets a session)."""
    rx = StreamReceiver()
    payload = bytes(1150)
    for i in range(12_000):
        head = PacketHeader(PacketType.DATA, 100 + i % 3, i & 0xFFFF, 0, 1)
        rx.handle(Packet(head, payload).pack(), i / 1000)
    st = rx.stats()
    assert st.packets_waiting_config == 12_000 and st.packets_held_dropped > 0
    assert rx._held_bytes <= MAX_HELD_BYTES
    assert sum(len(p.payload) for held in rx._held.values() for p, _ in held) == rx._held_bytes


def test_a_config_long_after_its_held_data_sets_off_no_burst() -> None:
    """One DATA packet of a session, then its config ten minutes later: the stale held data
    is dropped (MAX_HELD_AGE_S) instead of decoding ten minutes of frames in one poll."""
    cfg = preset("interactive", MOTION.skeleton)
    enc = StreamEncoder(cfg, session_id=4)
    keys = cfg.layout.keys_from_motion(MOTION)
    first = next(p for t in range(100) for p in enc.push(keys[t]))
    rx = StreamReceiver(margin_s=0.0)
    rx.handle(first, 0.0)
    for p in enc.config_packets():
        rx.handle(p, 600.0)
    assert len(rx.poll(600.0)) <= MAX_CATCH_UP_S * cfg.fps + 1
    assert rx.stats().packets_held_dropped == 1
