"""Authentication: forged, replayed and garbage packets are rejected and change nothing."""

from __future__ import annotations

import random

import numpy as np
import pytest

from codec.auth import AuthError, Signer, Verifier, load_key
from codec.errors import ConfigError
from codec.stream import OutputFrame, StreamEncoder, StreamReceiver, preset
from codec.wire import TAG_SIZE, Packet, PacketHeader, PacketType
from node.sources import load_motion
from sim.channel import parse_loss
from transports import open_transport

KEY = b"correct horse battery staple 0123"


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
    cfg = preset("interactive", motion.skeleton, max_packet_size=1200 - TAG_SIZE)
    keys = cfg.layout.keys_from_motion(motion)
    enc = StreamEncoder(cfg, session_id=0xABCD)
    signer = Signer(KEY)
    verifier = Verifier(KEY)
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


def test_replay_window() -> None:
    s, v = Signer(KEY), Verifier(KEY)
    pk = [
        s.sign(Packet(PacketHeader(PacketType.DATA, 9, i, 0, 1), b"x").pack()) for i in range(200)
    ]
    for i in (5, 3, 4, 100, 90, 150):
        v.verify(pk[i])
    for i in (5, 100, 150, 20):  # seen twice, or more than 64 behind the newest (150)
        with pytest.raises(AuthError, match="replayed"):
            v.verify(pk[i])
    v.verify(pk[140])  # within the window and new
    with pytest.raises(AuthError, match="bad authentication tag"):
        v.verify(pk[160][:-1] + bytes([pk[160][-1] ^ 1]))
    with pytest.raises(AuthError):
        Verifier(b"another key of sixteen+").verify(pk[161])


def test_key_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "k").write_bytes(KEY + b"\n")
    assert load_key(tmp_path / "k") == KEY
    (tmp_path / "short").write_bytes(b"abc")
    with pytest.raises(ConfigError, match="at least 16 bytes"):
        load_key(tmp_path / "short")
    with pytest.raises(ConfigError, match="cannot read key file"):
        load_key(tmp_path / "missing")
