"""What a run could have been, and what it got wrong: the genie bound and wrong decodes.

* The genie bound of a preset's schedule: on the same loss pattern, a key is restored
  exactly whenever any packet carrying it or its redundancy (a syndrome or a copy, at any
  offset) arrived; the rest is interpolated as the decoder does. No syndrome decoder is
  involved: the recorded pattern says which packets arrived, the schedule says which
  (frame, key group) each carried or protected, and a stream without redundancy on the
  same quantiser, interleaver and key groups delivers exactly the restored groups to the
  nodes' own decoder, whose interpolation is the real one (and which knows every restored
  key from the start, as a genie would: a decoder that restores keys only at their frame's
  deadline interpolates its neighbours without them).
  For ``fec`` (an MDS erasure code: a group is rebuilt exactly when enough of it arrives)
  and the strategies without redundancy, the run is its own genie.
* ``wrong_share``: keys the decoder accepted as recovered that are not the truth the
  encoder sent (after quantisation), over all recovered keys.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from codec.skeleton import Motion
from codec.stream import JointStatus, StreamConfig
from codec.wire import PACKET_OVERHEAD, Packet

from .channel import LossModel, TraceReplay

if TYPE_CHECKING:
    from .experiment import StreamRun

FloatArray = NDArray[np.float64]


class Recorder(LossModel):
    """A loss model that remembers its decisions, to replay them on the genie's stream."""

    def __init__(self, inner: LossModel) -> None:
        self.inner = inner
        self.decisions: list[bool] = []

    def lost(self) -> bool:
        v = self.inner.lost()
        self.decisions.append(v)
        return v

    def lost_at(self, t: float) -> bool:
        v = self.inner.lost_at(t)
        self.decisions.append(v)
        return v

    @property
    def expected_loss(self) -> float:
        return self.inner.expected_loss

    def replay(self) -> TraceReplay | None:
        if not self.decisions:
            return None
        return TraceReplay(np.array(self.decisions, dtype=bool), "recorded loss pattern")


def genie_config(config: StreamConfig) -> StreamConfig | None:
    """The stream without redundancy whose decoder plays the genie of ``config``'s schedule
    (``None``: the strategy is its own genie): the same quantisers, interleaver and keys per
    packet, so each of its packets carries the keys of one packet of ``config``."""
    if config.strategy not in ("ildpc", "duplicate"):
        return None
    per = config.keys_per_packet
    g = config.replace(
        strategy="interleaved", offsets=(), syndrome_code="ldpc", name=f"{config.name}-genie"
    )
    return g.replace(max_packet_size=PACKET_OVERHEAD + per * g.fragment_size)


def _carried(config: StreamConfig, n_frames: int) -> list[list[tuple[int, int]]]:
    """For each DATA packet ``config``'s encoder sends for ``n_frames`` frames, in order:
    the (frame, key group) pairs it restores for the genie, its own and those its
    redundancy protects."""
    from codec.stream import StreamEncoder

    # copies in place of syndromes: the same packets, nothing to compute
    per = config.keys_per_packet
    if config.offsets:
        config = config.replace(strategy="duplicate", syndrome_code="ldpc")
        config = config.replace(max_packet_size=PACKET_OVERHEAD + per * config.fragment_size)
    enc = StreamEncoder(config, 1)
    zero = np.zeros((config.n_keys, 3))
    ticks = [enc.push(zero) for _ in range(n_frames)] + enc.flush_ticks()
    out = []
    for tick in ticks:
        for p in tick:
            pkt = Packet.parse(p)
            t = int.from_bytes(pkt.payload[1:3], "little")  # key time: frame < 2^16 here
            grp = pkt.payload[0] // per
            got = [(t, grp)]
            got += [
                (t + d, grp) for i, d in enumerate(config.offsets) if not pkt.header.absent >> i & 1
            ]
            out.append(got)
    return out


def genie_mpjpe(motion: Motion, config: StreamConfig, recorder: Recorder, run: StreamRun) -> float:
    """MPJPE (mm) of the genie of ``config``'s schedule on the loss pattern ``recorder``
    saw while ``run`` streamed ``motion``: a key group of a frame is restored whenever a
    packet carrying it or its redundancy arrived, and the stream's own decoder (no
    redundancy) interpolates the rest knowing every restored key from the start."""
    from .experiment import evaluate, simulate_stream

    g = genie_config(config)
    decisions = recorder.decisions
    if g is None or not decisions:
        return evaluate(run, motion).mpjpe_mm
    if motion.n_frames + 2 * config.window + config.lead >= 1 << 16:
        raise ValueError("the genie reads key times as frame numbers: clip too long")
    sent = _carried(config, motion.n_frames)
    if len(sent) != len(decisions):
        raise AssertionError(
            f"the genie's copy of the stream has {len(sent)} packets, the run sent "
            f"{len(decisions)}: the loss pattern would hit other keys"
        )
    restored = {fg for got, lost in zip(sent, decisions) if not lost for fg in got}
    plain = [got[0] for got in _carried(g, motion.n_frames)]
    pattern = np.array([fg not in restored for fg in plain], dtype=bool)
    return evaluate(simulate_stream(motion, g, TraceReplay(pattern)), motion).mpjpe_mm


def expected_keys(config: StreamConfig, truth: FloatArray) -> FloatArray:
    """The key values the encoder sent (``truth`` after quantisation), ``(F, K, 3)``."""
    rot = config.layout.is_rotation()
    exp = truth.copy()
    exp[:, ~rot] = config.quantizer.round_trip(truth[:, ~rot])
    exp[:, rot] = config.angle_quantizer.round_trip(truth[:, rot])
    return exp


def wrong_share(run: StreamRun, motion: Motion) -> float:
    """Recovered keys that are not exactly what was sent, over recovered keys (0 if none)."""
    rec = run.key_status == JointStatus.RECOVERED
    n = int(rec.sum())
    if not n:
        return 0.0
    truth = run.config.layout.keys_from_motion(motion)[run.frame_index]
    exact = np.all(run.keys == expected_keys(run.config, truth), axis=-1)
    return float((rec & ~exact).sum() / n)
