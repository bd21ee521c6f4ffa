"""Figures (matplotlib, an optional extra): the paper's Figure 2 pose strip and loss sweeps."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from codec.errors import ConfigError
from codec.skeleton import Skeleton

FloatArray = NDArray[np.float64]


def _plt() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ConfigError("figures need matplotlib: pip install 'mocap-node[plots]'") from err
    return plt


def most_dynamic_frames(ref: FloatArray, n: int = 6, span: int = 90) -> list[int]:
    """``n`` evenly spaced frames in the ``span``-frame stretch with the most joint motion."""
    speed = np.linalg.norm(np.diff(ref, axis=0), axis=-1).mean(axis=1)
    span = min(span, len(speed))
    window = np.convolve(speed, np.ones(span), mode="valid")
    s0 = int(np.argmax(window))
    return [int(x) for x in np.linspace(s0, s0 + span - 1, n).round()]


def pose_strip(
    skeleton: Skeleton,
    ref: FloatArray,
    outputs: dict[str, FloatArray],
    frames: Sequence[int],
    path: str | Path,
    title: str = "",
) -> None:
    """Rows: the original and each strategy; columns: the same instants (side view, Y up)."""
    plt = _plt()
    rows = {"original": ref, **outputs}
    fig, axes = plt.subplots(
        len(rows), len(frames), figsize=(1.9 * len(frames), 2.0 * len(rows)), squeeze=False
    )
    lo = ref[list(frames)].reshape(-1, 3).min(0) - 0.3
    hi = ref[list(frames)].reshape(-1, 3).max(0) + 0.3
    for r, (name, pos) in enumerate(rows.items()):
        for c, f in enumerate(frames):
            ax = axes[r][c]
            p = pos[f]
            if np.isnan(p).any():
                ax.text(
                    0.5,
                    0.5,
                    "not delivered",
                    ha="center",
                    va="center",
                    fontsize=7,
                    transform=ax.transAxes,
                    color="tab:red",
                )
            for j, par in enumerate(skeleton.parents):
                if par >= 0:
                    ax.plot(
                        [p[par, 2], p[j, 2]],
                        [p[par, 1], p[j, 1]],
                        color="k" if r == 0 else "tab:blue",
                        lw=1.2,
                    )
            ax.set_xlim(lo[2] - 0.5, hi[2] + 0.5)
            ax.set_ylim(min(lo[1], -0.1), hi[1])
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"frame {f}", fontsize=8)
            if c == 0:
                ax.set_ylabel(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def sweep_figure(rows: list[dict[str, object]], path: str | Path, clip: str | None = None) -> None:
    """MPJPE against loss, one panel per burst length, one line per strategy."""
    plt = _plt()
    rows = [r for r in rows if clip is None or r["clip"] == clip]
    bursts = sorted({_f(r["burst"]) for r in rows})
    strategies = list(dict.fromkeys(str(r["strategy"]) for r in rows))
    fig, axes = plt.subplots(1, len(bursts), figsize=(4.2 * len(bursts), 3.4), squeeze=False)
    for ax, b in zip(axes[0], bursts):
        for s in strategies:
            pts = sorted(
                (_f(r["loss"]), _f(r["mpjpe_mm_mean"]), _f(r["mpjpe_mm_std"]))
                for r in rows
                if r["strategy"] == s and _f(r["burst"]) == b
            )
            if pts:
                x, y, e = map(np.array, zip(*pts))
                ax.errorbar(x * 100, y, yerr=e, label=s, marker="o", ms=3, capsize=2)
        ax.set_title(f"mean burst {b:g} packets", fontsize=10)
        ax.set_xlabel("packet loss (%)")
        ax.set_ylabel("MPJPE (mm)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _f(v: object) -> float:
    return float(v)  # type: ignore[arg-type]
