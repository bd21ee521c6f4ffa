"""Resolve a motion PATH argument: a BVH file, an AMC file (with its ASF), or ``builtin:NAME``.

The live sources ``send`` also takes live in rooms of their own: :mod:`node.vmc_source`
(``vmc://HOST:PORT``), :mod:`node.jsonl_source` (``-``, JSON lines on standard input), both
driven by :mod:`node.live_send`.
"""

from __future__ import annotations

import re
from pathlib import Path

from codec.errors import MotionFormatError
from codec.formats import read_amc, read_asf, read_bvh
from codec.skeleton import Motion, resample
from sim.synth import builtin_motion

AMC_FPS = 120.0  # CMU's capture rate; AMC files do not carry one


def find_asf(amc: Path) -> Path:
    """The ASF next to ``amc`` whose name starts with the AMC's subject number.

    ``07_05-walk.amc`` -> ``07-walk.asf``; ``85_14.amc`` -> ``85.asf``.
    """
    m = re.match(r"^(\d+)", amc.name)
    if not m:
        raise MotionFormatError(amc, None, "cannot tell the subject number; pass --skeleton ASF")
    subject = m.group(1)
    cands = sorted(
        p for p in amc.parent.glob("*.asf") if re.match(rf"^0*{int(subject)}(\D|$)", p.name)
    )
    if not cands:
        raise MotionFormatError(
            amc,
            None,
            f"no skeleton found: expected an ASF named {subject}*.asf beside it, "
            "or pass --skeleton ASF",
        )
    return cands[0]


def load_motion(spec: str, skeleton: str | None = None, fps: float | None = None) -> Motion:
    """Load any motion PATH the CLI accepts, optionally resampled to ``fps``."""
    if spec.startswith("builtin:"):
        motion = builtin_motion(spec.split(":", 1)[1])
    else:
        p = Path(spec)
        ext = p.suffix.lower()
        if ext == ".bvh":
            motion = read_bvh(p)
        elif ext == ".amc":
            if not p.exists():
                raise MotionFormatError(p, None, "file not found")
            asf = read_asf(Path(skeleton) if skeleton else find_asf(p))
            motion = read_amc(p, asf, AMC_FPS)
        elif ext == ".asf":
            raise MotionFormatError(
                p,
                None,
                "an ASF holds only a skeleton; give the AMC motion and this file with --skeleton",
            )
        else:
            raise MotionFormatError(
                p, None, "unknown motion format: expected .bvh, .amc or builtin:walk|jump|flip"
            )
    if fps is not None:
        motion = resample(motion, fps)
    return motion
