"""Markdown tables for README "Baselines" from `mocap-node sim --json` results.

    python scripts/baselines_table.py r1.json r2.json ... > table.md

One table per latency class: per clip and channel point, each strategy's MPJPE (mean over
seeds), its genie bound and wrong share, bytes per frame and delay; then the ratio of the
syndrome preset to the better of its two baselines (mean over clips, and the worst clip).
With results of `sim --span`, also the class's delay bound: the lower span bound of its
syndrome and copy streams (sim.genie: a whole frame wherever any packet came between its
capture and its playout), and its ratio to the better baseline.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from typing import Any

CLASSES = {
    "default": ("default", "default-copy", "default-fec"),
    "interactive": ("interactive", "interactive-copy", "interactive-fec"),
    "live": ("live", "live-copy", "live-fec"),
    "paper": ("paper", "duplicate"),
}


def _point(r: dict[str, Any]) -> str:
    loss = f"{float(r['loss']) * 100:.0f} %"
    if r.get("burst") is None:
        return f"{loss}/{float(r['burst_ms']):g} ms"
    return f"{loss}/{float(r['burst']):g}"


def _span(r: dict[str, Any]) -> float:
    """A result's span bound (``sim --span``), NaN where it was not asked for."""
    return float(r.get("span_mpjpe_mm_mean", math.nan))


def main(paths: list[str]) -> int:
    rows: list[dict[str, Any]] = []
    for p in paths:
        with open(p) as fh:
            rows += json.load(fh)["results"]
    by: dict[tuple[str, str, str], dict[str, Any]] = {}
    for r in rows:
        by[(str(r["clip"]), _point(r), str(r["strategy"]))] = r
    clips = sorted({k[0] for k in by})
    points = list(dict.fromkeys(k[1] for k in by))
    for cls, names in CLASSES.items():
        names = tuple(n for n in names if any(k[2] == n for k in by))
        if not names:
            continue
        with_span = any(math.isfinite(_span(r)) for k, r in by.items() if k[2] in names)
        print(f"\n**{cls}** (MPJPE mm, mean ± std over seeds; genie bound; wrong share)\n")
        head = "| clip | loss/burst | " + " | ".join(names) + " | genie | ratio |"
        head += " delay bound | its ratio |" if with_span else ""
        print(head)
        print("|" + "---|" * (head.count("|") - 1))
        ratios: dict[str, list[float]] = defaultdict(list)
        bounds: dict[str, list[float]] = defaultdict(list)
        for point in points:
            for clip in clips:
                cells = []
                got = [by.get((clip, point, n)) for n in names]
                if got[0] is None:
                    continue
                for cell in got:
                    if cell is None:
                        cells.append("-")
                        continue
                    w = float(cell["wrong_share"])
                    cells.append(
                        f"{float(cell['mpjpe_mm_mean']):.1f} ± {float(cell['mpjpe_mm_std']):.1f}"
                        + (f" (wrong {w:.2%})" if w else "")
                    )
                g = float(got[0]["genie_mpjpe_mm_mean"])
                base = [float(r["mpjpe_mm_mean"]) for r in got[1:] if r is not None]
                ratio = float(got[0]["mpjpe_mm_mean"]) / min(base) if base else float("nan")
                ratios[point].append(ratio)
                line = f"| {clip} | {point} | " + " | ".join(cells) + f" | {g:.1f} | {ratio:.2f} |"
                if with_span:
                    sp = [_span(r) for r in got if r is not None]
                    b = min((v for v in sp if math.isfinite(v)), default=math.nan)
                    bounds[point].append(b / min(base) if base else math.nan)
                    line += f" {b:.1f} | {bounds[point][-1]:.2f} |"
                print(line)
        print()
        for point, rs in ratios.items():
            print(
                f"- {point}: {names[0]} / best baseline = {sum(rs) / len(rs):.2f} "
                f"(mean over clips), worst clip {max(rs):.2f}"
                + (
                    f"; delay bound / best baseline = {sum(bounds[point]) / len(rs):.2f}"
                    if point in bounds
                    else ""
                )
            )
        sizes = []
        for n in names:
            r = next(r for k, r in by.items() if k[2] == n)
            sizes.append(f"{n} {r['bytes_per_frame']} B/frame, {float(r['delay_s']):.2f} s")
        print("- bytes (last clip listed) and delay: " + "; ".join(sizes))
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", help="`mocap-node sim --json` files")
    sys.exit(main(ap.parse_args().results))
