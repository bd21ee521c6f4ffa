"""Measurements of the LDPC decoder: the README's trade-off table and ``bench ldpc``.

Blocks are one key each: three position values (metres, uniform in [-2, 2]) coded as three
16-bit Gray fixed-point values (k = 48) or three float32 patterns (k = 96). The side
information is the true value plus Gaussian noise of standard deviation ``sigma``; the decoder
gets the exact LLRs for that belief. ``sigma`` is given in steps of the 16-bit quantiser
(0.25 mm), for both kinds, so the two columns of a row describe the same physical error.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from codec._jit import jit
from codec.ldpc import LdpcCode, LdpcParams, Status
from codec.quantize import Quantizer

FIXED16 = Quantizer("fixed", 16, -8.192, 8.192)
FLOAT32 = Quantizer("float32")
STEP = FIXED16.step


def quantizer_for(k: int) -> Quantizer:
    return {48: FIXED16, 96: FLOAT32}[k]


def make_blocks(k: int, sigma_steps: float, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """True bits ``(n, k)`` and prior LLRs ``(n, k)`` from a noisy estimate."""
    rng = np.random.default_rng(seed)
    q = quantizer_for(k)
    values = q.round_trip(rng.uniform(-2.0, 2.0, (n, 3)))
    sigma = sigma_steps * STEP
    estimate = values + rng.normal(0.0, sigma, values.shape)
    return q.to_bits(values), q.llrs(estimate, sigma)


@dataclass
class CellResult:
    exact: float
    undetected: float
    detected: float


def table_cell(code: LdpcCode, bits: np.ndarray, llr: np.ndarray) -> CellResult:
    res = code.decode(llr, code.syndrome(bits))
    exact = np.all(res.bits == bits, axis=1)
    accepted = res.ok
    return CellResult(
        exact=float(np.mean(exact & accepted)),
        undetected=float(np.mean(accepted & ~exact)),
        detected=float(np.mean(~accepted)),
    )


def check_bits_for(m: int) -> int:
    """Verification rows taken from the syndrome budget: a quarter of it, at most 8."""
    return min(8, m // 4)


def trade_off_table(
    n_blocks: int = 10_000,
    sigmas: tuple[float, ...] = (0.1, 1, 10, 100, 1000),
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for k in (48, 96):
        for frac in (0.25, 0.5, 0.75, 1.0):
            m = int(k * frac)
            params = LdpcParams(k, m, seed=1, check_bits=check_bits_for(m))
            codes = {"bp": LdpcCode(params, osd=False), "bp+osd": LdpcCode(params, osd=True)}
            for sg in sigmas:
                bits, llr = make_blocks(k, sg, n_blocks, seed=int(sg * 10) + k + m)
                row: dict[str, object] = {
                    "k": k,
                    "m": m,
                    "check_bits": params.check_bits,
                    "sigma_steps": sg,
                }
                for name, code in codes.items():
                    c = table_cell(code, bits, llr)
                    row[f"{name}_exact"] = c.exact
                    row[f"{name}_undetected"] = c.undetected
                rows.append(row)
                if progress:
                    progress(f"k={k} m={m} sigma={sg}")
    return rows


# --- timing ----------------------------------------------------------------------------------


def _erasure_blocks(
    k: int, n: int, erased_low_bits: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = quantizer_for(k)
    bits = q.to_bits(q.round_trip(rng.uniform(-2, 2, (n, 3))))
    llr = (1.0 - 2.0 * bits) * 20.0
    per = k // 3
    for a in range(3):
        llr[:, a * per + per - erased_low_bits : (a + 1) * per] = 0.0
    return bits, llr


@dataclass
class BenchCase:
    name: str
    params: LdpcParams
    make: Callable[[int, int], tuple[np.ndarray, np.ndarray]]  # (n, seed) -> bits, llr


def bench_cases() -> list[BenchCase]:
    return [
        BenchCase("paper", LdpcParams(96, 96, seed=1), lambda n, s: make_blocks(96, 40.0, n, s)),
        BenchCase(
            "k96m48",
            LdpcParams(96, 48, seed=1, check_bits=8),
            lambda n, s: make_blocks(96, 0.1, n, s),
        ),
        BenchCase(
            "k96m48-erasure",
            LdpcParams(96, 48, seed=1, check_bits=8),
            lambda n, s: _erasure_blocks(96, n, 12, s),
        ),
        BenchCase(
            "k48m24",
            LdpcParams(48, 24, seed=1, check_bits=6),
            lambda n, s: make_blocks(48, 10.0, n, s),
        ),
    ]


def _median_us(fn: Callable[[], object], reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e6


def _ldpc_pkg_decoder(code: LdpcCode, max_iter: int) -> Any:
    try:
        from ldpc import BpDecoder
    except ImportError:
        return None
    h = np.asarray(code.h[: code.params.m_sparse], dtype=np.uint8)
    return BpDecoder(
        h,
        error_rate=0.1,
        max_iter=max_iter,
        bp_method="minimum_sum",
        ms_scaling_factor=code.method_param,
        schedule="parallel",
        input_vector_type="syndrome",
    )


class _PkgProblem:
    """The same blocks as the ``ldpc`` package sees them: it decodes an error pattern ``e``
    from its syndrome, so the prior's hard decision is the reference and ``x = hard ^ e``."""

    def __init__(self, code: LdpcCode, pkg: Any, llr: np.ndarray, z: np.ndarray) -> None:
        self.pkg = pkg
        self.hard = (llr < 0).astype(np.uint8)
        ms = code.params.m_sparse
        self.zs = z[:, :ms] ^ code.syndrome(self.hard)[:, :ms]  # the error pattern's syndrome
        self.probs = np.clip(1.0 / (1.0 + np.exp(np.abs(llr))), 1e-12, 0.5 - 1e-9)

    def decode(self, i: int) -> np.ndarray:
        self.pkg.update_channel_probs(self.probs[i])
        return self.hard[i] ^ self.pkg.decode(self.zs[i]).astype(np.uint8)

    def decode_frame(self, lo: int, hi: int) -> None:
        for i in range(lo, hi):
            self.pkg.update_channel_probs(self.probs[i])
            self.pkg.decode(self.zs[i])


@jit
def _floor_loop(chk_ptr, chk_var, post, c2v, q, n_iter):  # pragma: no cover - timing only
    """The scalar floor of a layered decoder on this graph: per check, read every edge's
    posterior and message, then write both back, with one add per edge and no min, sign or
    stop logic. Any check-serial BP does at least this memory traffic."""
    m = chk_ptr.shape[0] - 1
    for _ in range(n_iter):
        for c in range(m):
            start, stop = chk_ptr[c], chk_ptr[c + 1]
            acc = 0.0
            for e in range(start, stop):
                qe = post[chk_var[e]] - c2v[e]
                q[e] = qe
                acc += qe
            for e in range(start, stop):
                r = 1e-3 * (acc - q[e])
                c2v[e] = r
                post[chk_var[e]] = q[e] + r
    return post[0]


def _cost_model(case: BenchCase, z: np.ndarray, max_iter: int, reps: int = 15) -> dict[str, float]:
    """Our BP alone (no OSD, no stall exit) on a prior that tells nothing, so blocks run to
    the cap, against :func:`_floor_loop` doing as many edge updates on the same graph; the two
    are timed alternately ``reps`` times (the load changes both alike). Per edge and
    iteration, block set-up included; medians, and the median of the per-rep ratio."""
    code = LdpcCode(case.params, max_iter=max_iter, patience=0, osd=False, osd_first_margin=-1)
    code.warm_up()
    llr = np.random.default_rng(5).normal(0, 1, (z.shape[0], code.k))
    res = code.decode(llr, z)
    ptr, var = code._chk_ptr_u, code._chk_var_u
    n_edges = var.shape[0]
    edge_iters = int(res.iterations.sum()) * n_edges
    post = np.random.default_rng(0).normal(size=code.k)
    c2v, q = np.zeros(n_edges), np.zeros(n_edges)
    n_floor = int(res.iterations.sum())
    _floor_loop(ptr, var, post, c2v, q, 1)
    ours, floor = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        code.decode(llr, z)
        t1 = time.perf_counter()
        _floor_loop(ptr, var, post, c2v, q, n_floor)
        t2 = time.perf_counter()
        ours.append((t1 - t0) * 1e9 / edge_iters)
        floor.append((t2 - t1) * 1e9 / edge_iters)
    return {
        "bp_ns_per_edge_iter": float(np.median(ours)),
        "floor_ns_per_edge_iter": float(np.median(floor)),
        "bp_over_floor": float(np.median(np.array(ours) / np.array(floor))),
        "bp_capped_iterations_mean": float(res.iterations.mean()),
    }


def run_ldpc_bench(
    n_blocks: int = 2000,
    frames: int = 200,
    blocks_per_frame: int = 31,
    max_iter: int = 20,
    rounds: int = 3,
) -> dict[str, object]:
    """Per case: our decoder and the ``ldpc`` package on the same H, blocks and iteration cap.

    The side-by-side timing walks the blocks in frames of ``blocks_per_frame``; each frame is
    decoded by us (one batched call, our typical load) and by the package (one call per block,
    as its API takes one syndrome), in alternating order, ``rounds`` times over the blocks, so
    both see the same machine load. Both decode every block once more for their success
    rates. ``frames`` is the number of frames of the frame-time percentiles.
    """
    cases = []
    for case in bench_cases():
        code = LdpcCode(case.params, max_iter=max_iter)
        code.warm_up()
        bits, llr = case.make(n_blocks, 11)
        z = code.syndrome(bits)
        n_edges = int(code._chk_var_u.shape[0])
        pkg = _ldpc_pkg_decoder(code, max_iter)
        prob = _PkgProblem(code, pkg, llr, z) if pkg is not None else None
        # side by side, frame by frame
        ours_us: list[float] = []
        pkg_us: list[float] = []
        n_frames = max(1, n_blocks // blocks_per_frame)
        for r in range(rounds):
            for f in range(n_frames):
                lo, hi = f * blocks_per_frame, min(n_blocks, (f + 1) * blocks_per_frame)
                lb, zb = llr[lo:hi], z[lo:hi]
                for who in (0, 1) if (f + r) % 2 == 0 else (1, 0):
                    if who == 1 and prob is None:
                        continue
                    t0 = time.perf_counter()
                    if who == 0:
                        code.decode(lb, zb)
                    else:
                        prob.decode_frame(lo, hi)  # type: ignore[union-attr]
                    dt = (time.perf_counter() - t0) * 1e6 / (hi - lo)
                    (ours_us if who == 0 else pkg_us).append(dt)
        # frame-time percentiles (the decoder's frame budget)
        fr_ms = []
        for f in range(frames):
            lo = (f * blocks_per_frame) % max(1, n_blocks - blocks_per_frame)
            lb, zb = llr[lo : lo + blocks_per_frame], z[lo : lo + blocks_per_frame]
            t0 = time.perf_counter()
            code.decode(lb, zb)
            fr_ms.append((time.perf_counter() - t0) * 1e3)
        # one block per call: the latency of an isolated loss, Python overhead included
        single = [
            _median_us(partial(code.decode, llr[i : i + 1], z[i : i + 1]), 1)
            for i in range(min(n_blocks, 500))
        ]
        # worst case: a prior that tells nothing, stall exit off, so BP runs to its cap and
        # OSD then runs on every block: an upper bound on any frame's decode
        rng = np.random.default_rng(3)
        bad_llr = rng.normal(0, 1, (blocks_per_frame, code.k))
        capped = LdpcCode(case.params, max_iter=max_iter, patience=0)
        capped.warm_up()
        worst = []
        for _ in range(20):
            t0 = time.perf_counter()
            res = capped.decode(bad_llr, z[:blocks_per_frame])
            worst.append((time.perf_counter() - t0) * 1e3)
        full = code.decode(llr, z)
        exact = np.all(full.bits == bits, axis=1) & full.ok
        pkg_exact = pkg_iters = None
        if prob is not None:
            pkg_ok = 0
            its = 0
            for i in range(n_blocks):
                pkg_ok += bool(np.array_equal(prob.decode(i), bits[i]))
                its += int(pkg.iter)
            pkg_exact = pkg_ok / n_blocks
            pkg_iters = its / n_blocks
        cost = _cost_model(case, z[:500], max_iter)
        floor = cost["floor_ns_per_edge_iter"]
        ours = float(np.median(ours_us))
        theirs = float(np.median(pkg_us)) if pkg_us else None
        mean_iters = float(full.iterations.mean())
        cases.append(
            {
                "name": case.name,
                "k": case.params.k,
                "m": case.params.m,
                "check_bits": case.params.check_bits,
                "edges": n_edges,
                "us_per_block_p50": ours,
                "us_single_block_p50": float(np.median(single)),
                "frame_ms_p50": float(np.median(fr_ms)),
                "frame_ms_p99": float(np.percentile(fr_ms, 99)),
                "frame_ms_worst": float(np.max(worst)),
                "worst_status": {s.name: int(np.sum(res.status == s)) for s in Status},
                "worst_iterations_min": int(res.iterations.min()),
                "fer": float(1.0 - exact.mean()),
                "exact_share": float(exact.mean()),
                "status": {s.name: int(np.sum(full.status == s)) for s in Status},
                "mean_iterations": mean_iters,
                "ldpc_pkg_us_per_block_p50": theirs,
                "ldpc_pkg_exact_share": pkg_exact,
                "ldpc_pkg_mean_iterations": pkg_iters,
                "speedup_vs_ldpc_pkg": theirs / ours if theirs else None,
                **cost,
                "floor_us_per_block": floor * n_edges * mean_iters * 1e-3,
                "frames_side_by_side": len(ours_us),
                "max_iter": max_iter,
            }
        )
    return {"cases": cases}
