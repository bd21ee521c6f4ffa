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
from tests.node._procs import CLI, Nodes, free_udp_port


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=str)
def test_a_signal_writes_everything_received(
    nodes: Nodes, tmp_path: Path, sig: signal.Signals
) -> None:
    port = free_udp_port()
    out, npz, stats = tmp_path / "o.bvh", tmp_path / "p.npz", tmp_path / "s.json"
    rx = nodes.start(
        "recv",
        "--link",
        f"udp://127.0.0.1:{port}",
        "-o",
        str(out),
        "--positions",
        str(npz),
        "--stats-json",
        str(stats),
        ready=True,
        tty=True,
    )
    rx.wait_ready()
    link = f"udp://127.0.0.1:{port}"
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
