"""Sender, relay and receiver as separate processes over real links.

Every wait is on what a node announces (``--ready-file``, its live status line) or on what it
sends; none is a guessed sleep."""

from __future__ import annotations

import json
import os
import re
import select
import threading
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from codec.skeleton import positions
from codec.stream import preset
from codec.stream.receiver import SESSION_IDLE_S
from node.sources import load_motion
from sim.channel import parse_loss
from sim.experiment import simulate_stream
from tests.node._procs import Node, Nodes, free_udp_port, receive_datagrams


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()  # kills whatever a failed test left running


def _recorder(nodes: Nodes, link: str, frames: int, *extra: str) -> Node:
    """A receiver that stops after ``frames`` frames, writing r.npz and s.json; returned once
    its link is open."""
    rx = nodes.start(
        "recv",
        "--link",
        link,
        "--frames",
        str(frames),
        "--positions",
        str(nodes.tmp_path / "r.npz"),
        "--stats-json",
        str(nodes.tmp_path / "s.json"),
        "--quiet",
        *extra,
        ready=True,
    )
    rx.wait_ready()
    return rx


def _sender(nodes: Nodes, clip: str, link: str, name: str, *extra: str) -> Node:
    return nodes.start("send", clip, "--link", link, "--preset", name, "--quiet", *extra)


def _count(text: str, pattern: str) -> int:
    """The number in ``pattern`` (one ``{}``) in a node's closing line."""
    m = re.search(pattern.replace("{}", r"(\d+)"), text)
    assert m, (pattern, text[-2000:])
    return int(m.group(1))


def _mpjpe_against_clip(npz_path: Path, clip: str) -> float:
    m = load_motion(clip, fps=30)
    ref = positions(m)
    d = np.load(npz_path)
    idx = d["frame_index"] % m.n_frames
    return float(np.linalg.norm(d["positions"] - ref[idx], axis=-1).mean() * 1000)


def _sim_mpjpe(clip: str, name: str, spec: str, seed: int, frames: int) -> float:
    """The simulator's MPJPE for the same packet sequence (carousel every 15 frames) through
    the same seeded loss model as the relay, over the frames the receiver delivered."""
    m = load_motion(clip, fps=30)
    ref = positions(m)
    run = simulate_stream(m, preset(name, m.skeleton), parse_loss(spec, seed), carousel_every=15)
    keep = run.frame_index < frames
    return float(
        np.linalg.norm(run.positions[keep] - ref[run.frame_index[keep]], axis=-1).mean() * 1000
    )


def test_udp_through_the_relay_matches_the_simulator(nodes: Nodes, tmp_path: Path) -> None:
    a, b = free_udp_port(), free_udp_port()
    frames = 240
    rx = _recorder(nodes, f"udp://127.0.0.1:{b}", frames)
    relay = nodes.start(
        "relay",
        "--listen",
        f"udp://127.0.0.1:{a}",
        "--forward",
        f"udp://127.0.0.1:{b}",
        "--loss",
        "ge:0.3,5",
        "--seed",
        "2",
        "--duration",
        "90",
        ready=True,
    )
    relay.wait_ready()
    # both links are open before the first packet: the relay's seeded loss model sees the
    # sender's whole packet sequence, exactly as the simulator does
    tx = _sender(nodes, "builtin:flip", f"udp://127.0.0.1:{a}", "interactive", "--duration", "12")
    rx.finish()
    sent = _count(tx.interrupt(), "frames, {} packets")
    relayed = relay.interrupt()
    assert _count(relayed, "relay: {} in") == sent  # nothing lost before the relay listened
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == frames
    d = np.load(tmp_path / "r.npz")
    assert len(d["positions"]) == frames
    assert np.array_equal(d["frame_index"], np.arange(frames))  # every frame, in order
    real = _mpjpe_against_clip(tmp_path / "r.npz", "builtin:flip")
    sim = _sim_mpjpe("builtin:flip", "interactive", "ge:0.3,5", 2, frames)
    assert 0.3 < st["keys_received_share"] < 0.9  # the relay really lost packets
    assert real <= 1.5 * sim, (real, sim)


class PtyBridge:
    """Two pseudo-terminal pairs joined master to master, like a null-modem cable."""

    def __init__(self) -> None:
        self.m1, s1 = os.openpty()
        self.m2, s2 = os.openpty()
        for fd in (self.m1, s1, self.m2, s2):
            tty.setraw(fd)
        os.set_blocking(self.m1, False)
        os.set_blocking(self.m2, False)
        self.slaves = (s1, s2)
        self.names = (os.ttyname(s1), os.ttyname(s2))
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.m1, self.m2], [], [], 0.1)
            for fd in r:
                try:
                    data = os.read(fd, 65536)
                    # a cable with nobody listening at the far end drops what it cannot pass
                    os.write(self.m2 if fd == self.m1 else self.m1, data)
                except OSError:
                    continue

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        for fd in (self.m1, self.m2, *self.slaves):
            os.close(fd)


def test_serial_radio_over_a_pty_pair_at_115200_baud(nodes: Nodes, tmp_path: Path) -> None:
    br = PtyBridge()
    try:
        frames = 150
        # a miss here is a frame a quarter second late: what a link that cannot carry the
        # stream (a growing backlog) produces, not a loaded machine's scheduling (the default
        # budget, one frame period, is a race of tens of milliseconds)
        rx = _recorder(nodes, f"serial://{br.names[1]}?baud=115200", frames, "--deadline-ms", "250")
        tx = _sender(
            nodes, "builtin:walk", f"serial://{br.names[0]}?baud=115200", "radio", "--loop"
        )
        rx.finish()
        err = tx.interrupt()
        assert "WARNING" not in err, err  # the radio preset fits 115200 baud
    finally:
        br.close()
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == frames and st["deadline_misses"] == 0
    assert _mpjpe_against_clip(tmp_path / "r.npz", "builtin:walk") < 1.0  # lossless link


def test_can_fd_over_python_can_udp_multicast(nodes: Nodes, tmp_path: Path) -> None:
    pytest.importorskip("msgpack", reason="python-can[multicast] is not installed")
    url = "can://udp_multicast/239.74.163.2?hop_limit=0&id=42"
    frames = 120
    rx = _recorder(nodes, url, frames)
    tx = _sender(nodes, "builtin:jump", url, "interactive", "--loop")
    rx.finish()
    tx.interrupt()
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == frames
    assert _mpjpe_against_clip(tmp_path / "r.npz", "builtin:jump") < 1.0


def test_late_join_and_sender_restart(nodes: Nodes, tmp_path: Path) -> None:
    port = free_udp_port()
    url = f"udp://127.0.0.1:{port}"
    tx = _sender(nodes, "builtin:flip", url, "interactive", "--loop")
    # late join: the receiver starts only once the sender is well into its stream (about 3 s,
    # six config repeats); until then the test holds the port and counts what arrives
    receive_datagrams(port, 100)
    rx = nodes.start(
        "recv",
        "--link",
        url,
        "--stats-json",
        str(tmp_path / "s.json"),
        "--positions",
        str(tmp_path / "r.npz"),
        ready=True,
        tty=True,  # so it draws its status line: frames and takes so far
    )
    rx.wait_ready()
    before = rx.wait_status(takes=1, frames=30)["frames"]  # the late joiner plays the stream
    tx.interrupt()  # the sender stops; a new one (new session id) takes over
    restart_at = time.monotonic()
    tx2 = _sender(nodes, "builtin:flip", url, "interactive", "--loop")
    opened = rx.wait_status(takes=2)["frames"]
    rx.wait_status(takes=2, frames=opened + 30)  # the new take plays too
    rx.interrupt()
    tx2.interrupt()
    st = json.loads((tmp_path / "s.json").read_text())
    m = load_motion("builtin:flip", fps=30)
    cfg = preset("interactive", m.skeleton)
    # a frame plays the preset's latency (0.97 s) plus the playout margin (0.1 s) after it was
    # sent, give or take 0.3 s of process scheduling; its config comes sooner (the carousel
    # repeats every 0.5 s), so it never holds the first frame up
    due = cfg.latency_s + 0.1 + 0.3
    # late join: playing within that of the receiver listening (a late joiner starts at the
    # block of its first packet, so sooner, never later)
    assert st["first_frame_s"] is not None and st["first_frame_s"] <= due, st
    takes = st["takes"]
    assert len(takes) == 2 and takes[0]["session"] != takes[1]["session"]
    # the new take opens once the old session has been silent for SESSION_IDLE_S (a live
    # session is never displaced), on the new sender's next config (the carousel repeats
    # every 0.5 s), and plays from then on; its data meanwhile was held, not lost
    t2 = takes[1]
    assert t2["first_packet_at"] >= restart_at
    assert t2["config_at"] - t2["first_packet_at"] < SESSION_IDLE_S + 0.5 + 0.3
    assert t2["first_frame_at"] - t2["config_at"] <= due
    d = np.load(tmp_path / "r.npz")
    take = d["take"]
    assert set(np.unique(take)) == {0, 1} and np.all(np.diff(take) >= 0)
    # each take's frames in order, none skipped; the new take's counter restarts at 0 (the
    # receiver listened before the new sender's first packet): nothing of the old take in it
    old, new = d["frame_index"][take == 0], d["frame_index"][take == 1]
    assert np.all(np.diff(old) == 1) and len(old) >= before
    assert np.array_equal(new, np.arange(len(new)))
    # and both decode the clip exactly (a lossless link): the new take throughout, the old one
    # while its sender ran, after its first interleaving block (whose keys partly went out
    # before the receiver listened)
    ref = positions(m)[d["frame_index"] % m.n_frames]
    err_mm = np.linalg.norm(d["positions"] - ref, axis=-1).mean(axis=-1) * 1000
    assert err_mm[take == 0][cfg.window : before].max() < 1.0
    assert err_mm[take == 1].max() < 1.0


def test_signed_stream_across_processes_and_an_unsigned_intruder(
    nodes: Nodes, tmp_path: Path
) -> None:
    key = tmp_path / "key"
    key.write_bytes(b"a pre-shared key of 32 bytes...!")
    url = f"udp://127.0.0.1:{free_udp_port()}"
    rx = _recorder(nodes, url, 90, "--key", str(key))
    # no key: every packet must be refused
    intruder = _sender(nodes, "builtin:jump", url, "interactive", "--loop")
    tx = _sender(nodes, "builtin:flip", url, "interactive", "--key", str(key), "--loop")
    rx.finish()
    tx.interrupt()
    intruder.interrupt()
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == 90 and st["sessions"] == 1
    assert st["packets_forged"] > 0  # the intruder's packets
    assert _mpjpe_against_clip(tmp_path / "r.npz", "builtin:flip") < 1.0
