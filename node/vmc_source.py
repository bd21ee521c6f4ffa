"""A live VMC source: the VMC protocol (OSC over UDP) as VMC-speaking capture and avatar apps
send it, turned into frames of joint positions on a humanoid skeleton.

What is read: ``/VMC/Ext/Root/Pos`` (name, px, py, pz, qx, qy, qz, qw, optionally scale and
offset, which are ignored), ``/VMC/Ext/Bone/Pos`` (humanoid bone name, the bone's *local*
position and rotation), ``/VMC/Ext/OK`` and ``/VMC/Ext/T`` (frame markers), in bundles (nested
or not) or as single messages; every other address (blend shapes, cameras, trackers) is
counted and ignored. Values are in Unity's frame and converted with :mod:`node.humanoid`.

Frames. A frame is complete when every bone of the skeleton has been updated since the last
frame (checked at the end of each datagram), at an OK or T marker after some bones, or when a
bone of the current frame comes again (the next frame has begun); bones a frame leaves out
keep their last value. Each frame is stamped on arrival (of its last bone);
where the sender also sends ``/VMC/Ext/T`` (its clock, seconds), the stamp is that time plus
the smallest arrival-minus-T offset seen (allowed to creep up by :data:`CLOCK_LEAK` s per
second for clock drift, and reset when T runs backwards or the offset jumps by over
:data:`RESYNC_S`), which takes the network's and the sender's scheduling jitter out of the
stamps. A T message belongs to the frame whose bones follow it (VirtualMotionCapture's order:
OK, T, Root, bones).

Skeleton. Built from the first complete frame that holds Hips: its humanoid bones, each hung
on its nearest present ancestor (a sender without Chest hangs UpperChest on Spine, as Unity's
transforms do when the avatar lacks the bone), with their local positions of that frame as
the bone offsets, plus an End Site after every leaf bone (half the leaf's own length along
its rest direction, 2 to 15 cm) so the receiver's IK can turn the leaf. Bones first seen
later are counted as ``unexpected_bones`` and ignored. The Hips' position comes from every
frame (root motion); the other bones' lengths are the first frame's.

Everything from the wire is checked: datagrams over :data:`MAX_DATAGRAM_BYTES` or bundles of
more than :data:`MAX_ELEMENTS` messages, malformed OSC, wrong argument types or counts,
non-finite or out-of-range numbers, non-humanoid bone names: each is counted under its reason
and the datagram or message dropped.
"""

from __future__ import annotations

import select
import socket
import struct
import time
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pythonosc.osc_message import OscMessage
from pythonosc.parsing.osc_types import ParseError, get_string

from codec.errors import ConfigError
from codec.skeleton import Motion, Skeleton, forward_kinematics

from .humanoid import (
    HUMANOID_BONES,
    HUMANOID_PARENTS,
    convert_position,
    convert_quat,
    present_parent,
    quat_xyzw_to_matrix,
)

FloatArray = NDArray[np.float64]

#: largest datagram read (a full humanoid frame with blend shapes is ~6 kB)
MAX_DATAGRAM_BYTES = 32768
#: most messages in one datagram, nested bundles included
MAX_ELEMENTS = 1024
#: deepest bundle nesting accepted
MAX_DEPTH = 4
#: largest coordinate accepted, metres (a capture volume is tens of metres)
MAX_COORD_M = 1000.0
#: datagrams read per poll turn at most, so a flood cannot keep the sender from its ticks
MAX_DATAGRAMS_PER_POLL = 2000
#: frames kept for the resampler (a few seconds at 120 Hz)
MAX_QUEUED_FRAMES = 512
#: how fast the T-to-arrival offset may creep up (s per s): follows a sender clock 0.1 % slow
CLOCK_LEAK = 1e-3
#: an offset further than this from the last one (or T running backwards): a new clock
RESYNC_S = 1.0
# OSC type tags a VMC message may carry; a datagram with any other is refused before
# python-osc parses it (it logs a warning per unknown tag, which a crafted datagram could
# turn into thousands of lines)
_TAGS = frozenset("ifdhsTFN")
_BUNDLE = b"#bundle\x00"
_REASONS = ("oversized", "bad_type", "bundle_too_deep")

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
END_SITE_MIN_M, END_SITE_MAX_M = 0.02, 0.15


@dataclass
class LiveFrame:
    """One frame of a live source, in this project's frame."""

    stamp: float  # time.monotonic() of its arrival
    positions: FloatArray  # (J, 3) global joint positions, metres
    root_rotation: FloatArray | None  # (3, 3) the root's orientation, when the source has it


def split_datagram(dgram: bytes, depth: int = 0) -> list[bytes]:
    """The message datagrams of an OSC packet (a message, or a bundle of messages and
    bundles), each message's type tags checked; ``ValueError`` with the reason otherwise."""
    if not dgram.startswith(_BUNDLE):
        _check_tags(dgram)
        return [dgram]
    if depth >= MAX_DEPTH:
        raise ValueError("bundle_too_deep")
    out: list[bytes] = []
    i = len(_BUNDLE) + 8  # the time tag: VMC frames are played on arrival
    if len(dgram) < i:
        raise ValueError("malformed")
    while i < len(dgram):
        if i + 4 > len(dgram):
            raise ValueError("malformed")
        (size,) = struct.unpack_from(">i", dgram, i)
        i += 4
        if size <= 0 or size % 4 or i + size > len(dgram):
            raise ValueError("malformed")
        out += split_datagram(dgram[i : i + size], depth + 1)
        if len(out) > MAX_ELEMENTS:
            raise ValueError("oversized")
        i += size
    return out


def _check_tags(msg: bytes) -> None:
    try:
        _, i = get_string(msg, 0)
        if i >= len(msg):
            return
        tags, _ = get_string(msg, i)
    except (ParseError, IndexError, UnicodeDecodeError) as e:
        raise ValueError("malformed") from e
    if not tags.startswith(",") or not set(tags[1:]) <= _TAGS:
        raise ValueError("bad_type")


def _numbers(params: list[object], n: int) -> FloatArray | None:
    """``n`` real, finite OSC numbers (ints or floats, not booleans) as floats, or None."""
    if len(params) < n:
        return None
    vals = params[:n]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return None
    a = np.array(vals, dtype=np.float64)
    return a if np.isfinite(a).all() else None


def _transform(params: list[object], extra: tuple[int, ...]) -> tuple[str, FloatArray] | None:
    """``name, px, py, pz, qx, qy, qz, qw`` (then ``extra`` more numbers allowed) ->
    (name, 7 values with the quaternion normalised), or None when anything is off."""
    if len(params) not in (8, *(8 + e for e in extra)) or not isinstance(params[0], str):
        return None
    v = _numbers(params[1:], len(params) - 1)
    if v is None or np.abs(v[:3]).max() > MAX_COORD_M:
        return None
    norm = float(np.linalg.norm(v[3:7]))
    if not 0.5 < norm < 1.5:  # not a rotation: garbage, not something to normalise away
        return None
    out = v[:7].copy()
    out[3:7] /= norm
    return params[0], out


class VmcFrames:
    """VMC datagrams in, frames of joint positions out (no sockets: see :class:`VmcSource`).

    ``handle(datagram, stamp)`` takes one datagram; complete frames pile up in ``frames``
    (oldest first, at most MAX_QUEUED_FRAMES); ``skeleton`` is None until the first complete
    frame with Hips; ``counts`` holds what was taken and what was dropped, by reason.
    """

    def __init__(self) -> None:
        self.skeleton: Skeleton | None = None
        self.frames: deque[LiveFrame] = deque(maxlen=MAX_QUEUED_FRAMES)
        self.counts: Counter[str] = Counter()
        self._pending: dict[str, FloatArray] = {}  # bone -> (7,) in ours, this frame
        self._pending_root: FloatArray | None = None
        self._pose: dict[str, FloatArray] = {}  # the last complete frame's bones
        self._root = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        self._bones: tuple[str, ...] = ()  # the skeleton's humanoid bones, skeleton order
        self._end_sites = 0
        self._pending_t: float | None = None  # /VMC/Ext/T of the frame being assembled
        self._offset: float | None = None  # arrival - T, the least delayed seen (decayed)
        self._last_t = 0.0
        self._last_arrival = 0.0
        self._bone_arrival = 0.0  # arrival of the newest bone of the frame being assembled

    # -- input ------------------------------------------------------------------------------
    def handle(self, dgram: bytes, stamp: float) -> None:
        self.counts["datagrams"] += 1
        if len(dgram) > MAX_DATAGRAM_BYTES:
            self.counts["oversized"] += 1
            return
        try:
            msgs = split_datagram(dgram)
        except (ValueError, struct.error) as e:
            self.counts[str(e) if str(e) in _REASONS else "malformed"] += 1
            return
        for raw in msgs:
            try:
                msg = OscMessage(raw)
                address, params = msg.address, list(msg.params)
            # python-osc's own parser on hostile bytes: whatever it raises, the message is
            # dropped and counted, never the loop stopped
            except Exception:
                self.counts["malformed"] += 1
                continue
            self._message(address, params, stamp)
        if self._bones and all(b in self._pending for b in self._bones):
            self._close_frame(stamp)

    def _message(self, address: str, params: list[object], stamp: float) -> None:
        if address == "/VMC/Ext/Bone/Pos":
            t = _transform(params, ())
            if t is None:
                self.counts["bad_args"] += 1
                return
            name, v = t
            if name not in HUMANOID_PARENTS:
                self.counts["unknown_bones"] += 1
                return
            if self.skeleton is not None and name not in self._pose:
                self.counts["unexpected_bones"] += 1
                return
            if name in self._pending:  # the next frame has begun
                self._close_frame(self._bone_arrival)
            self._pending[name] = _to_ours(v)
            self._bone_arrival = stamp
            self.counts["bones"] += 1
        elif address == "/VMC/Ext/Root/Pos":
            root = _transform(params, (3, 6))
            if root is None:
                self.counts["bad_args"] += 1
                return
            self._pending_root = _to_ours(root[1])
        elif address in ("/VMC/Ext/OK", "/VMC/Ext/T"):
            sent_at = None
            if address == "/VMC/Ext/T":
                n = _numbers(params, 1)
                if n is None or len(params) != 1 or not 0 <= n[0] < 1e9:
                    self.counts["bad_args"] += 1
                    return
                sent_at = float(n[0])
            if self._pending:
                self._close_frame(self._bone_arrival)
            if sent_at is not None:
                self._pending_t = sent_at
        else:
            self.counts["other_addresses"] += 1

    # -- frames -----------------------------------------------------------------------------
    def _dejitter(self, arrival: float) -> float:
        """The frame's stamp: on arrival, or by the sender's clock when it sent T."""
        t, self._pending_t = self._pending_t, None
        if t is None:
            return arrival
        d = arrival - t
        if self._offset is None or t < self._last_t or abs(d - self._offset) > RESYNC_S:
            self._offset = d
        else:
            creep = CLOCK_LEAK * max(0.0, arrival - self._last_arrival)
            self._offset = min(self._offset + creep, d)
        self._last_t, self._last_arrival = t, arrival
        return t + self._offset

    def _close_frame(self, arrival: float) -> None:
        stamp = self._dejitter(arrival)
        pending, self._pending = self._pending, {}
        if self._pending_root is not None:
            self._root, self._pending_root = self._pending_root, None
        if self.skeleton is None:
            if "Hips" not in pending:
                self.counts["frames_without_hips"] += 1
                return
            self._pose = pending
            self._build_skeleton()
        else:
            self._pose.update(pending)
        if len(self.frames) == self.frames.maxlen:
            self.counts["frames_overflowed"] += 1  # the oldest, never shown, goes
        self.frames.append(self._frame(stamp))
        self.counts["frames"] += 1

    def _build_skeleton(self) -> None:
        bones = [b for b in HUMANOID_BONES if b in self._pose]  # parents first
        index = {b: i for i, b in enumerate(bones)}
        names: list[str] = []
        parents: list[int] = []
        offsets: list[FloatArray] = []
        channels: list[tuple[str, ...]] = []
        for b in bones:
            p = present_parent(b, index)
            names.append(b)
            parents.append(-1 if p is None else index[p])
            channels.append(ROOT_CHANNELS if p is None else JOINT_CHANNELS)
            offsets.append(self._hips_global()[0] if p is None else self._pose[b][:3])
        has_child = {parents[i] for i in range(len(bones))}
        for i, b in enumerate(bones):
            if i in has_child:
                continue
            names.append(f"{b}_End")
            parents.append(i)
            channels.append(())
            offsets.append(self._tip(b, i == 0))
        self._bones = tuple(bones)
        self._end_sites = len(names) - len(bones)
        self.skeleton = Skeleton(
            tuple(names), tuple(parents), np.array(offsets, dtype=np.float64), tuple(channels)
        )

    def _tip(self, bone: str, root: bool) -> FloatArray:
        """End Site offset in the leaf's own frame: along the leaf's rest direction."""
        off = np.zeros(3) if root else self._pose[bone][:3]
        length = float(np.linalg.norm(off))
        if length < 1e-6:
            return np.array([0.0, 0.1, 0.0])
        r0 = quat_xyzw_to_matrix(self._pose[bone][3:])
        direction = r0.T @ (off / length)
        return np.asarray(direction * np.clip(0.5 * length, END_SITE_MIN_M, END_SITE_MAX_M))

    def _hips_global(self) -> tuple[FloatArray, FloatArray]:
        """The Hips' position and orientation: the root transform applied to its local one."""
        root_r = quat_xyzw_to_matrix(self._root[3:])
        hips = self._pose["Hips"]
        return self._root[:3] + root_r @ hips[:3], root_r @ quat_xyzw_to_matrix(hips[3:])

    def _frame(self, stamp: float) -> LiveFrame:
        sk = self.skeleton
        assert sk is not None
        j = sk.n_joints
        rot = np.broadcast_to(np.eye(3), (1, j, 3, 3)).copy()
        trans = sk.offsets[None].copy()
        hips_p, hips_r = self._hips_global()
        trans[0, 0], rot[0, 0] = hips_p, hips_r
        rot[0, 1 : len(self._bones)] = quat_xyzw_to_matrix(
            np.array([self._pose[b][3:] for b in self._bones[1:]]).reshape(-1, 4)
        )
        pos, _ = forward_kinematics(Motion(sk, 30.0, rot, trans))
        return LiveFrame(stamp, pos[0], hips_r)


def _to_ours(v: FloatArray) -> FloatArray:
    return np.concatenate([convert_position(v[:3]), convert_quat(v[3:])])


def parse_vmc_url(url: str) -> tuple[str, int]:
    """``vmc://HOST:PORT`` -> (host, port); ConfigError (one line) otherwise."""
    rest = url[len("vmc://") :] if url.startswith("vmc://") else None
    host, _, port = (rest or "").rpartition(":")
    if rest is None or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"expected vmc://HOST:PORT (e.g. vmc://0.0.0.0:39539), got {url!r}")
    return host.strip("[]"), int(port)


class VmcSource:
    """Listens for VMC on a UDP port and resamples its frames to the stream's ticks.

    Resampling: the stream's tick ``k`` falls at ``t0 + k / fps`` with ``t0`` half a period
    after the first frame's stamp, and shows the newest frame stamped at or before
    ``tick - lag_s`` (a zero-order hold). A source at the stream's rate thus maps one to one
    while each frame arrives within ``lag_s`` plus half a period of its stamp; a faster one is
    decimated, a slower one held.
    """

    fps: float | None = None  # VMC carries no rate: the stream's --fps decides

    def __init__(self, url: str, lag_s: float = 0.0) -> None:
        host, port = parse_vmc_url(url)
        self.url = url
        self.lag_s = lag_s
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as e:
            self._sock.close()
            raise OSError(f"cannot listen for VMC on {host}:{port}: {e.strerror}") from e
        self._sock.setblocking(False)
        self.assembler = VmcFrames()
        self.ended = False  # a UDP source never ends by itself: it goes silent
        self._shown: LiveFrame | None = None

    @property
    def skeleton(self) -> Skeleton | None:
        return self.assembler.skeleton

    def start_time(self, period: float) -> float:
        """When tick 0 falls: half a period (and the lag) after the first frame's stamp (call
        once the skeleton is known)."""
        return self.assembler.frames[0].stamp + period / 2 + self.lag_s

    def poll(self, until: float) -> None:
        """Take datagrams until ``until`` (time.monotonic()), at most MAX_DATAGRAMS_PER_POLL."""
        n = 0
        while True:
            # what is queued is read even when the tick is already late: a late loop must
            # not leave the frames that are due in the socket
            left = max(0.0, until - time.monotonic())
            if n >= MAX_DATAGRAMS_PER_POLL:
                return
            ready, _, _ = select.select([self._sock], [], [], left)
            if not ready:
                return
            while n < MAX_DATAGRAMS_PER_POLL:
                try:
                    dgram = self._sock.recv(MAX_DATAGRAM_BYTES + 1)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP errors reported on the socket: not ours to act on
                    self.assembler.counts["socket_errors"] += 1
                    break
                n += 1
                self.assembler.handle(dgram, time.monotonic())

    def frame_at(self, tick: float) -> tuple[LiveFrame | None, bool]:
        """The frame the tick at ``tick`` shows, and whether it is new (not held)."""
        q = self.assembler.frames
        new = False
        while q and q[0].stamp <= tick - self.lag_s:
            self._shown = q.popleft()
            new = True
        return self._shown, new

    def counts(self) -> dict[str, int]:
        return dict(self.assembler.counts)

    def close(self) -> None:
        self._sock.close()
