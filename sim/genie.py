"""What a run could have been, and what it got wrong: the genie bound and wrong decodes.

* The genie bound of a preset's schedule: on the same loss pattern, a key is restored
  exactly whenever any packet carrying it or its redundancy (a syndrome or a copy, at any
  offset) arrived; the rest is interpolated as the decoder does. No syndrome decoder is
  involved: the genie is the same stream with plain copies in place of the syndromes
  (``duplicate`` on the same quantiser, interleaver, window, offsets and packet grouping, so
  each packet carries the same keys and the recorded loss pattern hits the same packets),
  decoded by the nodes' own decoder, whose interpolation is the real one.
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
from codec.wire import PACKET_OVERHEAD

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
    """The copy stream whose decoder is the genie of ``config``'s schedule (``None``: the
    strategy is its own genie)."""
    if config.strategy not in ("ildpc", "duplicate"):
        return None
    if config.strategy == "duplicate":
        return config
    per = config.keys_per_packet
    g = config.replace(strategy="duplicate", name=f"{config.name}-genie")
    # the same keys in each packet, so the recorded pattern loses the same keys
    return g.replace(max_packet_size=PACKET_OVERHEAD + per * g.fragment_size)


def genie_mpjpe(motion: Motion, config: StreamConfig, recorder: Recorder, run: StreamRun) -> float:
    """MPJPE (mm) of the genie of ``config``'s schedule on the loss pattern ``recorder``
    saw while ``run`` streamed ``motion``."""
    from .experiment import evaluate, simulate_stream

    g = genie_config(config)
    pattern = recorder.replay()
    if g is None or pattern is None or g is config:
        return evaluate(run, motion).mpjpe_mm
    grun = simulate_stream(motion, g, pattern)
    if grun.packets_sent != run.packets_sent:
        raise AssertionError(
            f"genie stream sent {grun.packets_sent} packets, the run {run.packets_sent}: "
            "the loss pattern would hit other keys"
        )
    return evaluate(grun, motion).mpjpe_mm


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
