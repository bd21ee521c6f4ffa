"""Keyed streams against replays, across processes: a ``mocap-node recv --key`` process on
real loopback UDP, fed by genuine senders (``mocap-node send --key`` or a signing encoder in
this process) and by an attacker who replays what it recorded.

Every wait is on something observable: the receiver's ready file, its socket's receive
queue draining (``/proc/net/udp``), a sender's exit, or the wall clock passing the
freshness tolerance (the defence under test is a clock check, so the test waits on the
clock)."""

from __future__ import annotations

import heapq
import json
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from codec.auth import MAX_AGE_S, Signer
from codec.skeleton import positions
from codec.stream import StreamEncoder, preset
from node.sources import load_motion

pytestmark = pytest.mark.skipif(
    not Path("/proc/net/udp").exists(), reason="waits on /proc/net/udp (Linux)"
)

CLI = [sys.executable, "-m", "node.cli"]
KEY = b"correct horse battery staple 0123"
WAIT_S = 30.0  # generous: a loaded machine is slow to start a Python process
# recv reads what is queued, then handles it: once its socket's queue is empty, this is
# longer than handling the last few datagrams takes
HANDLED_S = 0.3


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rx_queue(port: int) -> int | None:
    """Bytes queued on the loopback UDP socket bound to ``port`` (None: no such socket)."""
    want = f"0100007F:{port:04X}"
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[1] == want and f[2] == "00000000:0000":
            return int(f[4].split(":")[1], 16)
    return None


class _Recv:
    """``mocap-node recv --key`` on a fresh loopback port; returned once its link is open."""

    def __init__(self, tmp: Path, *extra: str) -> None:
        (tmp / "key").write_bytes(KEY)
        self.port = _free_port()
        self.stats = tmp / f"stats-{self.port}.json"
        self.npz = tmp / f"r-{self.port}.npz"
        ready = tmp / f"ready-{self.port}"
        self.proc = subprocess.Popen(
            [
                *CLI,
                "recv",
                "--link",
                f"udp://127.0.0.1:{self.port}",
                "--key",
                str(tmp / "key"),
                "--quiet",
                "--stats-json",
                str(self.stats),
                "--positions",
                str(self.npz),
                "--ready-file",
                str(ready),
                *extra,
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        self._tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        until = time.monotonic() + WAIT_S
        while not ready.exists():
            assert self.proc.poll() is None, self.proc.communicate()[1]
            assert time.monotonic() < until, "recv never became ready"
            time.sleep(0.01)

    def send(self, data: bytes) -> None:
        self._tx.sendto(data, ("127.0.0.1", self.port))

    def drained(self) -> None:
        """Return once recv has read every datagram sent so far."""
        until = time.monotonic() + WAIT_S
        while (_rx_queue(self.port) or 0) > 0:
            assert time.monotonic() < until, "recv stopped reading its socket"
            time.sleep(0.002)

    def stop(self) -> dict:
        self.drained()
        time.sleep(HANDLED_S)
        self.proc.send_signal(signal.SIGINT)
        _, err = self.proc.communicate(timeout=WAIT_S)
        self._tx.close()
        assert self.proc.returncode == 0, err
        return dict(json.loads(self.stats.read_text()))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()
        self._tx.close()


class _Live:
    """A genuine keyed sender in this process: one frame's signed packets per ``tick``."""

    def __init__(self, clip: str, max_packet_size: int = 1000, session_id: int = 0x5EED) -> None:
        self.motion = load_motion(clip, fps=30)
        self.cfg = preset("interactive", self.motion.skeleton, max_packet_size=max_packet_size)
        self.enc = StreamEncoder(self.cfg, session_id=session_id)
        self.keys = self.cfg.layout.keys_from_motion(self.motion)
        self.signer = Signer(KEY)
        self.t = 0
        self.sent: list[bytes] = []

    def tick(self) -> list[bytes]:
        t, self.t = self.t, self.t + 1
        plain = (self.enc.config_packets() if t % 15 == 0 else []) + self.enc.push(
            self.keys[t % self.motion.n_frames]
        )
        out = [self.signer.sign(p) for p in plain]
        self.sent += out
        return out

    def play(self, rx: _Recv, seconds: float) -> None:
        """Send ``seconds`` of frames at the stream's rate."""
        start = time.monotonic()
        for i in range(round(seconds * self.cfg.fps)):
            delay = start + i / self.cfg.fps - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for p in self.tick():
                rx.send(p)


Recvs = Callable[..., _Recv]


@pytest.fixture
def recvs(tmp_path: Path) -> Iterator[Recvs]:
    started: list[_Recv] = []

    def start(*extra: str) -> _Recv:
        started.append(_Recv(tmp_path, *extra))
        return started[-1]

    yield start
    for r in started:
        r.kill()


def _wait_stale(signed_at: float) -> None:
    """Wait until packets signed at ``signed_at`` (time.time()) fail the freshness check."""
    delay = signed_at + MAX_AGE_S + 0.5 - time.time()
    if delay > 0:
        time.sleep(delay)


def test_a_replay_from_across_the_sequence_wrap_is_refused(recvs: Recvs) -> None:
    rx = recvs()
    live = _Live("builtin:flip", max_packet_size=40)  # 27 packets a frame
    # 32,800 genuine packets as fast as recv reads them (nothing lost: the newest it has
    # seen is the newest sent)
    while len(live.sent) < 32_800:
        for p in live.tick():
            rx.send(p)
        if live.t % 4 == 0:
            rx.drained()
    rx.drained()
    n_before = len(live.sent)
    # recorded 32,770 packets before the newest: 16-bit extension takes it for 32,766 ahead
    rx.send(live.sent[-1 - 32_770])
    live.play(rx, 2.0)  # then the genuine stream goes on
    st = rx.stop()
    assert len(live.sent) - n_before > 1500
    assert st["packets_received"] == len(live.sent) + 1
    assert st["packets_forged"] == 0
    # the replay, and no genuine packet after it (recv's packets_rejected also counts the
    # fast phase's frames that were too far ahead of its playout clock: not a signing matter)
    assert st["packets_replayed"] == 1


def _record(port: int, stop: threading.Event, into: list[tuple[float, bytes]]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        s.settimeout(0.05)
        while not stop.is_set():
            try:
                into.append((time.time(), s.recv(65536)))
            except TimeoutError:
                continue


def _send_process(tmp: Path, clip: str, port: int, seconds: float) -> subprocess.Popen:
    (tmp / "key").write_bytes(KEY)
    return subprocess.Popen(
        [
            *CLI,
            "send",
            clip,
            "--link",
            f"udp://127.0.0.1:{port}",
            "--preset",
            "interactive",
            "--key",
            str(tmp / "key"),
            "--duration",
            str(seconds),
            "--quiet",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _mpjpe_mm(npz: Path, clip: str) -> float:
    ref = positions(load_motion(clip, fps=30))
    d = np.load(npz)
    idx = d["frame_index"] % len(ref)
    return float(np.linalg.norm(d["positions"] - ref[idx], axis=-1).mean() * 1000)


def test_an_earlier_session_replayed_into_a_restarted_receiver_is_refused(
    recvs: Recvs, tmp_path: Path
) -> None:
    # the attacker records a whole keyed session (a real sender process) ...
    port = _free_port()
    stop = threading.Event()
    recorded: list[tuple[float, bytes]] = []
    rec = threading.Thread(target=_record, args=(port, stop, recorded), daemon=True)
    rec.start()
    time.sleep(0.2)  # the recorder's socket is bound before the sender starts
    old = _send_process(tmp_path, "builtin:walk", port, 1.5)
    assert old.wait(WAIT_S) == 0, old.communicate()[1]
    stop.set()
    rec.join()
    assert len(recorded) > 40
    # ... and replays it into a receiver started after it, before and during a new session
    rx = recvs()
    _wait_stale(recorded[-1][0])
    half = len(recorded) // 2
    for _, p in recorded[:half]:
        rx.send(p)
    live = _send_process(tmp_path, "builtin:flip", rx.port, 3.0)
    time.sleep(1.0)  # mid-session
    for _, p in recorded[half:]:
        rx.send(p)
    assert live.wait(WAIT_S) == 0, live.communicate()[1]
    st = rx.stop()
    assert st["packets_replayed"] == len(recorded)
    assert st["packets_forged"] == 0
    assert st["sessions"] == 1  # one take, the live one
    d = np.load(rx.npz)
    assert len(d["positions"]) > 60 and len(np.unique(d["session"])) == 1
    # every frame is the live session's: the live motion, not the old walk (the error against
    # the live clip includes recv's concealment of frames it lost or played past the end)
    live_err, old_err = _mpjpe_mm(rx.npz, "builtin:flip"), _mpjpe_mm(rx.npz, "builtin:walk")
    assert live_err < old_err / 4, (live_err, old_err, st)


def test_many_old_sessions_cannot_evict_the_live_one(recvs: Recvs) -> None:
    # the configs of 40 sessions signed earlier with the key, as recorded by an attacker
    old_sessions: list[bytes] = []
    signed_at = time.time()
    for sid in range(40):
        old = _Live("builtin:walk", session_id=0x01D0_0000 + sid)
        old_sessions += old.tick()
    rx = recvs()
    live = _Live("builtin:flip", max_packet_size=200)  # 4 packets a frame
    live.play(rx, 2.0)
    _wait_stale(signed_at)
    rx.drained()
    for p in old_sessions:
        rx.send(p)
    replays = live.sent[-100:]
    assert len(replays) == 100
    for p in replays:
        rx.send(p)
    live.play(rx, 1.0)
    st = rx.stop()
    assert st["packets_replayed"] == len(old_sessions) + len(replays)
    assert st["packets_rejected"] == st["packets_replayed"]
    assert st["sessions"] == 1


def test_jitter_of_200_ms_at_800_packets_a_second_rejects_no_genuine_packet(
    recvs: Recvs,
) -> None:
    rx = recvs("--margin-ms", "300")
    live = _Live("builtin:flip", max_packet_size=40)  # 27 packets a frame: ~810 a second
    rng = random.Random(7)
    queue: list[tuple[float, int, bytes]] = []  # (when to send, order, signed packet)
    start = time.monotonic() + 0.05
    n_frames = 4 * 30
    n = 0
    warm = 0  # packets of the encoder's first frames (it holds frames for its interleaving)
    while live.t < n_frames or queue:
        due = start + live.t / live.cfg.fps if live.t < n_frames else float("inf")
        when = min(due, queue[0][0] if queue else float("inf"))
        delay = when - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if when == due:  # signed as sent, then held 0-200 ms by the link
            if live.t == 30:
                warm = len(live.sent)
            for p in live.tick():
                heapq.heappush(queue, (time.monotonic() + rng.uniform(0, 0.2), n, p))
                n += 1
        else:
            rx.send(heapq.heappop(queue)[2])
    st = rx.stop()
    rate = (len(live.sent) - warm) / ((n_frames - 30) / live.cfg.fps)
    assert rate > 750, rate
    assert st["packets_received"] == len(live.sent)
    assert st["packets_rejected"] == 0, st["packets_replayed"]
    assert st["frames"] > 0
