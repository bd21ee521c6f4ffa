"""``recv --vmc HOST:PORT``: the reconstructed pose, frame by frame, as VMC bundles for a
renderer (a game engine, a VTuber app, Blender with a VMC add-on).

Each played frame becomes one OSC bundle (python-osc builds it)::

    /VMC/Ext/OK 1
    /VMC/Ext/T <frame index / fps>              the sender's frame clock, seconds
    /VMC/Ext/Root/Pos "root" 0 0 0 0 0 0 1
    /VMC/Ext/Bone/Pos "Hips" px py pz qx qy qz qw   global position and orientation
    /VMC/Ext/Bone/Pos <bone> px py pz qx qy qz qw   local to its nearest mapped ancestor

Bones come from the stream's skeleton through the table of :func:`node.humanoid.humanoid_map`
(overridable with ``--vmc-map FILE.json``). Rotations are the receiver's IK result on that
skeleton: local to the nearest mapped ancestor, relative to the skeleton's rest pose (all
rotations identity), so a renderer's avatar whose rest pose differs (an A-pose rig against a
CMU T-pose) needs the usual retargeting. Positions are the streamed skeleton's (a renderer
may take the Hips' and ignore the rest, as VMC apps do). Everything is converted to Unity's
frame (:mod:`node.humanoid`).

Several performers: the first performer name seen (``send --performer``) goes to PORT, the
next to PORT + 1, and so on (a sender's restart keeps its port; streams without a name share
one), since a VMC renderer drives one avatar per port.

The decode loop only hands frames over (:meth:`VmcSink.add` never blocks: a full queue drops
the frame and counts it); a thread of its own builds the bundles and sends them on a
non-blocking UDP socket, counting what the network refuses.
"""

from __future__ import annotations

import argparse
import queue
import socket
import threading
from collections import Counter
from collections.abc import Callable

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from codec.errors import ConfigError
from codec.skeleton import Skeleton
from codec.stream import OutputFrame, Take

from .humanoid import (
    convert_position,
    convert_quat,
    humanoid_map,
    load_map,
    matrix_to_quat_xyzw,
)

#: frames waiting for the sender thread at most (~1 s at 60 fps); beyond, frames are dropped
QUEUE_FRAMES = 64
#: bone maps kept (one per take; several performers make several live takes)
MAX_MAPS = 32
#: performers given a port of their own at most (PORT, PORT + 1, ...); the rest share PORT
MAX_PERFORMER_PORTS = 16


def parse_target(spec: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``[v6]:PORT``) -> (host, port); ConfigError (one line) otherwise."""
    host, _, port = spec.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--vmc: expected HOST:PORT (e.g. 127.0.0.1:39539), got {spec!r}")
    return host.strip("[]"), int(port)


class BoneMap:
    """Which joints of a skeleton go out as which humanoid bones, and relative to which."""

    def __init__(self, skeleton: Skeleton, overrides: dict[str, str | None] | None) -> None:
        self.skeleton = skeleton
        mapped = humanoid_map(skeleton.names, overrides)
        hips = next(j for j, b in mapped.items() if b == "Hips")
        self.hips = hips
        bones: list[tuple[int, int, str]] = []  # (joint, mapped ancestor or -1, bone)
        for j, bone in sorted(mapped.items()):
            p = skeleton.parents[j]
            while p >= 0 and p not in mapped:
                p = skeleton.parents[p]
            if j != hips and not self._under(j, hips):
                continue  # a mapped joint outside the Hips' subtree has no place in VMC
            bones.append((j, -1 if j == hips else p, bone))
        self.bones = tuple(bones)

    def _under(self, j: int, ancestor: int) -> bool:
        p = self.skeleton.parents[j]
        while p >= 0:
            if p == ancestor:
                return True
            p = self.skeleton.parents[p]
        return False


def bone_transforms(bmap: BoneMap, frame: OutputFrame) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(bone, Unity position (3,), Unity quaternion (qx, qy, qz, qw)) of every mapped bone."""
    sk = bmap.skeleton
    glob = np.empty((sk.n_joints, 3, 3))
    for j, p in enumerate(sk.parents):
        glob[j] = frame.rotations[j] if p < 0 else glob[p] @ frame.rotations[j]
    pos = frame.positions
    out = []
    rots = np.empty((len(bmap.bones), 3, 3))
    locs = np.empty((len(bmap.bones), 3))
    for i, (j, p, _) in enumerate(bmap.bones):
        if p < 0:
            rots[i], locs[i] = glob[j], pos[j]
        else:
            rots[i] = glob[p].T @ glob[j]
            locs[i] = glob[p].T @ (pos[j] - pos[p])
    quats = convert_quat(matrix_to_quat_xyzw(rots))
    locs = convert_position(locs)
    for i, (_, _, bone) in enumerate(bmap.bones):
        out.append((bone, locs[i], quats[i]))
    return out


def build_bundle(bmap: BoneMap, frame: OutputFrame, fps: float) -> bytes:
    """The VMC bundle of one frame (see the module docstring)."""
    bb = OscBundleBuilder(IMMEDIATELY)

    def msg(address: str, *args: str | float) -> None:
        mb = OscMessageBuilder(address)
        for a in args:
            mb.add_arg(a)
        bb.add_content(mb.build())

    msg("/VMC/Ext/OK", 1)
    msg("/VMC/Ext/T", float(frame.index / fps))
    msg("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    for bone, p, q in bone_transforms(bmap, frame):
        msg("/VMC/Ext/Bone/Pos", bone, *(float(v) for v in p), *(float(v) for v in q))
    return bb.build().dgram


class VmcSink:
    """Sends every frame it is given as a VMC bundle to ``HOST:PORT`` (see the module
    docstring); ``overrides`` is a ``--vmc-map`` table (joint name -> bone or None)."""

    def __init__(self, target: str, overrides: dict[str, str | None] | None = None) -> None:
        host, port = parse_target(target)
        try:
            info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except OSError as e:
            raise OSError(f"--vmc {target}: cannot resolve {host}: {e.strerror}") from e
        self.target = target
        self._addr = info[4]
        self._port = int(info[4][1])
        self._ports: dict[str, int] = {}  # performer name -> port offset, in order seen
        self._sock = socket.socket(info[0], socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self.overrides = overrides
        self.counts: Counter[str] = Counter()
        self._maps: dict[int, BoneMap] = {}  # take index -> its bone map
        self._queue: queue.Queue[tuple[OutputFrame, Take] | None] = queue.Queue(QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._run, name="vmc-sink", daemon=True)
        self._thread.start()

    def check(self, skeleton: Skeleton) -> None:
        """Raise ConfigError now if ``skeleton`` cannot be mapped (no joint maps to Hips)."""
        BoneMap(skeleton, self.overrides)

    def add(self, frames: list[OutputFrame], take_of: Callable[[OutputFrame], Take]) -> None:
        """Hand ``frames`` over (``take_of``: the take of each, as the receive session tells
        it); never blocks."""
        for f in frames:
            try:
                self._queue.put_nowait((f, take_of(f)))
            except queue.Full:
                self.counts["frames_dropped"] += 1

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            frame, take = item
            bmap = self._maps.get(take.index)
            if bmap is None:
                try:
                    bmap = BoneMap(take.config.skeleton, self.overrides)
                except ConfigError:
                    self.counts["frames_unmapped"] += 1  # this take's skeleton has no Hips
                    continue
                if len(self._maps) >= MAX_MAPS:
                    self._maps.clear()  # old takes' maps: rebuilt if their frames come again
                self._maps[take.index] = bmap
            try:
                dgram = build_bundle(bmap, frame, take.config.fps)
            # a frame that cannot be put into a bundle costs that frame, never the thread
            # (whose end would leave close() waiting on a full queue)
            except Exception:
                self.counts["frames_unbuilt"] += 1
                continue
            try:
                self._sock.sendto(dgram, self._address(take.config.performer))
            except (BlockingIOError, InterruptedError):
                self.counts["send_dropped"] += 1  # the socket's buffer is full
            except OSError:
                self.counts["send_errors"] += 1  # e.g. nobody listening (ICMP)
            else:
                self.counts["bundles_sent"] += 1
                self.counts["bytes_sent"] += len(dgram)

    def _address(self, performer: str) -> tuple[object, ...]:
        """PORT for the first performer seen, PORT + 1 for the next, ... (one avatar per
        port, as VMC renderers take it); streams without a name share one."""
        if performer not in self._ports:
            if len(self._ports) >= MAX_PERFORMER_PORTS or self._port + len(self._ports) > 65535:
                self.counts["performers_beyond_ports"] += 1
                return tuple(self._addr)
            self._ports[performer] = len(self._ports)
        return (self._addr[0], self._port + self._ports[performer], *self._addr[2:])

    def close(self) -> dict[str, int]:
        """Send what is queued, stop the thread; the counts."""
        try:
            self._queue.put(None, timeout=5.0)
        except queue.Full:
            self.counts["close_timeouts"] += 1
        self._thread.join(5.0)
        self._sock.close()
        return dict(self.counts)


def add_vmc_args(p: argparse.ArgumentParser) -> None:
    """recv's ``--vmc`` and ``--vmc-map``."""
    p.add_argument(
        "--vmc",
        metavar="HOST:PORT",
        help="also send every played frame to a VMC renderer as an OSC bundle over UDP "
        "(root and humanoid bones, local rotations from the IK; see README 'Live: sources "
        "and VMC')",
    )
    p.add_argument(
        "--vmc-map",
        metavar="FILE.json",
        help="joint name -> humanoid bone (or null) entries that override the built-in "
        'table for --vmc, e.g. {"hip": "Hips", "abdomen": "Spine"}',
    )


def open_vmc_sink(args: argparse.Namespace) -> VmcSink | None:
    """The sink ``--vmc`` asks for (its map file read and checked now), or None."""
    if args.vmc_map and not args.vmc:
        raise ConfigError("--vmc-map needs --vmc HOST:PORT")
    if not args.vmc:
        return None
    return VmcSink(args.vmc, load_map(args.vmc_map) if args.vmc_map else None)
