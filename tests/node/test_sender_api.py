"""The embedding API (node.sender.Sender): the README's example, run from the README against a
real receive session on a UDP socket; and its input checks."""

from __future__ import annotations

import os
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from codec.errors import ConfigError, InputError
from codec.skeleton import positions
from codec.stream import OutputFrame, StreamReceiver
from node.sender import Sender
from node.sources import load_motion
from tests.node._procs import free_udp_port
from transports import open_transport

# scripts/test.sh runs a copy of tests/ elsewhere and says where the source tree is
README = Path(os.environ.get("MOCAP_SOURCE_TREE", Path(__file__).resolve().parents[2])) / (
    "README.md"
)


def readme_example() -> str:
    if not README.is_file():
        pytest.skip(f"README.md not found at {README} (set MOCAP_SOURCE_TREE to the repo)")
    text = README.read_text()
    section = text.split("## Live: sources and VMC", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1 and "Sender(" in blocks[0]
    return blocks[0]


def _receive(port: int, want: int, out: list[OutputFrame], ready: threading.Event) -> None:
    # as recv does: the kernels compiled (or loaded) before the first packet, so the first
    # config does not stall the loop past the first frames' deadlines
    StreamReceiver.warm_up(load_motion("builtin:walk").skeleton)
    link = open_transport(f"udp://127.0.0.1:{port}", "recv")
    rx = StreamReceiver(margin_s=0.1)
    ready.set()
    deadline = time.monotonic() + 60
    try:
        while len(out) < want and time.monotonic() < deadline:
            pkt = link.recv(0.01)
            if pkt is not None:
                rx.handle(pkt, time.monotonic())
            out += rx.poll(time.monotonic())
    finally:
        link.close()


def test_readme_example_runs_against_a_real_receiver() -> None:
    code = readme_example()
    port = free_udp_port()
    assert "udp://127.0.0.1:9000" in code
    code = code.replace("udp://127.0.0.1:9000", f"udp://127.0.0.1:{port}")
    got: list[OutputFrame] = []
    ready = threading.Event()
    rx = threading.Thread(target=_receive, args=(port, 60, got, ready))
    rx.start()
    assert ready.wait(60)
    scope: dict[str, object] = {}
    exec(compile(code, str(README), "exec"), scope)
    rx.join(90)
    ref = positions(load_motion("builtin:walk", fps=30))[:60]
    assert [f.index for f in got[:60]] == list(range(60))
    err = np.linalg.norm(np.array([f.positions for f in got[:60]]) - ref, axis=-1) * 1000
    assert err.mean() < 1.0 and err.max() < 1.5
    # the bring-your-own-transport half: its packets decode too, on a virtual clock
    radio = scope["radio"]
    assert isinstance(radio, list) and radio
    tx = scope["tx"]
    assert isinstance(tx, Sender) and tx.frames == 60 and tx.packets_sent == 0
    rx2 = StreamReceiver(margin_s=0.0)
    frames: list[OutputFrame] = []
    for i, tick in enumerate(radio):  # each frame period's packets at its period
        for pkt in tick:
            rx2.handle(pkt, i / 30)
        frames += rx2.poll(i / 30)
    frames += rx2.finish(60)
    assert [f.index for f in frames[:60]] == list(range(60))
    err2 = np.linalg.norm(np.array([f.positions for f in frames[:60]]) - ref, axis=-1) * 1000
    assert err2.mean() < 1.0


def test_inputs_are_checked() -> None:
    m = load_motion("builtin:walk", fps=30)
    tx = Sender(m.skeleton, fps=30, preset="interactive")
    p = positions(m.slice(0, 1))[0]
    with pytest.raises(InputError, match="shape"):
        tx.push_positions(p[:-1])
    bad = p.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="finite"):
        tx.push_positions(bad)
    assert tx.frames == 0  # nothing was pushed
    assert tx.push_positions(p)  # the first frame carries the config
    tx.finish_ticks()
    with pytest.raises(ConfigError, match="finished"):
        tx.push_positions(p)
    with pytest.raises(ConfigError, match="unknown preset"):
        Sender(m.skeleton, preset="nope")


def test_fk_presets_and_signing() -> None:
    """Positions in, whatever the preset's representation: the fk baselines get IK'd keys."""
    m = load_motion("builtin:walk", fps=30)
    p = positions(m.slice(0, 3))
    tx = Sender(m.skeleton, fps=30, preset="simple", key=b"k" * 32, session_id=7)
    pkts = [pkt for f in p for pkt in tx.push_positions(f)]
    assert tx.session_id == 7 and pkts
    from codec.auth import Verifier

    rx = StreamReceiver(margin_s=0.0, verifier=Verifier(b"k" * 32))
    out: list[OutputFrame] = []
    for i, pkt in enumerate(pkts):
        rx.handle(pkt, i / 30)
        out += rx.poll(i / 30)
    out += rx.finish(3)
    assert len(out) >= 3
    err = np.linalg.norm(out[0].positions - p[0], axis=-1).max() * 1000
    assert err < 1.0
