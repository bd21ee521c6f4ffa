"""Every way `recv` ends writes what it has: Ctrl-C, SIGTERM, SIGHUP; an output it cannot
write is an error before it listens, not a lost recording at exit."""

from __future__ import annotations

import json
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from codec.formats import read_bvh
from tests.node._procs import CLI, Node, Nodes, free_udp_port


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()


def _recording(nodes: Nodes, link: str, *extra: str) -> Node:
    """recv on ``link`` writing p.npz and s.json (and ``extra``) with its live status line,
    returned once it listens."""
    tmp = nodes.tmp_path
    rx = nodes.start(
        "recv",
        "--link",
        link,
        "--positions",
        str(tmp / "p.npz"),
        "--stats-json",
        str(tmp / "s.json"),
        *extra,
        ready=True,
        tty=True,
    )
    rx.wait_ready()
    return rx


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=str)
def test_a_signal_writes_everything_received(
    nodes: Nodes, tmp_path: Path, sig: signal.Signals
) -> None:
    link = f"udp://127.0.0.1:{free_udp_port()}"
    out, npz, stats = tmp_path / "o.bvh", tmp_path / "p.npz", tmp_path / "s.json"
    rx = _recording(nodes, link, "-o", str(out))
    tx = nodes.start("send", "builtin:walk", "--link", link, "--preset", "interactive", "--quiet")
    rx.wait_status(frames=40)
    rx.proc.send_signal(sig)
    text = rx.finish(60)
    st = json.loads(stats.read_text())
    assert st["ended_by"] == sig.name
    assert st["frames"] >= 40
    motion = read_bvh(out)
    assert motion.n_frames == st["frames"]
    d = np.load(npz)
    assert d["positions"].shape == (st["frames"], motion.skeleton.n_joints, 3)
    assert np.isfinite(d["positions"]).all()
    assert np.array_equal(d["frame_index"], np.arange(len(d["frame_index"])) + d["frame_index"][0])
    assert "wrote" in text and "Traceback" not in text
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary files are gone
    tx.kill()


@pytest.mark.parametrize("flag", ["-o", "--positions", "--stats-json"])
def test_an_unwritable_output_is_an_error_before_listening(tmp_path: Path, flag: str) -> None:
    ready = tmp_path / "ready"
    port = free_udp_port()
    bad = tmp_path / "no-such-dir" / "out.x"
    r = subprocess.run(
        [*CLI, "recv", "--link", f"udp://127.0.0.1:{port}", flag, str(bad), "--duration", "5"]
        + ["--ready-file", str(ready)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot write" in lines[0] and str(bad) in lines[0], r.stderr
    assert not ready.exists()  # it never listened


def test_a_link_that_dies_mid_stream_ends_the_take_with_its_outputs(
    nodes: Nodes, tmp_path: Path
) -> None:
    """socket:// to a TCP relay that hangs up on the receiver: with reconnect off the link
    fails at once, and recv writes what it has and exits 0 (it used to lose everything)."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    conns: list[socket.socket] = []
    hang_up = threading.Event()

    def relay() -> None:
        server.settimeout(30)
        rx_conn, _ = server.accept()  # the receiver connects first (the test waits for it)
        tx_conn, _ = server.accept()
        conns.extend([rx_conn, tx_conn])
        tx_conn.settimeout(0.2)
        while not hang_up.is_set():
            try:
                data = tx_conn.recv(65536)
            except TimeoutError:
                continue
            if not data:
                break
            rx_conn.sendall(data)
        rx_conn.close()

    th = threading.Thread(target=relay, daemon=True)
    th.start()
    npz, stats = tmp_path / "p.npz", tmp_path / "s.json"
    rx = _recording(nodes, f"socket://127.0.0.1:{port}?reconnect=0")
    nodes.start(
        "send",
        "builtin:walk",
        "--link",
        f"socket://127.0.0.1:{port}",
        "--preset",
        "radio",
        "--loop",
        "--quiet",
    )
    rx.wait_status(frames=30)
    hang_up.set()
    text = rx.finish(60)
    th.join(10)
    for c in conns:
        c.close()
    server.close()
    st = json.loads(stats.read_text())
    assert st["ended_by"].startswith("link failed"), st["ended_by"]
    assert "link failed" in text and "Traceback" not in text
    d = np.load(npz)
    assert len(d["positions"]) == st["frames"] >= 30
