"""Authentication: forged, replayed and garbage packets are rejected and change nothing."""

from __future__ import annotations

import hmac
import random
from dataclasses import replace

import numpy as np
import pytest

from codec.auth import (
    MAX_AGE_S,
    MAX_AHEAD_S,
    MAX_PACKET_RATE,
    WINDOW,
    AuthError,
    Signer,
    Verifier,
    load_key,
)
from codec.errors import ConfigError
from codec.stream import OutputFrame, StreamEncoder, StreamReceiver, preset
from codec.wire import SIGNED_OVERHEAD, TAG_SIZE, Packet, PacketHeader, PacketType, SignedPacket
from node.sources import load_motion
from sim.channel import parse_loss
from transports import open_transport

KEY = b"correct horse battery staple 0123"
EPOCH = 1_750_000_000.0  # virtual wall clock at t = 0 (2025-06-15)


class _UdpPath:
    """Real datagrams on loopback between the injecting side and the receiver (virtual time
    stays on the test's clock, so two runs see the same arrivals)."""

    def __init__(self) -> None:
        import socket

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.rx = open_transport(f"udp://127.0.0.1:{port}", "recv")
        self.tx = open_transport(f"udp://127.0.0.1:{port}?mtu=1400", "send")

    def deliver(self, rx: StreamReceiver, data: bytes, now: float) -> None:
        self.tx.send(data)
        got = self.rx.recv(1.0)
        assert got == data  # loopback UDP: every datagram arrives, in order
        rx.handle(got, now)

    def close(self) -> None:
        self.rx.close()
        self.tx.close()


def _stream(
    attack: bool, n_each: int = 10_000, udp: bool = False
) -> tuple[StreamReceiver, Verifier, np.ndarray]:
    motion = load_motion("builtin:flip", fps=30)
    cfg = preset("interactive", motion.skeleton, max_packet_size=1200 - SIGNED_OVERHEAD)
    keys = cfg.layout.keys_from_motion(motion)
    enc = StreamEncoder(cfg, session_id=0xABCD)
    clock = [EPOCH]  # both ends on the test's virtual time
    signer = Signer(KEY, clock=lambda: clock[0])
    verifier = Verifier(KEY, clock=lambda: clock[0])
    rx = StreamReceiver(margin_s=0.0, verifier=verifier)
    frames: list[OutputFrame] = []
    loss = parse_loss("ge:0.3,5", 4)  # the same loss pattern in both runs
    rng = random.Random(5)
    delivered: list[bytes] = []
    per_tick = -(-n_each // (motion.n_frames - 30))  # of each kind, with room to spare
    path = _UdpPath() if udp else None

    def handle(data: bytes, now: float) -> None:
        if path is None:
            rx.handle(data, now)
        else:
            path.deliver(rx, data, now)

    injected = {"forged": 0, "replayed": 0, "garbage": 0}
    for t in range(motion.n_frames):
        now = t / cfg.fps
        clock[0] = EPOCH + now
        packets = (enc.config_packets() if t % 15 == 0 else []) + enc.push(keys[t])
        for p in packets:
            sp = signer.sign(p)
            if not loss.lost():
                handle(sp, now)
                delivered.append(sp)
        if attack:
            for kind in [k for k in injected for _ in range(per_tick)]:
                if injected[kind] >= n_each or (kind != "garbage" and not delivered):
                    continue
                if kind == "forged" and delivered:
                    b = bytearray(rng.choice(delivered))
                    b[rng.randrange(len(b) - TAG_SIZE)] ^= 1 + rng.randrange(255)
                    handle(bytes(b), now)  # a changed body under the old tag
                elif kind == "replayed" and delivered:
                    handle(rng.choice(delivered), now)
                else:
                    handle(rng.randbytes(rng.randrange(1, 300)), now)
                injected[kind] += 1
        frames += rx.poll(now)
    if path is not None:
        path.close()
    assert not attack or min(injected.values()) == n_each
    return rx, verifier, np.array([f.positions for f in frames])


@pytest.mark.parametrize("udp", [False, True], ids=["in-process", "udp-datagrams"])
def test_forged_replayed_and_garbage_packets_change_nothing(udp: bool) -> None:
    clean_rx, _, clean = _stream(attack=False, udp=udp)
    rx, verifier, attacked = _stream(attack=True, udp=udp)
    assert len(clean) > 200
    assert np.array_equal(attacked, clean)  # output identical to the clean run
    st = rx.stats()
    assert st.packets_rejected - clean_rx.stats().packets_rejected == 30_000
    assert verifier.replayed == st.packets_replayed == 10_000
    # garbage carries no valid tag either: it counts as forged
    assert verifier.forged == st.packets_forged == 20_000
    assert st.sessions == 1


def test_a_keyed_receiver_accepts_nothing_unsigned() -> None:
    motion = load_motion("builtin:walk", fps=30)
    cfg = preset("interactive", motion.skeleton)
    enc = StreamEncoder(cfg, session_id=1)
    rx = StreamReceiver(margin_s=0.0, verifier=Verifier(KEY))
    keys = cfg.layout.keys_from_motion(motion)
    n = 0
    for t in range(90):
        for p in (enc.config_packets() if t % 15 == 0 else []) + enc.push(keys[t]):
            rx.handle(p, t / 30)
            n += 1
        assert rx.poll(t / 30) == []
    assert n > 50 and rx.frames == 0 and rx.stats().packets_rejected == n
    assert rx.take is None


class _Clock:
    """A settable wall clock for both ends."""

    def __init__(self, t: float = EPOCH) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _packets(
    n: int, session: int = 9, clock: _Clock | None = None, rate: float | None = None
) -> list[bytes]:
    """``n`` signed DATA packets of one session (counters 0 .. n-1, header seq mod 2^16),
    signed at the clock's time, or ``rate`` a second from it."""
    clock = clock or _Clock()
    t0 = clock.t
    s = Signer(KEY, clock=clock)
    out = []
    for i in range(n):
        if rate is not None:
            clock.t = t0 + i / rate
        out.append(
            s.sign(Packet(PacketHeader(PacketType.DATA, session, i & 0xFFFF, 0, 1), b"x").pack())
        )
    return out


def _sign_as(counter: int, sent_ms: int, session: int = 9) -> bytes:
    """What only a key holder can write: any counter and timestamp."""
    plain = Packet(PacketHeader(PacketType.DATA, session, counter & 0xFFFF, 0, 1), b"x").pack()
    unsigned = SignedPacket(plain, counter, sent_ms, bytes(TAG_SIZE))
    tag = hmac.digest(KEY, unsigned.body, "sha256")[:TAG_SIZE]
    return SignedPacket(plain, counter, sent_ms, tag).pack()


def test_replay_window() -> None:
    clock = _Clock()
    pk = _packets(WINDOW + 200, clock=clock, rate=10_000)  # 1.66 s
    v = Verifier(KEY, clock=clock)
    newest = WINDOW + 150
    for i in (5, 3, 4, 100, 90, newest):
        v.verify(pk[i])
    # seen twice, or WINDOW or more behind the newest
    for i in (5, 100, newest, 150, 149):
        with pytest.raises(AuthError, match="replayed"):
            v.verify(pk[i])
    for i in (151, 20_000 - WINDOW, newest - 1):  # within the window and new
        v.verify(pk[i])
    assert v.replayed == 5
    with pytest.raises(AuthError, match="bad authentication tag"):
        v.verify(pk[160][:-1] + bytes([pk[160][-1] ^ 1]))
    with pytest.raises(AuthError):
        Verifier(b"another key of sixteen+", clock=_Clock()).verify(pk[161])
    assert v.forged == 1 and v.replayed == 5


def test_the_full_counter_is_authenticated_across_the_16_bit_wrap() -> None:
    pk = _packets(70_000)
    v = Verifier(KEY, clock=_Clock())
    for p in pk[:40_000]:
        v.verify(p)
    # 32,770 behind the newest: a 16-bit extension takes it for 32,766 ahead; and 65,536
    # behind would share the newest's 16-bit sequence number
    for back in (32_770, 32_768, 32_767, 2 * WINDOW):
        with pytest.raises(AuthError, match="replayed"):
            v.verify(pk[39_999 - back])
    for p in pk[40_000:]:  # the genuine stream goes on, past the wrap, untouched
        v.verify(p)
    with pytest.raises(AuthError, match="replayed"):
        v.verify(pk[69_999 - 65_536])
    assert v.replayed == 5 and v.forged == 0


def test_a_jump_implausible_for_the_elapsed_time_does_not_move_the_window() -> None:
    clock = _Clock()
    v = Verifier(KEY, clock=clock)
    t_ms = int(EPOCH * 1000)
    v.verify(_sign_as(100, t_ms))
    far = 101 + WINDOW + MAX_PACKET_RATE  # a second's worth of packets past a burst ...
    with pytest.raises(AuthError, match="implausible counter jump"):
        v.verify(_sign_as(far, t_ms + 500))  # ... stamped half a second later
    assert v.replayed == 1
    v.verify(_sign_as(101, t_ms + 1))  # the window did not move
    v.verify(_sign_as(101 + WINDOW, t_ms + 2))  # a burst of WINDOW is plausible at any time
    clock.t += 1.0
    v.verify(_sign_as(far, t_ms + 1001))  # and the far counter, once a second has passed


def test_freshness_is_checked_against_the_clock_within_its_tolerance() -> None:
    clock = _Clock()
    pk = _packets(4, clock=clock)
    clock.t += MAX_AGE_S - 0.01
    v = Verifier(KEY, clock=clock)
    v.verify(pk[0])  # just inside the tolerance
    clock.t += 0.02
    with pytest.raises(AuthError, match="stale packet"):
        v.verify(pk[1])
    early = Verifier(KEY, clock=_Clock(EPOCH - MAX_AHEAD_S + 0.01))
    early.verify(pk[2])  # the sender's clock ahead by just under the tolerance
    with pytest.raises(AuthError, match="packet from the future"):
        Verifier(KEY, clock=_Clock(EPOCH - MAX_AHEAD_S - 0.01)).verify(pk[3])
    assert v.stale == v.replayed == 1 and early.replayed == 0


def test_a_restarted_verifier_refuses_an_earlier_session() -> None:
    clock = _Clock()
    old = _packets(200, session=1, clock=clock)
    clock.t += 60  # the receiver restarts a minute later: it has no state at all
    live = _packets(200, session=2, clock=clock)
    v = Verifier(KEY, clock=clock)
    for o, p in zip(old, live, strict=True):
        with pytest.raises(AuthError, match="stale"):
            v.verify(o)
        v.verify(p)
    assert v.replayed == v.stale == 200 and v.sessions == 1


def test_live_sessions_are_never_evicted() -> None:
    clock = _Clock()
    live = _packets(400, session=1, clock=clock)
    v = Verifier(KEY, max_sessions=16, clock=clock)
    for p in live[:100]:
        v.verify(p)
    # 40 other sessions signed just now (the only fresh ones an attacker can hold are
    # genuine senders' of the last MAX_AGE_S): 15 fit, the rest are refused
    others = [_packets(1, session=100 + i, clock=clock)[0] for i in range(40)]
    refused = 0
    for p in others:
        try:
            v.verify(p)
        except AuthError as err:
            assert "new session refused" in str(err)
            refused += 1
    assert refused == 40 - 15 and v.sessions == 16
    for p in live[:100]:  # the live session's window is intact
        with pytest.raises(AuthError, match="replayed"):
            v.verify(p)
    # once the others are stale they give way, least recently used first; the live one stays
    clock.t += MAX_AGE_S + 0.5
    live_later = _packets(400, session=1, clock=clock)
    fresh = [_packets(1, session=200 + i, clock=clock)[0] for i in range(16)]
    for i, p in enumerate(fresh[:15]):
        v.verify(live_later[100 + i])  # the live session keeps its window fresh
        v.verify(p)
    with pytest.raises(AuthError, match="new session refused"):
        v.verify(fresh[15])  # the table is full of live sessions again
    assert v.sessions == 16
    for p in live_later[100:115]:
        with pytest.raises(AuthError, match="replayed"):
            v.verify(p)


def test_jitter_of_200_ms_at_800_packets_a_second_rejects_no_genuine_packet() -> None:
    clock = _Clock()
    signer = Signer(KEY, clock=clock)
    rng = random.Random(3)
    rate, seconds = 800, 20
    arrivals: list[tuple[float, bytes]] = []
    for i in range(rate * seconds):
        clock.t = EPOCH + i / rate
        head = PacketHeader(PacketType.DATA, 9, i & 0xFFFF, 0, 1)
        arrivals.append((clock.t + rng.uniform(0, 0.2), signer.sign(Packet(head, b"x").pack())))
    arrivals.sort(key=lambda a: a[0])
    v = Verifier(KEY, clock=clock)
    for at, p in arrivals:
        clock.t = at
        v.verify(p)
    assert v.replayed == v.forged == 0
    for _, p in arrivals[-1000:]:  # and every one of them is still refused a second time
        with pytest.raises(AuthError, match="replayed"):
            v.verify(p)


def test_signed_trailer_layout() -> None:
    clock = _Clock(1.5)
    plain = Packet(PacketHeader(PacketType.CONFIG, 7, 3, 0, 0), b"cfg").pack()
    signer = Signer(KEY, clock=clock)
    signer.sign(plain)
    data = signer.sign(plain)
    assert len(data) == len(plain) + SIGNED_OVERHEAD == len(plain) + 20
    sp = SignedPacket.parse(data)
    assert (sp.packet, sp.counter, sp.sent_ms) == (plain, 1, 1500)
    assert data[len(plain) :][:12] == (1).to_bytes(6, "little") + (1500).to_bytes(6, "little")
    assert sp.tag == hmac.digest(KEY, data[:-TAG_SIZE], "sha256")[:TAG_SIZE]
    with pytest.raises(AuthError, match="counter -1 is out of 48-bit range"):
        replace(sp, counter=-1)
    with pytest.raises(AuthError, match="counter 281474976710656 is out of 48-bit range"):
        replace(sp, counter=1 << 48)
    with pytest.raises(AuthError, match="timestamp 281474976710656 is out of 48-bit range"):
        replace(sp, sent_ms=1 << 48)
    with pytest.raises(AuthError, match="a tag is 8 bytes, got 1"):
        replace(sp, tag=b"x")


def test_key_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "k").write_bytes(KEY + b"\n")
    assert load_key(tmp_path / "k") == KEY
    (tmp_path / "short").write_bytes(b"abc")
    with pytest.raises(ConfigError, match="at least 16 bytes"):
        load_key(tmp_path / "short")
    with pytest.raises(ConfigError, match="cannot read key file"):
        load_key(tmp_path / "missing")
