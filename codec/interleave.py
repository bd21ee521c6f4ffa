"""Frame interleaving: the order in which the frames of a window are sent.

Frames are cut into blocks of ``D_I`` frames; each block is sent in a permuted order, one
frame per frame period, starting ``D_I + D_L`` frames after the block's first frame was
captured (the encoder needs the whole block, and frame ``t + D_L`` for the syndromes that ride
with frame ``t``). The permutation is a pure function of the config, so both ends derive it.

Kinds
-----
``random``  the paper's shuffle within the window (seeded)
``spread``  a golden-ratio stride: any run of consecutive packets maps to frames spread evenly
            across the window, so a burst shorter than the window never loses two neighbours
``none``    display order
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError

KINDS = ("none", "random", "spread")


@lru_cache(maxsize=32)
def permutation(kind: str, window: int, seed: int = 0) -> tuple[int, ...]:
    """``perm[i]`` = offset within the block of the ``i``-th frame sent."""
    if window < 1:
        raise ConfigError(f"interleaving window must be >= 1 frame, got {window}")
    if kind == "none" or window == 1:
        return tuple(range(window))
    if kind == "random":
        rng = np.random.default_rng(np.random.SeedSequence([seed, window, 0x11EA]))
        return tuple(int(x) for x in rng.permutation(window))
    if kind == "spread":
        stride = max(1, round(window * (math.sqrt(5) - 1) / 2))
        while math.gcd(stride, window) != 1:
            stride += 1
        return tuple((i * stride) % window for i in range(window))
    raise ConfigError(f"unknown interleaver {kind!r}; expected one of {', '.join(KINDS)}")


class Schedule:
    """When each frame is sent and played, in frame periods counted from frame 0's capture.

    Block ``b`` holds frames ``[b D, (b+1) D)``. Its last frame is captured at tick
    ``(b+1) D - 1``; after ``lead`` more ticks (``D_L``, so frame ``t + D_L`` exists for the
    syndromes) the block is sent one frame per tick, in the permuted order. ``trail``: the
    redundancy of frame ``t`` rides with frames up to ``t + trail`` instead (trailing
    offsets), which a frame's playout waits for.
    """

    def __init__(self, kind: str, window: int, lead: int, seed: int = 0, trail: int = 0) -> None:
        if lead < 0 or trail < 0:
            raise ConfigError(f"lead and trail must be >= 0 frames, got {lead} and {trail}")
        self.window = max(1, window)
        self.lead = lead
        self.trail = trail
        self.perm = np.array(permutation(kind, self.window, seed), dtype=np.int64)
        self.inv = np.empty_like(self.perm)
        self.inv[self.perm] = np.arange(self.window)
        self._inv = self.inv.tolist()  # (tick_of: plain ints, no numpy call per packet)

    def tick_of(self, frame: int) -> int:
        """:meth:`send_tick` of one frame, in plain integers: the receiver asks it several
        times a packet (measured: 3.6 us for one value through numpy, 0.26 us here; `live`'s
        ring stage at 120 fps went from 0.26 to 0.11 ms p50)."""
        block, offset = divmod(frame, self.window)
        return (block + 1) * self.window - 1 + self.lead + self._inv[offset]

    def send_tick(self, frames: NDArray[np.int64] | int) -> NDArray[np.int64]:
        t = np.asarray(frames, dtype=np.int64)
        block, offset = np.divmod(t, self.window)
        return np.asarray((block + 1) * self.window - 1 + self.lead + self.inv[offset])

    def frame_at_tick(self, tick: int) -> int | None:
        """The frame sent at ``tick``, or ``None`` before the first block is ready."""
        rel = tick - (self.window - 1) - self.lead
        if rel < 0:
            return None
        block, slot = divmod(rel, self.window)
        return block * self.window + int(self.perm[slot])

    def lead_in_at(self, tick: int) -> int | None:
        """``j`` when ``tick`` is the send tick of frame ``-j`` (``1 <= j <= lead``): a
        LEAD_IN frame before the stream (codec.wire), in the ticks before the first block
        where block ``-1`` (and earlier) would be sent; else ``None``."""
        rel = tick - (self.window - 1) - self.lead
        if rel >= 0 or tick < 0:
            return None
        block, slot = divmod(rel, self.window)
        f = block * self.window + int(self.perm[slot])
        return -f if -self.lead <= f < 0 else None

    def one_residue_share(self, offsets: tuple[int, ...], period: int) -> float:
        """Share of frames whose own packet and every packet carrying their redundancy at
        ``offsets`` (frame ``t``'s rides with frame ``t - d``: leading ``d > 0``, an earlier
        frame; trailing, a later one) go out on ticks of one residue mod ``period``. At one
        packet a tick, a loss that repeats every ``period`` packets (a Gilbert-Elliott chain
        of mean burst 1 at 50 % alternates strictly; a TDMA slot; a periodic sender beside
        it on a CAN bus) takes such a frame whole. Exact: the pattern repeats within
        ``period`` blocks."""
        if period < 2:
            raise ConfigError(f"a period of loss is at least 2 packets, got {period}")
        if not offsets:
            return 1.0  # (a frame's one packet)
        n = period * self.window
        f = np.arange(n, dtype=np.int64) + 4 * (self.window + max(abs(d) for d in offsets))
        r = self.send_tick(f) % period
        same = np.ones(n, dtype=bool)
        for d in offsets:
            same &= self.send_tick(f - d) % period == r
        return float(same.mean())

    @property
    def latency_frames(self) -> int:
        """Capture-to-playout delay of every frame, in frame periods: the wait for its block
        and ``lead`` (``D + lead - 1`` at most), the block's transmission (``D``), and one
        period for the last packet to arrive: ``2 D + lead - 1``; trailing redundancy comes
        up to ``trail`` frames later (the frame ``trail`` on is sent at most that much
        later): ``2 D + trail - 1``."""
        return 2 * self.window + self.lead + self.trail - 1
