"""The VMC source's frame assembly on datagrams built with python-osc: any subset of humanoid
bones that forms a tree from Hips, bundles or single messages, frame markers, the sender's
clock, and garbage of every kind counted and ignored; the resampler's ticks."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from codec.errors import ConfigError
from node.vmc_source import (
    MAX_DATAGRAM_BYTES,
    MAX_DEPTH,
    MAX_ELEMENTS,
    LiveFrame,
    VmcFrames,
    VmcSource,
    parse_vmc_url,
)

IDENTITY = (0.0, 0.0, 0.0, 1.0)
# a small avatar without Chest or LeftShoulder (Unity local positions, metres)
BONES = {
    "Hips": (0.0, 1.0, 0.0),
    "Spine": (0.0, 0.1, 0.0),
    "UpperChest": (0.0, 0.3, 0.0),
    "Neck": (0.0, 0.2, 0.0),
    "Head": (0.0, 0.1, 0.0),
    "LeftUpperArm": (-0.2, 0.15, 0.0),  # Unity -X: the avatar's left
    "LeftLowerArm": (-0.3, 0.0, 0.0),
    "LeftUpperLeg": (-0.1, -0.05, 0.0),
    "RightUpperLeg": (0.1, -0.05, 0.0),
}


def message(address: str, *args: object) -> bytes:
    mb = OscMessageBuilder(address)
    for a in args:
        mb.add_arg(a)  # type: ignore[arg-type]
    return mb.build().dgram


def bundle(*contents: bytes) -> bytes:
    bb = OscBundleBuilder(IMMEDIATELY)
    for c in contents:
        bb.add_content(OscMessage(c))
    return bb.build().dgram


def raw_bundle(*contents: bytes) -> bytes:
    """A bundle framed by hand (for contents python-osc would not build)."""
    out = b"#bundle\x00" + struct.pack(">q", 1)
    for c in contents:
        out += struct.pack(">i", len(c)) + c
    return out


def bone(name: str, pos: tuple[float, ...], q: tuple[float, ...] = IDENTITY) -> bytes:
    return message("/VMC/Ext/Bone/Pos", name, *pos, *q)


def frame(t: float | None = None, **rot: tuple[float, ...]) -> bytes:
    head = [message("/VMC/Ext/OK", 1)]
    if t is not None:
        head.append(message("/VMC/Ext/T", float(t)))
    return bundle(*head, *(bone(b, p, rot.get(b, IDENTITY)) for b, p in BONES.items()))


def test_subset_skeleton_and_positions() -> None:
    fr = VmcFrames()
    fr.handle(frame(), 1.0)
    # the first frame is complete only at the next frame's marker (a sender may split a
    # frame over several bundles, and the skeleton is fixed by it)
    assert fr.skeleton is None
    fr.handle(frame(), 1.1)
    sk = fr.skeleton
    assert sk is not None and fr.counts["frames"] == 2
    assert fr.frames[0].stamp == 1.0  # stamped when its bones came
    parent = {sk.names[j]: sk.names[p] for j, p in enumerate(sk.parents) if p >= 0}
    assert parent["UpperChest"] == "Spine"  # no Chest: the nearest present ancestor
    assert parent["LeftUpperArm"] == "UpperChest"  # no LeftShoulder
    ends = {n for n in sk.names if n.endswith("_End")}
    assert ends == {"Head_End", "LeftLowerArm_End", "LeftUpperLeg_End", "RightUpperLeg_End"}
    f = fr.frames[-1]
    names = list(sk.names)
    # identity rotations: a bone's position is the sum of its (mirrored) local positions
    np.testing.assert_allclose(f.positions[names.index("Head")], [0.0, 1.7, 0.0], atol=1e-6)
    np.testing.assert_allclose(
        f.positions[names.index("LeftLowerArm")], [0.5, 1.55, 0.0], atol=1e-6
    )


def test_rotations_and_root() -> None:
    """A Unity quarter turn of the Hips about Y, a root moved along Unity +X: in ours the
    root sits at -X and the spine turned the mirrored way."""
    fr = VmcFrames()
    fr.handle(frame(), 0.0)
    s = math.sqrt(0.5)
    dgram = bundle(
        message("/VMC/Ext/OK", 1),
        message("/VMC/Ext/Root/Pos", "root", 2.0, 0.0, 0.0, *IDENTITY),
        *(bone(b, p, (0.0, s, 0.0, s) if b == "Hips" else IDENTITY) for b, p in BONES.items()),
    )
    fr.handle(dgram, 0.1)
    f = fr.frames[-1]
    names = list(fr.skeleton.names)  # type: ignore[union-attr]
    hips = f.positions[names.index("Hips")]
    np.testing.assert_allclose(hips, [-2.0, 1.0, 0.0], atol=1e-6)
    # Unity's +90 deg about Y takes the avatar's left (-X) to +Z; ours (mirrored: -90 deg)
    # takes its left (+X) to the same +Z
    left_leg = f.positions[names.index("LeftUpperLeg")] - hips
    np.testing.assert_allclose(left_leg, [0.0, -0.05, 0.1], atol=1e-6)
    assert f.root_rotation is not None


def test_single_messages_and_markers() -> None:
    """Unbundled messages, one per datagram: frames close at OK, at T, or when a bone comes
    again; bones a frame leaves out keep their value."""
    fr = VmcFrames()
    for b, p in BONES.items():
        fr.handle(bone(b, p), 0.0)
    assert fr.skeleton is None  # not complete until a marker or a repeated bone
    fr.handle(message("/VMC/Ext/OK", 1), 0.01)
    assert fr.skeleton is not None and fr.counts["frames"] == 1
    fr.handle(bone("Hips", (0.0, 1.2, 0.0)), 0.02)  # only the hips move
    fr.handle(message("/VMC/Ext/T", 1.0), 0.03)
    assert fr.counts["frames"] == 2
    fr.handle(bone("Hips", (0.0, 1.3, 0.0)), 0.04)
    fr.handle(bone("Head", (0.0, 0.5, 0.0)), 0.04)  # bone lengths are the first frame's
    fr.handle(bone("Hips", (0.0, 1.4, 0.0)), 0.05)  # a repeat: the frame before closes
    assert fr.counts["frames"] == 3
    names = list(fr.skeleton.names)
    np.testing.assert_allclose(fr.frames[-1].positions[names.index("Head")][1], 2.0, atol=1e-6)
    # a full frame in one bundle closes at the end of its datagram
    fr.handle(frame(), 0.06)
    assert fr.counts["frames"] == 5


def test_sender_clock_takes_the_jitter_out() -> None:
    fr = VmcFrames()
    jitter = [0.0, 0.012, 0.003, 0.020, 0.001, 0.0, 0.015]
    for k, j in enumerate(jitter):
        fr.handle(frame(t=k / 30), 100.0 + k / 30 + j)
    stamps = np.array([f.stamp for f in fr.frames])
    # the least delayed frames (offset 0) set the clock: every stamp on the 30 Hz grid, but
    # for the offset's allowed creep (CLOCK_LEAK: 1 ms a second)
    np.testing.assert_allclose(np.diff(stamps), 1 / 30, atol=5e-4)
    assert stamps[0] == pytest.approx(100.0)
    fr.handle(frame(t=0.0), 200.0)  # the sender restarted: its clock is taken again
    assert fr.frames[-1].stamp == pytest.approx(200.0)


def test_garbage_is_counted_and_ignored() -> None:
    fr = VmcFrames()
    nan = float("nan")
    bad = {
        "bad_args": [
            bone("Head", (nan, 0.0, 0.0)),
            message("/VMC/Ext/Bone/Pos", "Head", "x", 0.0, 0.0, *IDENTITY),
            message("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.0),
            message("/VMC/Ext/Bone/Pos", "Head", True, 0.0, 0.0, *IDENTITY),
            bone("Head", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),
            bone("Head", (1e6, 0.0, 0.0)),
            message("/VMC/Ext/Root/Pos", "root", 0.0),
            message("/VMC/Ext/T", "soon"),
        ],
        "unknown_bones": [bone("Tail", (0.0, 0.1, 0.0)), bone("hips", (0.0, 1.0, 0.0))],
        "oversized": [
            b"\x00" * (MAX_DATAGRAM_BYTES + 1),
            raw_bundle(*[message("/VMC/Ext/OK", 1)] * (MAX_ELEMENTS + 1)),
        ],
        "bad_type": [
            message("/VMC/Ext/Bone/Pos", b"blob"),
            raw_bundle(b"/x\x00\x00,r\x00\x00" + b"\x00" * 4),
        ],
        "bundle_too_deep": [],
        "malformed": [b"#bundle\x00", b"\xff\xfe", raw_bundle(b"/x")[:-1] + b"\x01\x02\x03"],
        "other_addresses": [message("/VMC/Ext/Blend/Val", "A", 1.0)],
    }
    deep = message("/VMC/Ext/OK", 1)
    for _ in range(MAX_DEPTH + 1):
        deep = raw_bundle(deep)
    bad["bundle_too_deep"].append(deep)
    fr.handle(frame(), 0.0)
    for dgrams in bad.values():
        for d in dgrams:
            fr.handle(d, 0.01)
    fr.handle(frame(), 0.02)
    for reason, dgrams in bad.items():
        assert fr.counts[reason] == len(dgrams), (reason, dict(fr.counts))
    assert fr.counts["frames"] == 2 and np.isfinite(fr.frames[-1].positions).all()
    fr.handle(bundle(bone("LeftHand", (0.0, 0.0, 0.0))), 0.03)  # not in the skeleton
    assert fr.counts["unexpected_bones"] == 1


def test_truncations_and_flips_never_raise() -> None:
    good = frame(t=1.0)
    fr = VmcFrames()
    rng = np.random.default_rng(0)
    for n in range(len(good)):
        fr.handle(good[:n], 0.0)
    for _ in range(300):
        b = bytearray(good)
        for i in rng.integers(0, len(b), 4):
            b[i] = int(rng.integers(0, 256))
        fr.handle(bytes(b), 0.0)
    for f in fr.frames:
        assert np.isfinite(f.positions).all()


def test_urls() -> None:
    assert parse_vmc_url("vmc://0.0.0.0:39539") == ("0.0.0.0", 39539)
    assert parse_vmc_url("vmc://[::1]:39539") == ("::1", 39539)
    for bad in ("vmc://host", "vmc://:1", "vmc://h:0", "udp://h:1", "vmc://h:99999"):
        with pytest.raises(ConfigError, match="vmc://HOST:PORT"):
            parse_vmc_url(bad)


def test_source_on_real_udp_and_its_resampler() -> None:
    """VmcSource takes datagrams from a real socket; its ticks show the newest frame stamped
    by then: a 60 Hz source on a 30 fps stream is decimated, a silent one held."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    src = VmcSource(f"vmc://127.0.0.1:{port}", lag_s=0.0)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            for k in range(3):
                out.sendto(frame(t=k / 60), ("127.0.0.1", port))
            deadline = time.monotonic() + 10
            while src.assembler.counts["frames"] < 3 and time.monotonic() < deadline:
                src.poll(time.monotonic() + 0.05)
        assert src.skeleton is not None and src.assembler.counts["frames"] == 3
        q = src.assembler.frames
        template = q[0]
        q.clear()
        for k in range(6):  # stamps on a 60 Hz grid
            q.append(LiveFrame(10.0 + k / 60, template.positions + k, None))
        got = [src.frame_at(10.0 + (k + 0.6) / 30) for k in range(5)]
        shown = [round(float(f.positions[0, 0] - template.positions[0, 0])) for f, _ in got if f]
        assert shown == [1, 3, 5, 5, 5]
        assert [new for _, new in got] == [True, True, True, False, False]
    finally:
        src.close()
