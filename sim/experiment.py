"""The simulator: the nodes' own encoder and decoder, driven by a virtual clock.

A stream runs in virtual time: frame ``t`` is captured at ``t / fps``, the encoder's packets
for that period go through a loss model, arrive at once (no network delay), and the decoder
is asked for due frames at every period. The chain is the aff3ct one:
``source -> encoder -> channel -> decoder -> monitor``, and the encoder and decoder are the
same objects the capture and render nodes use.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from codec.skeleton import Motion, positions
from codec.stream import (
    JointStatus,
    OutputFrame,
    ReceiverStats,
    StreamConfig,
    StreamEncoder,
    StreamReceiver,
)
from codec.stream.config import preset

from .channel import LossModel, loss_stats, parse_loss
from .genie import Recorder, genie_mpjpe, wrong_share
from .metrics import Metrics, position_metrics

FloatArray = NDArray[np.float64]


@dataclass
class StreamRun:
    """Everything one simulated stream produced."""

    config: StreamConfig
    frame_index: NDArray[np.int64]  # (F,) the motion frame each output frame shows
    positions: FloatArray  # (F, J, 3) receiver output
    keys: FloatArray  # (F, K, 3)
    key_status: NDArray[np.int8]  # (F, K)
    decode_ms: FloatArray
    packets_sent: int
    packets_lost: int
    realised_loss: float
    realised_burst: float
    take: NDArray[np.int64]  # (F,) which take (sender start) each frame came from
    stats: ReceiverStats
    bytes_sent: int = 0  # every packet the sender put out, config packets included


def simulate_stream(
    motion: Motion,
    config: StreamConfig,
    loss: LossModel,
    session_id: int = 1,
    carousel_every: int | None = None,
    join_at: int | None = None,
    restart_at: int | None = None,
) -> StreamRun:
    """Stream ``motion`` (already at ``config.fps``) through ``loss`` to the render node's
    receive session; returns what it played.

    ``carousel_every``: the sender puts its config packets out every that many frames, and
    they go through the channel like data (the packet sequence, and a seeded loss pattern,
    are then exactly the node's). ``None``: both ends know the config before the stream
    starts (the paper's assumption); it is handed to the receiver outside the channel.
    ``join_at``: the receiver starts listening at that frame (a late join); packets sent
    before it still draw from the loss model, so the pattern after it is unchanged.
    ``restart_at``: the sender restarts at that frame (a new session, its frame counter back
    at 0), and the receiver must open a second take.
    """
    fps = config.fps
    keys = config.layout.keys_from_motion(motion)
    rx = StreamReceiver(margin_s=0.0, start_frame=0 if join_at is None else None)
    out: list[OutputFrame] = []
    lost_flags: list[bool] = []
    sent = [0]
    starts = [0]  # motion frame at which each sender start began

    def send(packets: Iterable[bytes], t: int, now: float) -> None:
        for p in packets:
            sent[0] += len(p)
            lost = loss.lost_at(now)  # packet-counted models ignore the time
            lost_flags.append(lost)
            if not lost and (join_at is None or t >= join_at):
                rx.handle(p, now)

    enc = StreamEncoder(config, session_id=session_id)
    if carousel_every is None:
        for p in enc.config_packets():
            rx.handle(p, 0.0)
    for t in range(motion.n_frames):
        now = t / fps
        if restart_at is not None and t == restart_at:
            enc = StreamEncoder(config, session_id=session_id + 1)
            starts.append(t)
        local = t - starts[-1]
        if carousel_every and local % carousel_every == 0:
            send(enc.config_packets(), t, now)
        send(enc.push(keys[t]), t, now)
        out += rx.poll(now)
    # the rest of the last block, paced like the rest (as the sender node does)
    for i, tick in enumerate(enc.flush_ticks()):
        now = (motion.n_frames + i) / fps
        send(tick, motion.n_frames, now)
        out += rx.poll(now)
    out += rx.finish(motion.n_frames - starts[-1])
    # a take's frame counter starts at its sender start: the i-th start used session_id + i
    start_of = {(session_id + i) & 0xFFFFFFFF: s for i, s in enumerate(starts)}
    take_start = {tk.index: start_of[tk.session] for tk in rx.takes}
    stats = loss_stats(np.array(lost_flags, dtype=bool))
    return StreamRun(
        config,
        np.array([take_start[o.take] + o.index for o in out], dtype=np.int64),
        np.array([o.positions for o in out]).reshape(len(out), -1, 3),
        np.array([o.keys for o in out]).reshape(len(out), config.n_keys, 3),
        np.array([o.key_status for o in out], dtype=np.int8).reshape(len(out), config.n_keys),
        np.array([o.decode_ms for o in out]),
        len(lost_flags),
        stats.lost,
        stats.loss_rate,
        stats.mean_burst,
        np.array([o.take for o in out], dtype=np.int64),
        rx.stats(),
        sent[0],
    )


def evaluate(run: StreamRun, motion: Motion, ref_positions: FloatArray | None = None) -> Metrics:
    ref = positions(motion) if ref_positions is None else ref_positions
    idx = run.frame_index
    mp, p95, mx, vel = position_metrics(run.positions, ref[idx])
    st = run.key_status
    lost = st != JointStatus.RECEIVED
    truth = run.config.layout.keys_from_motion(motion)[idx]
    rot = run.config.layout.is_rotation()
    q_t, q_a = run.config.quantizer, run.config.angle_quantizer
    exp = truth.copy()
    exp[:, ~rot] = q_t.round_trip(truth[:, ~rot])
    exp[:, rot] = q_a.round_trip(truth[:, rot])
    exact = (st == JointStatus.RECOVERED) & np.all(run.keys == exp, axis=-1)
    n_lost = int(lost.sum())
    return Metrics(
        mp,
        p95,
        mx,
        vel,
        float(exact.sum() / n_lost) if n_lost else 1.0,
        float(lost.mean()),
        len(idx),
    )


@dataclass(frozen=True)
class Case:
    clip: str
    strategy: str
    loss: float
    burst: float
    seed: int
    burst_ms: bool = False  # burst in milliseconds (ge-ms) rather than packets
    genie: bool = True  # also run the genie bound of the schedule (sim.genie)
    span: bool = False  # ...and the bound of the delay (sim.genie, span)


@dataclass
class CaseResult:
    case: Case
    metrics: Metrics
    bytes_per_frame: int
    delay_s: float
    realised_loss: float
    frame_ms_p99: float
    wrong_share: float = 0.0
    genie_mpjpe_mm: float = float("nan")
    sent_bytes_per_frame: float = 0.0  # what the stream really sent, over the clip's frames
    span_mpjpe_mm: float = float("nan")


_motions: dict[str, Motion] = {}


def _case_config(motion: Motion, strategy: str, overrides: dict[str, object]) -> StreamConfig:
    kw = dict(overrides.get(strategy, {}))  # type: ignore[call-overload]
    if kw.pop("custom", False):  # a config file's fields (sim --strategies FILE.toml)
        return StreamConfig(skeleton=motion.skeleton, **{**kw, "fps": motion.fps})
    return preset(strategy, motion.skeleton, fps=motion.fps, **kw)


def run_case(case: Case, overrides: dict[str, object] | None = None) -> CaseResult:
    motion = _motions[case.clip]
    cfg = _case_config(motion, case.strategy, overrides or {})
    model = "ge-ms" if case.burst_ms else "ge"
    spec = f"{model}:{case.loss},{case.burst}" if case.loss > 0 else "none"
    loss = Recorder(parse_loss(spec, case.seed))
    run = simulate_stream(motion, cfg, loss)
    m = evaluate(run, motion)
    return CaseResult(
        case,
        m,
        cfg.bytes_per_frame,
        cfg.latency_s,
        run.realised_loss,
        float(np.percentile(run.decode_ms, 99)),
        wrong_share(run, motion),
        genie_mpjpe(motion, cfg, loss, run) if case.genie else float("nan"),
        run.bytes_sent / motion.n_frames,
        genie_mpjpe(motion, cfg, loss, run, span=True) if case.span else float("nan"),
    )


def _init_worker(motions: dict[str, Motion]) -> None:
    _motions.update(motions)


def _run_one(args: tuple[Case, dict[str, object] | None]) -> CaseResult:
    return run_case(*args)


@dataclass
class Experiment:
    motions: dict[str, Motion]
    strategies: list[str]
    losses: list[float]
    bursts: list[float]
    seeds: int
    overrides: dict[str, object] = field(default_factory=dict)
    settings: list[tuple[float, float]] | None = None  # (loss, burst) pairs; default: all
    burst_ms: bool = False  # bursts in milliseconds (ge-ms), not packets
    genie: bool = True
    span: bool = False

    def cases(self) -> list[Case]:
        pairs = self.settings or [(lo, b) for lo in self.losses for b in self.bursts]
        return [
            Case(c, s, lo, b, seed, self.burst_ms, self.genie, self.span)
            for c in self.motions
            for s in self.strategies
            for lo, b in pairs
            for seed in range(1, self.seeds + 1)
        ]

    def run(
        self, workers: int | None = None, progress: Callable[[int, int], None] | None = None
    ) -> list[CaseResult]:
        cases = self.cases()
        workers = workers or min(2, os.cpu_count() or 1)
        results: list[CaseResult] = []
        if workers <= 1:
            _init_worker(self.motions)
            for i, c in enumerate(cases):
                results.append(run_case(c, self.overrides))
                if progress:
                    progress(i + 1, len(cases))
            return results
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(self.motions,)) as ex:
            for i, r in enumerate(
                ex.map(_run_one, [(c, self.overrides) for c in cases], chunksize=2)
            ):
                results.append(r)
                if progress:
                    progress(i + 1, len(cases))
        return results


def summarise(results: list[CaseResult]) -> list[dict[str, object]]:
    """One row per clip x strategy x loss x burst, mean and spread over seeds (a burst in
    milliseconds is ``burst_ms``, with ``burst`` None)."""
    groups: dict[tuple[str, str, float, float, bool], list[CaseResult]] = {}
    for r in results:
        c = r.case
        groups.setdefault((c.clip, c.strategy, c.loss, c.burst, c.burst_ms), []).append(r)
    rows = []
    for (clip, strat, lo, b, in_ms), rs in groups.items():
        mp = np.array([r.metrics.mpjpe_mm for r in rs])
        burst: dict[str, object] = {"burst": None, "burst_ms": b} if in_ms else {"burst": b}
        rows.append(
            {
                "clip": clip,
                "strategy": strat,
                "loss": lo,
                **burst,
                "seeds": len(rs),
                "mpjpe_mm_mean": float(mp.mean()),
                "mpjpe_mm_std": float(mp.std()),
                "mpjpe_mm_p95": float(np.mean([r.metrics.mpjpe_mm_p95 for r in rs])),
                "mpjpe_mm_max": float(np.max([r.metrics.mpjpe_mm_max for r in rs])),
                "velocity_err_mm_mean": float(np.mean([r.metrics.velocity_err_mm for r in rs])),
                "exact_share": float(np.mean([r.metrics.exact_share for r in rs])),
                "lost_share": float(np.mean([r.metrics.lost_share for r in rs])),
                "realised_loss": float(np.mean([r.realised_loss for r in rs])),
                "bytes_per_frame": rs[0].bytes_per_frame,
                "sent_bytes_per_frame": float(np.mean([r.sent_bytes_per_frame for r in rs])),
                "delay_s": rs[0].delay_s,
                "frame_ms_p99": float(np.max([r.frame_ms_p99 for r in rs])),
                "wrong_share": float(np.mean([r.wrong_share for r in rs])),
                "genie_mpjpe_mm_mean": float(np.mean([r.genie_mpjpe_mm for r in rs])),
                "span_mpjpe_mm_mean": float(np.mean([r.span_mpjpe_mm for r in rs])),
            }
        )
    return rows
