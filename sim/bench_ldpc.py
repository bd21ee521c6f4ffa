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


def run_ldpc_bench(
    n_blocks: int = 2000, frames: int = 200, blocks_per_frame: int = 31, max_iter: int = 20
) -> dict[str, object]:
    cases = []
    for case in bench_cases():
        code = LdpcCode(case.params, max_iter=max_iter)
        code.warm_up()
        bits, llr = case.make(n_blocks, 11)
        z = code.syndrome(bits)
        # typical load: the lost keys of a frame decoded in one batched call
        fr_ms = []
        for f in range(frames):
            lo = (f * blocks_per_frame) % (n_blocks - blocks_per_frame)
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
        fer = float(np.mean(~(np.all(full.bits == bits, axis=1) & full.ok)))
        pkg = _ldpc_pkg_decoder(code, max_iter)
        pkg_us = None
        pkg_exact = None
        if pkg is not None:
            hard = (llr < 0).astype(np.uint8)
            hs = code.syndrome(hard)[:, : code.params.m_sparse]
            zs = z[:, : code.params.m_sparse] ^ hs  # the error pattern's syndrome
            probs = 1.0 / (1.0 + np.exp(np.abs(llr)))
            probs = np.clip(probs, 1e-12, 0.5 - 1e-9)

            def run_pkg(
                i: int, pkg: Any = pkg, probs: np.ndarray = probs, zs: np.ndarray = zs
            ) -> None:
                pkg.update_channel_probs(probs[i])
                pkg.decode(zs[i])

            pkg_us = float(
                np.median([_median_us(partial(run_pkg, i), 1) for i in range(min(n_blocks, 1000))])
            )
            # sanity: the package solves the same problems (its answers, back in x terms)
            pkg_ok = 0
            for i in range(min(n_blocks, 200)):
                run_pkg(i)
                pkg_ok += bool(np.array_equal(hard[i] ^ pkg.decoding.astype(np.uint8), bits[i]))
            pkg_exact = pkg_ok / min(n_blocks, 200)
        cases.append(
            {
                "name": case.name,
                "k": case.params.k,
                "m": case.params.m,
                "check_bits": case.params.check_bits,
                "us_per_block_p50": float(np.median(fr_ms)) * 1e3 / blocks_per_frame,
                "us_single_block_p50": float(np.median(single)),
                "frame_ms_p50": float(np.median(fr_ms)),
                "frame_ms_p99": float(np.percentile(fr_ms, 99)),
                "frame_ms_worst": float(np.max(worst)),
                "worst_status": {s.name: int(np.sum(res.status == s)) for s in Status},
                "worst_iterations_min": int(res.iterations.min()),
                "fer": fer,
                "ldpc_pkg_us_per_block_p50": pkg_us,
                "ldpc_pkg_exact_share": pkg_exact,
                "max_iter": max_iter,
            }
        )
    return {"cases": cases}
