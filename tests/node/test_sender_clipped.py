"""A take that leaves the quantiser's range is sent clipped, and the send node says so
(the walk at 1.3 m/s leaves `default`'s +-16.384 m after 12 s; the receiver then sees
broken bones at the edge, and its bone check refuses right decodes there)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from codec.formats import read_bvh, write_bvh
from codec.skeleton import Motion
from codec.stream import StreamEncoder, preset
from node.cli import main
from sim.synth import builtin_motion


def test_the_encoder_counts_frames_outside_the_quantiser_s_range() -> None:
    m = builtin_motion("walk", 30.0, 1.0)
    cfg = preset("default", m.skeleton)
    keys = cfg.layout.keys_from_motion(m)
    enc = StreamEncoder(cfg, session_id=1)
    for t in range(5):
        k = keys[t].copy()
        if t in (2, 4):
            k[0, 2] = cfg.quantizer.hi + 0.5 * (t - 1)  # the root 0.5 / 1.5 m past the edge
        enc.push(k)
    assert (enc.frames_clipped, enc.first_clipped) == (2, 2)


def test_send_warns_once_and_counts_the_clipped_frames(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    walk = builtin_motion("walk", 30.0, 3.0)
    tr = walk.translations.copy()
    tr[:, 0, 2] += 14.0  # the root from 14 m to 17.9 m: past 16.384 m from frame 73 on
    far = Motion(walk.skeleton, walk.fps, walk.rotations, tr, None, "far walk")
    path = tmp_path / "far.bvh"
    write_bvh(far, path)
    argv = ["send", str(path), "--link", "udp://127.0.0.1:9", "--fast", "--quiet"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("warning: frame") == 1, err
    first = int(err.split("warning: frame ")[1].split()[0])
    back = read_bvh(path)  # (what send read)
    cfg = preset("default", back.skeleton)
    past = (np.abs(cfg.layout.keys_from_motion(back)) > cfg.quantizer.hi).any(axis=(1, 2))
    assert first == int(np.flatnonzero(past)[0]) and first < 73  # (a toe leads the root)
    assert f"(the first: frame {first})" in err and "sent clipped" in err
