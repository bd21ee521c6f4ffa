"""The VMC sink in process: bundles read back with python-osc rebuild the frame (unmapped
joints folded into the next mapped bone), --vmc-map overrides, one port per performer."""

from __future__ import annotations

import socket
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from pythonosc.osc_packet import OscPacket
from scipy.spatial.transform import Rotation

from codec.errors import ConfigError
from codec.skeleton import forward_kinematics
from codec.stream import OutputFrame, preset
from node.sources import load_motion
from node.vmc_sink import BoneMap, VmcSink, build_bundle, parse_target

M = np.diag([-1.0, 1.0, 1.0])


def _frames(path: str, n: int = 3) -> tuple[object, list[OutputFrame]]:
    m = load_motion(path, fps=30).slice(0, n)
    pos, _ = forward_kinematics(m)
    j = m.skeleton.n_joints
    out = [
        OutputFrame(
            i, pos[i], m.rotations[i], pos[i, 0], np.zeros(1, np.int8), np.zeros(j, np.int8), pos[i]
        )
        for i in range(n)
    ]
    return m, out


def _read(dgram: bytes) -> dict[str, tuple]:
    out: dict[str, tuple] = {}
    for tm in OscPacket(dgram).messages:
        msg = tm.message
        if msg.address == "/VMC/Ext/Bone/Pos":
            out[msg.params[0]] = tuple(msg.params[1:])
        else:
            out[msg.address] = tuple(msg.params)
    return out


def test_bundle_rebuilds_the_frame_through_unmapped_joints(data_dir: Path) -> None:
    """03_03 has joints no humanoid bone takes (lButtock between hip and lThigh): their
    rotation folds into the next mapped bone, so FK of the bundle's local transforms gives
    every mapped joint's position."""
    m, frames = _frames(str(data_dir / "03_03.bvh"))
    bmap = BoneMap(m.skeleton, None)  # type: ignore[attr-defined]
    names = list(m.skeleton.names)  # type: ignore[attr-defined]
    joint_of = {bone: j for j, _, bone in bmap.bones}
    parent_of = {bone: p for _, p, bone in bmap.bones}
    bone_of = {j: bone for j, _, bone in bmap.bones}
    assert "lButtock" not in {names[j] for j in joint_of.values()}
    for f in frames:
        got = _read(build_bundle(bmap, f, 30.0))
        assert got["/VMC/Ext/T"] == (pytest.approx(f.index / 30),)
        glob: dict[str, np.ndarray] = {}
        pos: dict[str, np.ndarray] = {}
        for _, p, bone in bmap.bones:  # skeleton order: parents first
            v = got[bone]
            r = M @ Rotation.from_quat(v[3:]).as_matrix() @ M
            local = M @ np.array(v[:3])
            if p < 0:
                glob[bone], pos[bone] = r, local
            else:
                pb = bone_of[parent_of[bone]]
                glob[bone] = glob[pb] @ r
                pos[bone] = pos[pb] + glob[pb] @ local
        for bone, j in joint_of.items():
            np.testing.assert_allclose(pos[bone], f.positions[j], atol=1e-5)


def test_map_override_and_a_skeleton_without_hips(data_dir: Path) -> None:
    m, frames = _frames(str(data_dir / "03_03.bvh"), 1)
    bmap = BoneMap(m.skeleton, {"abdomen": None, "chest": "Spine"})  # type: ignore[attr-defined]
    got = _read(build_bundle(bmap, frames[0], 30.0))
    assert "Spine" in got and "Chest" not in got
    with pytest.raises(ConfigError, match="Hips"):
        BoneMap(m.skeleton, {"hip": None})  # type: ignore[attr-defined]
    for bad in ("host", "host:0", ":9", "h:x"):
        with pytest.raises(ConfigError, match="HOST:PORT"):
            parse_target(bad)


def _two_ports() -> tuple[socket.socket, socket.socket]:
    for _ in range(50):
        a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        a.bind(("127.0.0.1", 0))
        b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            b.bind(("127.0.0.1", a.getsockname()[1] + 1))
        except OSError:
            a.close()
            b.close()
            continue
        return a, b
    raise AssertionError("no two consecutive free ports")


def test_one_port_per_performer() -> None:
    m, frames = _frames("builtin:walk", 2)
    a, b = _two_ports()
    try:
        sink = VmcSink(f"127.0.0.1:{a.getsockname()[1]}")
        takes = {
            name: SimpleNamespace(
                index=i,
                config=preset("interactive", m.skeleton, performer=name),  # type: ignore[attr-defined]
            )
            for i, name in enumerate(("alice", "bob"))
        }
        sink.add(frames, lambda f: takes["alice"])  # type: ignore[arg-type,return-value]
        sink.add(frames[:1], lambda f: takes["bob"])  # type: ignore[arg-type,return-value]
        sink.add(frames[1:], lambda f: takes["alice"])  # type: ignore[arg-type,return-value]
        time.sleep(0.2)
        counts = sink.close()
        assert counts["bundles_sent"] == 4
        for s, n in ((a, 3), (b, 1)):
            s.settimeout(2)
            got = [_read(s.recv(65536)) for _ in range(n)]
            assert all("Hips" in g for g in got)
    finally:
        a.close()
        b.close()
