"""The playout clock: anchored on the least-delayed packet, robust to a stalled first packet
and to a stalled receiver, never played as a burst of minutes."""

from __future__ import annotations

import numpy as np

from codec.stream import OutputFrame, StreamDecoder, StreamEncoder, preset
from codec.stream.decoder import MAX_CATCH_UP_S, MAX_EARLY_S, REANCHOR_S
from sim.synth import builtin_motion

MOTION = builtin_motion("walk", 30.0, 20.0)
CFG = preset("interactive", MOTION.skeleton)
KEYS = CFG.layout.keys_from_motion(MOTION)


def _stream(
    delay_of: dict[int, float], pop_at: set[int] | None = None
) -> tuple[list[list[OutputFrame]], StreamDecoder]:
    """Packets of frame period t arrive at t / fps + delay_of.get(t, 0); pops per period
    (or only at the periods in ``pop_at``)."""
    enc = StreamEncoder(CFG, session_id=1)
    dec = StreamDecoder(CFG, margin_s=0.1, start_frame=0)
    pops: list[list[OutputFrame]] = []
    queue: list[tuple[float, bytes]] = []
    for t in range(MOTION.n_frames):
        now = t / CFG.fps
        queue += [(now + delay_of.get(t, 0.0), p) for p in enc.push(KEYS[t])]
        for at, p in sorted((q for q in queue if q[0] <= now), key=lambda q: q[0]):
            dec.push(p, at)
        queue = [q for q in queue if q[0] > now]
        if pop_at is None or t in pop_at:
            pops.append(dec.pop(now))
    return pops, dec


def test_a_stalled_first_packet_does_not_lock_the_stream_out() -> None:
    """The receiver stalls for 3 s (longer than MAX_EARLY_S) just as the stream starts: what
    queued meanwhile is read, and stamped, 3 s late, so every packet after it looks early.
    After REANCHOR_S of that the clock is set again, and the stream plays on."""
    stall = 3.0
    assert stall > MAX_EARLY_S
    t0 = _first_send_tick()
    n = int(stall * CFG.fps)
    pops, dec = _stream({t: (t0 + n - t) / CFG.fps for t in range(t0, t0 + n)})
    frames = [f for p in pops for f in p]
    assert dec.stats.reanchored >= 1
    assert dec.stats.rejected["key time ahead of the clock"] > 0
    # after the re-anchoring the stream is received whole again
    received = np.array([(f.key_status == 0).all() for f in frames])
    assert received[-300:].all()
    assert len(frames) > MOTION.n_frames - CFG.latency_frames - (REANCHOR_S + 3.5) * CFG.fps


def _first_send_tick() -> int:
    enc = StreamEncoder(CFG, session_id=1)
    return next(t for t in range(MOTION.n_frames) if enc.push(KEYS[t]))


def test_a_receiver_stalled_for_seconds_plays_only_the_last_second_at_once() -> None:
    stall_end = 400  # no pop for 10 s before this period
    pops, _ = _stream({}, pop_at={t for t in range(MOTION.n_frames) if t < 100 or t >= stall_end})
    burst = pops[100]  # the first pop after the stall
    assert 0 < len(burst) <= MAX_CATCH_UP_S * CFG.fps + 1
    # the 10 s of frames that fell due meanwhile were mostly never played (skipped, or the
    # playout point set again once the packets no longer fitted it), not played in a burst
    played = sum(len(p) for p in pops)
    assert played < MOTION.n_frames - CFG.latency_frames - 250
    steady = max(len(p) for p in pops[50:100])
    assert max(len(p) for p in pops[101:]) <= steady  # then as before the stall


def test_a_late_join_past_the_16_bit_key_time_wrap_keeps_the_schedule() -> None:
    """Key times count frames modulo a multiple of the window, so a receiver that joins
    after frame 65,536 (36 min at 30 fps) still places every frame in its block: lossless,
    every frame after the first block is received whole."""
    from codec.wire import key_time_modulus

    assert key_time_modulus(CFG.window) % CFG.window == 0
    enc = StreamEncoder(CFG, session_id=1)
    join = 65_600
    for t in range(join):
        enc.push(KEYS[t % len(KEYS)])
    dec = StreamDecoder(CFG, margin_s=0.05)
    out: list[OutputFrame] = []
    for t in range(join, join + 300):
        now = t / CFG.fps
        for p in enc.push(KEYS[t % len(KEYS)]):
            assert dec.push(p, now)
        out += dec.pop(now)
    assert len(out) > 200 and dec.stats.rejected == {}
    assert all((f.key_status == 0).all() for f in out[2 * CFG.window :])
