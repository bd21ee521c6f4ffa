"""A hostile host on the same link, across processes: `recv` keeps playing the genuine
stream on time while a second process floods it with garbage, spoofs DATA for the live
session (key times far ahead, NaN values) and sends configs of other sessions."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from codec.skeleton import positions
from codec.stream import StreamEncoder, preset
from codec.stream.encoder import pack_values
from codec.wire import Fragments, Packet, PacketHeader, PacketType
from node.sources import load_motion
from tests.node._procs import Nodes, free_udp_port, receive_datagrams

# a flood of this many datagrams at the receiver's port (bounded; loopback only)
FLOOD = 60_000


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()


def _attack(
    port: int,
    session: int,
    frame_at: tuple[int, float],
    stop: threading.Event,
    sent: dict[str, int],
) -> None:
    """What any host on an unkeyed link can send, in a bounded loop. ``frame_at``: a frame
    seen on the wire and when; spoofed key times are ~1000 s ahead of the stream's clock
    (spoofs within the playout window are a keyed link's problem: see --key)."""
    m = load_motion("builtin:walk", fps=30)
    cfg = preset("interactive", m.skeleton)
    n = min(cfg.keys_per_packet, cfg.n_keys)
    other = StreamEncoder(preset("default", m.skeleton), session_id=session ^ 0xFFFF)
    rng = np.random.default_rng(7)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        dest = ("127.0.0.1", port)
        for i in range(FLOOD):
            if stop.is_set():
                break
            kind = i % 4
            if kind == 0:  # garbage
                s.sendto(rng.bytes(int(rng.integers(1, 1200))), dest)
            elif kind == 1:  # spoofed DATA for the live session: a key time far ahead
                frags = Fragments(
                    np.arange(n, dtype=np.int64),
                    int(frame_at[0] + (time.monotonic() - frame_at[1]) * 30 + 30_000) & 0xFFFF,
                    pack_values(cfg, np.zeros((cfg.n_keys, 3)))[0][:n],
                    np.zeros((len(cfg.offsets), n, cfg.redundancy_bytes), dtype=np.uint8),
                )
                head = PacketHeader(PacketType.DATA, session, i & 0xFFFF, 0, n)
                s.sendto(Packet(head, frags.pack()).pack(), dest)
            elif kind == 2 and i % 400 == 2:  # another session's (valid) config
                for p in other.config_packets():
                    s.sendto(p, dest)
            else:  # a truncated copy of a real-looking header
                s.sendto(PacketHeader(PacketType.DATA, session, i & 0xFFFF).pack(), dest)
            sent["datagrams"] = i + 1


def test_a_flooding_spoofing_host_costs_no_deadline_and_no_take(
    nodes: Nodes, tmp_path: Path
) -> None:
    url_port = free_udp_port()
    url = f"udp://127.0.0.1:{url_port}"
    tx = nodes.start("send", "builtin:walk", "--link", url, "--preset", "interactive", "--loop")
    # learn the live session id the way an attacker would: from the cleartext header
    seen = [Packet.parse(p) for p in receive_datagrams(url_port, 40)]
    data = next(p for p in reversed(seen) if p.kind == PacketType.DATA)
    session = data.session
    cfg = preset("interactive", load_motion("builtin:walk", fps=30).skeleton)
    frame_at = (
        Fragments.parse(data.payload, data.header.count, cfg.fragment_layout).key_time,
        time.monotonic(),
    )
    stats = tmp_path / "s.json"
    rx = nodes.start(
        "recv",
        "--link",
        url,
        "--positions",
        str(tmp_path / "p.npz"),
        "--stats-json",
        str(stats),
        "--deadline-ms",
        "100",
        ready=True,
        tty=True,
    )
    rx.wait_ready()
    rx.wait_status(frames=30)
    stop, sent = threading.Event(), {"datagrams": 0}
    attacker = threading.Thread(target=_attack, args=(url_port, session, frame_at, stop, sent))
    attacker.start()
    t0 = time.monotonic()
    attacker.join(60)
    stop.set()
    flood_s = time.monotonic() - t0
    before = rx.wait_status(frames=1)["frames"]
    rx.wait_status(frames=before + 60)  # it plays on after the attack
    rx.interrupt()
    tx.interrupt()
    st = json.loads(stats.read_text())
    assert sent["datagrams"] > 10_000, sent
    # the live session was never displaced: its take is the only one that played and it
    # never ended; the other session's configs got takes of their own (it could be another
    # performer), which played nothing without data
    genuine = [t for t in st["takes"] if t["session"] == f"{session:08x}"]
    assert len(genuine) == 1 and genuine[0]["ended_at"] is None, st["takes"]
    assert all(t["frames"] == 0 for t in st["takes"] if t is not genuine[0]), st["takes"]
    assert genuine[0]["frames"] == st["frames"]
    assert st["deadline_misses"] <= 1, (st["deadline_misses"], flood_s)
    # the genuine motion came through: after the first block, within 1 mm of the clip
    d = np.load(tmp_path / "p.npz")
    m = load_motion("builtin:walk", fps=30)
    ref = positions(m)[d["frame_index"] % m.n_frames]
    err = np.linalg.norm(d["positions"] - ref, axis=-1).mean(axis=-1) * 1000
    assert np.isfinite(d["positions"]).all()
    assert np.median(err[2 * cfg.window :]) < 1.0
    assert st["rejected_reasons"].get("key time ahead of the clock", 0) > 1000
