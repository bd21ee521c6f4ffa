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
from codec.stream import JointStatus, StreamConfig, StreamDecoder, StreamEncoder
from codec.stream.config import preset

from .channel import LossModel, loss_stats, parse_loss
from .metrics import Metrics, position_metrics

FloatArray = NDArray[np.float64]


@dataclass
class StreamRun:
    """Everything one simulated stream produced."""

    config: StreamConfig
    frame_index: NDArray[np.int64]
    positions: FloatArray  # (F, J, 3) receiver output
    keys: FloatArray  # (F, K, 3)
    key_status: NDArray[np.int8]  # (F, K)
    decode_ms: FloatArray
    packets_sent: int
    packets_lost: int
    realised_loss: float
    realised_burst: float


def simulate_stream(
    motion: Motion,
    config: StreamConfig,
    loss: LossModel,
    session_id: int = 1,
    carousel_every: int | None = None,
) -> StreamRun:
    """Stream ``motion`` (already at ``config.fps``) through ``loss``; returns the output.

    With ``carousel_every``, the config packets the sender node puts out every that many
    frames go through the channel too, so the packet sequence (and, for a seeded loss model,
    the loss pattern) is exactly the node's.
    """
    keys = config.layout.keys_from_motion(motion)
    enc = StreamEncoder(config, session_id=session_id)
    dec = StreamDecoder(config, margin_s=0.0, start_frame=0)
    fps = config.fps
    out = []
    lost_flags: list[bool] = []

    def send(packets: Iterable[bytes], now: float) -> None:
        for p in packets:
            lost = loss.lost()
            lost_flags.append(lost)
            if not lost:
                dec.push(p, now)

    for t in range(motion.n_frames):
        now = t / fps
        if carousel_every and t % carousel_every == 0:
            send(enc.config_packets(), now)
        send(enc.push(keys[t]), now)
        out += dec.pop(now)
    end = motion.n_frames / fps
    send(enc.flush(), end)
    out += dec.flush(motion.n_frames)
    stats = loss_stats(np.array(lost_flags, dtype=bool))
    return StreamRun(
        config,
        np.array([o.index for o in out], dtype=np.int64),
        np.array([o.positions for o in out]),
        np.array([o.keys for o in out]),
        np.array([o.key_status for o in out]),
        np.array([o.decode_ms for o in out]),
        len(lost_flags),
        stats.lost,
        stats.loss_rate,
        stats.mean_burst,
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


@dataclass
class CaseResult:
    case: Case
    metrics: Metrics
    bytes_per_frame: int
    delay_s: float
    realised_loss: float
    frame_ms_p99: float


_motions: dict[str, Motion] = {}


def _case_config(motion: Motion, strategy: str, overrides: dict[str, object]) -> StreamConfig:
    return preset(strategy, motion.skeleton, fps=motion.fps, **overrides.get(strategy, {}))  # type: ignore[arg-type]


def run_case(case: Case, overrides: dict[str, object] | None = None) -> CaseResult:
    motion = _motions[case.clip]
    cfg = _case_config(motion, case.strategy, overrides or {})
    spec = f"ge:{case.loss},{case.burst}" if case.loss > 0 else "none"
    run = simulate_stream(motion, cfg, parse_loss(spec, case.seed))
    m = evaluate(run, motion)
    return CaseResult(
        case,
        m,
        cfg.bytes_per_frame,
        cfg.latency_s,
        run.realised_loss,
        float(np.percentile(run.decode_ms, 99)),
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

    def cases(self) -> list[Case]:
        pairs = self.settings or [(lo, b) for lo in self.losses for b in self.bursts]
        return [
            Case(c, s, lo, b, seed)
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
    """One row per clip x strategy x loss x burst, mean and spread over seeds."""
    groups: dict[tuple[str, str, float, float], list[CaseResult]] = {}
    for r in results:
        c = r.case
        groups.setdefault((c.clip, c.strategy, c.loss, c.burst), []).append(r)
    rows = []
    for (clip, strat, lo, b), rs in groups.items():
        mp = np.array([r.metrics.mpjpe_mm for r in rs])
        rows.append(
            {
                "clip": clip,
                "strategy": strat,
                "loss": lo,
                "burst": b,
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
                "delay_s": rs[0].delay_s,
                "frame_ms_p99": float(np.max([r.frame_ms_p99 for r in rs])),
            }
        )
    return rows
