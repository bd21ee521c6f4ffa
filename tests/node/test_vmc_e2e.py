"""VMC at both ends, across processes and real UDP sockets: a VMC sender written here with
python-osc and scipy only (none of the project's VMC code) streams a CMU clip's humanoid pose
into ``mocap-node send vmc://``; a python-osc server plays the renderer behind
``mocap-node recv --vmc``."""

from __future__ import annotations

import json
import re
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_server import BlockingOSCUDPServer
from scipy.spatial.transform import Rotation

from codec.skeleton import forward_kinematics
from node.sources import load_motion
from tests.node._procs import Node, Nodes, free_udp_port

FPS = 30
# 85_14's joints (Mixamo-like, "Neo_" prefix) -> Unity humanoid bones, and each bone's parent
# in Unity's humanoid tree: written out here, independently of node.humanoid
NEO = {
    "Hips": ("Hips", None),
    "LeftUpLeg": ("LeftUpperLeg", "Hips"),
    "LeftLeg": ("LeftLowerLeg", "LeftUpperLeg"),
    "LeftFoot": ("LeftFoot", "LeftLowerLeg"),
    "LeftToeBase": ("LeftToes", "LeftFoot"),
    "RightUpLeg": ("RightUpperLeg", "Hips"),
    "RightLeg": ("RightLowerLeg", "RightUpperLeg"),
    "RightFoot": ("RightFoot", "RightLowerLeg"),
    "RightToeBase": ("RightToes", "RightFoot"),
    "Spine": ("Spine", "Hips"),
    "Spine1": ("Chest", "Spine"),
    "Spine2": ("UpperChest", "Chest"),
    "Neck": ("Neck", "UpperChest"),
    "Head": ("Head", "Neck"),
    "LeftShoulder": ("LeftShoulder", "UpperChest"),
    "LeftArm": ("LeftUpperArm", "LeftShoulder"),
    "LeftForeArm": ("LeftLowerArm", "LeftUpperArm"),
    "LeftHand": ("LeftHand", "LeftLowerArm"),
    "RightShoulder": ("RightShoulder", "UpperChest"),
    "RightArm": ("RightUpperArm", "RightShoulder"),
    "RightForeArm": ("RightLowerArm", "RightUpperArm"),
    "RightHand": ("RightHand", "RightLowerArm"),
}
BONE_PARENT = dict(NEO.values())
# Unity is left-handed: the mirror of X takes its frame to ours and back
MIRROR = np.diag([-1.0, 1.0, 1.0])


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()


def clip_pose(clip: Path, start: int, n: int) -> tuple[list[list[tuple]], dict[str, np.ndarray]]:
    """Per frame, the VMC bones (name, Unity local position, Unity quaternion x y z w); and
    the clip's global positions (ours) by humanoid bone."""
    m = load_motion(str(clip), fps=FPS).slice(start, start + n)
    P, G = forward_kinematics(m)
    index = {nm.removeprefix("Neo_"): j for j, nm in enumerate(m.skeleton.names)}
    frames = []
    for f in range(m.n_frames):
        bones = []
        for neo, (bone, parent) in NEO.items():
            j = index[neo]
            if parent is None:
                rot, pos = G[f, j], P[f, j]
            else:
                p = index[next(k for k, v in NEO.items() if v[0] == parent)]
                rot = G[f, p].T @ G[f, j]
                pos = G[f, p].T @ (P[f, j] - P[f, p])
            q = Rotation.from_matrix(MIRROR @ rot @ MIRROR).as_quat()  # Unity, x y z w
            bones.append((bone, *(MIRROR @ pos), *q))
        frames.append(bones)
    ref = {bone: P[:, index[neo]] for neo, (bone, _) in NEO.items()}
    return frames, ref


def vmc_bundle(bones: list[tuple], t: float) -> bytes:
    """VirtualMotionCapture's order: OK, T, the root, then the bones."""
    bb = OscBundleBuilder(IMMEDIATELY)

    def msg(address: str, *args: object) -> None:
        mb = OscMessageBuilder(address)
        for a in args:
            mb.add_arg(a)  # type: ignore[arg-type]
        bb.add_content(mb.build())

    msg("/VMC/Ext/OK", 1)
    msg("/VMC/Ext/T", float(t))
    msg("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    for b in bones:
        msg("/VMC/Ext/Bone/Pos", b[0], *(float(v) for v in b[1:]))
    return bb.build().dgram


def play(port: int, frames: list[list[tuple]]) -> None:
    """Send one bundle per frame at FPS, on absolute deadlines."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        t0 = time.monotonic()
        for k, bones in enumerate(frames):
            delay = t0 + k / FPS - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            s.sendto(vmc_bundle(bones, k / FPS), ("127.0.0.1", port))


def _sent_frames(text: str) -> tuple[int, int, int]:
    m = re.search(r"sent (\d+) frames.*; (\d+) from the source, (\d+) held", text)
    assert m, text[-2000:]
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


def _receiver(nodes: Nodes, link: str, *extra: str) -> Node:
    rx = nodes.start(
        "recv",
        "--link",
        link,
        "--positions",
        str(nodes.tmp_path / "r.npz"),
        "--stats-json",
        str(nodes.tmp_path / "s.json"),
        *extra,
        ready=True,
        tty=True,  # its live status line says how many frames it played
    )
    rx.wait_ready()
    return rx


@pytest.mark.parametrize(
    ("preset", "max_mm"),
    # 16-bit positions (0.5 mm steps) add up along the IK chain to about 1 mm at the tips;
    # float32 positions (paper) leave only the VMC path's own error
    [("interactive", 1.5), ("paper", 1.0)],
)
def test_vmc_sender_to_positions(nodes: Nodes, data_dir: Path, preset: str, max_mm: float) -> None:
    """python-osc VMC sender -> send vmc:// -> UDP -> recv --positions: the clip's joint
    positions within 1 mm (mean; at most ``max_mm``), every source frame exactly once, and
    the held frames after it the last pose."""
    n = 120
    frames, ref = clip_pose(data_dir / "85_14-neo.bvh", 300, n)
    link = f"udp://127.0.0.1:{free_udp_port()}"
    vmc_port = free_udp_port()
    rx = _receiver(nodes, link)
    tx = nodes.start(
        "send",
        f"vmc://127.0.0.1:{vmc_port}",
        "--link",
        link,
        "--preset",
        preset,
        # slack for a loaded machine: a frame stamped by the player's clock maps to its own
        # tick while it arrives within this lag plus half a period (latency is not tested here)
        "--source-lag-ms",
        "150",
        "--source-timeout",
        "1",
        "--quiet",
        ready=True,
    )
    tx.wait_ready()
    play(vmc_port, frames)
    text = tx.finish()
    sent, fresh, held = _sent_frames(text)
    assert (fresh, sent) == (n, n + held), text
    assert "ended by source silent for 1 s" in text  # held, then the session ended cleanly
    assert "bones 2640" in text and "frames 120" in text, text  # 22 bones x 120, no garbage
    rx.wait_status(frames=sent)
    rx.interrupt()

    d = np.load(nodes.tmp_path / "r.npz")
    names = list(d["names"])
    idx = d["frame_index"]
    assert idx[:sent].tolist() == list(range(sent))  # every frame sent, once, in order
    got = d["positions"][:sent]
    want = {b: np.concatenate([r, np.repeat(r[-1:], held, 0)]) for b, r in ref.items()}
    err = 1000.0 * np.stack(
        [np.linalg.norm(got[:, names.index(b)] - w, axis=-1) for b, w in want.items()]
    )
    print(f"VMC in -> positions out: mean {err.mean():.3f} mm, max {err.max():.3f} mm")
    assert err.mean() < 1.0 and err.max() < max_mm


class Renderer:
    """A python-osc server playing a VMC renderer: one frame per /VMC/Ext/OK (VMC's frame
    start), the messages after it belonging to it."""

    def __init__(self, port: int) -> None:
        self.frames: list[dict[str, tuple]] = []
        disp = Dispatcher()
        disp.set_default_handler(self._on)
        self.server = BlockingOSCUDPServer(("127.0.0.1", port), disp)
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.05,))
        self.thread.start()

    def _on(self, address: str, *args: object) -> None:
        if address == "/VMC/Ext/OK":
            self.frames.append({})
        elif self.frames and address == "/VMC/Ext/T":
            self.frames[-1]["T"] = args
        elif self.frames and address == "/VMC/Ext/Bone/Pos":
            self.frames[-1][str(args[0])] = args[1:]

    def close(self) -> None:
        self.server.shutdown()
        self.thread.join()
        self.server.server_close()


def test_recv_vmc_renderer(nodes: Nodes, data_dir: Path) -> None:
    """recv --vmc: every played frame arrives as a bundle; its bone rotations, applied to the
    skeleton the renderer takes from the first bundle, give the received joint positions
    within 1 mm."""
    renderer = Renderer(port := free_udp_port())
    try:
        link = f"udp://127.0.0.1:{free_udp_port()}"
        rx = _receiver(nodes, link, "--vmc", f"127.0.0.1:{port}")
        tx = nodes.start(
            "send",
            str(data_dir / "85_14-neo.bvh"),
            "--link",
            link,
            "--preset",
            "interactive",
            "--duration",
            "4",
            "--quiet",
        )
        sent = int(re.search(r"sent (\d+) frames", tx.finish()).group(1))  # type: ignore[union-attr]
        rx.wait_status(frames=sent)
        rx.interrupt()
    finally:
        time.sleep(0.2)  # the last datagrams on loopback
        renderer.close()

    d = np.load(nodes.tmp_path / "r.npz")
    names = list(d["names"])
    frames = renderer.frames
    assert len(frames) == len(d["frame_index"]) >= sent
    vmc = json.loads((nodes.tmp_path / "s.json").read_text())["vmc"]
    assert vmc["bundles_sent"] == len(frames) and "frames_dropped" not in vmc
    assert [round(f["T"][0] * FPS) for f in frames] == d["frame_index"].tolist()

    # the renderer's skeleton: the bones' local positions of the first bundle
    offsets = {b: MIRROR @ np.array(frames[0][b][:3]) for b in BONE_PARENT}
    worst = 0.0
    for f, want in zip(frames, d["positions"]):
        glob: dict[str, np.ndarray] = {}
        pos: dict[str, np.ndarray] = {}
        for bone, parent in BONE_PARENT.items():  # parents first
            r = MIRROR @ Rotation.from_quat(f[bone][3:]).as_matrix() @ MIRROR
            if parent is None:
                glob[bone], pos[bone] = r, MIRROR @ np.array(f[bone][:3])
            else:
                glob[bone] = glob[parent] @ r
                pos[bone] = pos[parent] + glob[parent] @ offsets[bone]
        for neo, (bone, _) in NEO.items():
            e = float(np.linalg.norm(pos[bone] - want[names.index(f"Neo_{neo}")]))
            worst = max(worst, e)
    print(
        f"recv --vmc: {len(frames)} bundles; FK of their rotations vs the positions: "
        f"max {worst * 1000:.4f} mm"
    )
    assert worst < 1e-3
