"""Sender, relay and receiver as separate processes over real links."""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest

from codec.skeleton import positions
from codec.stream import preset
from node.sources import load_motion
from sim.channel import parse_loss
from sim.experiment import simulate_stream

CLI = [sys.executable, "-m", "node.cli"]


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CLI, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _finish(p: subprocess.Popen[str], timeout: float = 90) -> str:
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
        raise AssertionError(f"process did not finish: {err[-2000:]}") from None
    assert p.returncode == 0, err[-2000:]
    return err


def _recorder(link: str, frames: int, tmp_path: Path) -> subprocess.Popen[str]:
    """A receiver that stops after ``frames`` frames, writing r.npz and s.json."""
    return _start(
        "recv",
        "--link",
        link,
        "--frames",
        str(frames),
        "--positions",
        str(tmp_path / "r.npz"),
        "--stats-json",
        str(tmp_path / "s.json"),
        "--quiet",
    )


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


def test_udp_through_the_relay_matches_the_simulator(tmp_path: Path) -> None:
    a, b = _port(), _port()
    frames = 240
    rx = _recorder(f"udp://127.0.0.1:{b}", frames, tmp_path)
    relay = _start(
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
        "40",
    )
    time.sleep(1.5)
    tx = _start(
        "send",
        "builtin:flip",
        "--link",
        f"udp://127.0.0.1:{a}",
        "--preset",
        "interactive",
        "--duration",
        "12",
        "--quiet",
    )
    _finish(rx)
    _finish(tx)
    relay.send_signal(signal.SIGINT)
    _finish(relay)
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


def test_serial_radio_over_a_pty_pair_at_115200_baud(tmp_path: Path) -> None:
    br = PtyBridge()
    try:
        frames = 150
        rx = _recorder(f"serial://{br.names[1]}?baud=115200", frames, tmp_path)
        time.sleep(1.5)
        tx = _start(
            "send",
            "builtin:walk",
            "--link",
            f"serial://{br.names[0]}?baud=115200",
            "--preset",
            "radio",
            "--duration",
            "10",
            "--quiet",
        )
        _finish(rx)
        err = _finish(tx)
        assert "WARNING" not in err, err  # the radio preset fits 115200 baud
    finally:
        br.close()
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == frames and st["deadline_misses"] == 0
    assert _mpjpe_against_clip(tmp_path / "r.npz", "builtin:walk") < 1.0  # lossless link


def test_can_fd_over_python_can_udp_multicast(tmp_path: Path) -> None:
    pytest.importorskip("msgpack", reason="python-can[multicast] is not installed")
    url = "can://udp_multicast/239.74.163.2?hop_limit=0&id=42"
    frames = 120
    rx = _recorder(url, frames, tmp_path)
    time.sleep(1.5)
    tx = _start(
        "send",
        "builtin:jump",
        "--link",
        url,
        "--preset",
        "interactive",
        "--duration",
        "9",
        "--quiet",
    )
    _finish(rx)
    _finish(tx)
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == frames
    assert _mpjpe_against_clip(tmp_path / "r.npz", "builtin:jump") < 1.0


def test_late_join_and_sender_restart(tmp_path: Path) -> None:
    port = _port()
    url = f"udp://127.0.0.1:{port}"
    tx = _start(
        "send", "builtin:flip", "--link", url, "--preset", "interactive", "--loop", "--quiet"
    )
    time.sleep(4.0)
    rx = _start(
        "recv",
        "--link",
        url,
        "--duration",
        "9",
        "--stats-json",
        str(tmp_path / "s.json"),
        "--positions",
        str(tmp_path / "r.npz"),
        "--quiet",
    )
    time.sleep(5.0)
    tx.send_signal(signal.SIGINT)  # sender stops; a new one (new session id) takes over
    _finish(tx)
    restart_at = time.monotonic()
    tx2 = _start(
        "send", "builtin:flip", "--link", url, "--preset", "interactive", "--loop", "--quiet"
    )
    _finish(rx)
    tx2.send_signal(signal.SIGINT)
    _finish(tx2)
    st = json.loads((tmp_path / "s.json").read_text())
    # late join: the first frame within 1 s of the receiver listening
    assert st["first_frame_s"] is not None and st["first_frame_s"] <= 1.0, st
    takes = st["takes"]
    assert len(takes) == 2 and takes[0]["session"] != takes[1]["session"]
    # the new take opens within 1 s of the new sender's first packet (the carousel repeats
    # every 0.5 s), and plays from then on after the preset's latency (0.97 s) plus margin
    t2 = takes[1]
    assert t2["first_packet_at"] >= restart_at
    assert t2["config_at"] - t2["first_packet_at"] <= 1.0
    assert t2["first_frame_at"] - t2["config_at"] <= 0.97 + 0.1 + 0.3
    d = np.load(tmp_path / "r.npz")
    assert set(np.unique(d["take"])) == {0, 1}
    # nothing of the old take inside the new one: frame counters restart with the new session
    new = d["frame_index"][d["take"] == 1]
    assert new.min() < 60


def test_signed_stream_across_processes_and_an_unsigned_intruder(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_bytes(b"a pre-shared key of 32 bytes...!")
    port = _port()
    url = f"udp://127.0.0.1:{port}"
    rx = _start(
        "recv",
        "--link",
        url,
        "--frames",
        "90",
        "--key",
        str(key),
        "--stats-json",
        str(tmp_path / "s.json"),
        "--positions",
        str(tmp_path / "r.npz"),
        "--quiet",
    )
    time.sleep(1.5)
    intruder = _start(
        "send",
        "builtin:jump",
        "--link",
        url,
        "--preset",
        "interactive",
        "--duration",
        "8",
        "--quiet",
    )  # no key: every packet must be refused
    tx = _start(
        "send",
        "builtin:flip",
        "--link",
        url,
        "--preset",
        "interactive",
        "--key",
        str(key),
        "--duration",
        "8",
        "--quiet",
    )
    _finish(rx)
    _finish(tx)
    _finish(intruder)
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == 90 and st["sessions"] == 1
    assert st["packets_forged"] > 0  # the intruder's packets
    assert _mpjpe_against_clip(tmp_path / "r.npz", "builtin:flip") < 1.0
