"""Packet-loss channel models: pure, seeded, and shared by the simulator, the virtual
transport and the relay.

Spec strings (the CLI's ``--loss``, the virtual link's ``loss=``):

* ``none``                  no loss
* ``bernoulli:P``           independent loss with probability P
* ``ge:LOSS,BURST``         Gilbert-Elliott with stationary loss LOSS and mean burst BURST
  packets (a Bad state that always loses, a Good state that never does)
* ``ge:P,R,1-H,1-K``        netem's ``gemodel p r 1-h 1-k``: G->B and B->G transition
  probabilities and the loss probabilities in Bad and in Good
* ``ge-ms:LOSS,BURST_MS``   Gilbert-Elliott in time: stationary loss LOSS, a Bad state lasting
  BURST_MS milliseconds on average, whatever the packet rate (so presets that send different
  numbers of packets per frame meet the same channel); it needs each packet's send time
  (:meth:`LossModel.lost_at`), which the link model, the relay and the simulator give
* ``trace:FILE``            replay a recorded pattern (``0``/``1`` per packet, 1 = lost;
  whitespace and ``#`` comments ignored), cycling when it ends
"""

from __future__ import annotations

import math
import os
import random
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

#: largest loss trace read, in bytes: 4 MiB holds 2 million packet decisions (with separators),
#: over half an hour at 1,000 packets/s before the pattern cycles; a trace is read whole into
#: memory, so a bound keeps a wrong path (a log file, a disk image) from filling it
MAX_TRACE_BYTES = 4 << 20


class ChannelSpecError(ValueError):
    """A loss or impairment spec that cannot be parsed or is out of range."""


@dataclass
class LossStats:
    """Realised statistics of a loss pattern."""

    packets: int
    lost: int
    loss_rate: float
    mean_burst: float
    bursts: int


def loss_stats(lost: NDArray[np.bool_]) -> LossStats:
    """Loss rate and mean burst length (runs of consecutive losses) of a pattern."""
    a = np.asarray(lost, dtype=bool)
    n = int(a.size)
    k = int(a.sum())
    starts = int(np.sum(a[1:] & ~a[:-1]) + (1 if n and a[0] else 0))
    return LossStats(n, k, k / n if n else 0.0, k / starts if starts else 0.0, starts)


class LossModel:
    """Decides, packet by packet, whether a packet is lost. Seeded, so runs repeat."""

    def lost(self) -> bool:
        raise NotImplementedError

    def lost_at(self, t: float) -> bool:
        """Whether a packet sent at ``t`` (seconds, any origin) is lost; models that count
        packets rather than time ignore ``t``."""
        return self.lost()

    def pattern(self, n: int) -> NDArray[np.bool_]:
        """The next ``n`` decisions as an array (True = lost)."""
        return np.fromiter((self.lost() for _ in range(n)), dtype=bool, count=n)

    def pattern_at(self, times: NDArray[np.float64]) -> NDArray[np.bool_]:
        """The decisions for packets sent at ``times`` (seconds)."""
        return np.fromiter((self.lost_at(float(t)) for t in times), dtype=bool, count=len(times))

    @property
    def expected_loss(self) -> float:
        raise NotImplementedError


class NoLoss(LossModel):
    def lost(self) -> bool:
        return False

    def pattern(self, n: int) -> NDArray[np.bool_]:
        return np.zeros(n, dtype=bool)

    @property
    def expected_loss(self) -> float:
        return 0.0


class Bernoulli(LossModel):
    def __init__(self, p: float, seed: int = 0) -> None:
        _check_prob("loss probability", p)
        self.p = p
        self._rng = random.Random(seed)

    def lost(self) -> bool:
        return self._rng.random() < self.p

    @property
    def expected_loss(self) -> float:
        return self.p


class GilbertElliott(LossModel):
    """Two-state Markov loss (netem ``gemodel`` semantics).

    Parameters
    ----------
    p : probability Good -> Bad per packet
    r : probability Bad -> Good per packet (mean time in Bad is 1 / r packets)
    loss_bad : loss probability in Bad (netem's 1 - h)
    loss_good : loss probability in Good (netem's 1 - k)
    """

    def __init__(
        self, p: float, r: float, loss_bad: float = 1.0, loss_good: float = 0.0, seed: int = 0
    ) -> None:
        for name, v in (("p", p), ("r", r), ("1-h", loss_bad), ("1-k", loss_good)):
            _check_prob(name, v)
        if p + r <= 0:
            raise ChannelSpecError("Gilbert-Elliott needs p + r > 0")
        self.p, self.r, self.loss_bad, self.loss_good = p, r, loss_bad, loss_good
        self._rng = random.Random(seed)
        # start in the stationary distribution so short runs are unbiased
        self._bad = self._rng.random() < self.pi_bad

    @classmethod
    def from_loss_burst(cls, loss: float, burst: float, seed: int = 0) -> GilbertElliott:
        """The simple Gilbert model with stationary loss ``loss`` and mean burst ``burst``."""
        if not 0.0 <= loss < 1.0:
            raise ChannelSpecError(f"loss must be in [0, 1), got {loss:g}")
        if burst < 1.0:
            raise ChannelSpecError(f"mean burst must be >= 1 packet, got {burst:g}")
        r = 1.0 / burst
        p = r * loss / (1.0 - loss)
        if p > 1.0:
            raise ChannelSpecError(
                f"loss {loss:g} with burst {burst:g} needs p = {p:.3g} > 1: raise the burst length"
            )
        return cls(p, r, 1.0, 0.0, seed)

    @property
    def pi_bad(self) -> float:
        return self.p / (self.p + self.r)

    def lost(self) -> bool:
        rnd = self._rng.random
        if self._bad:
            drop = rnd() < self.loss_bad
            if rnd() < self.r:
                self._bad = False
        else:
            drop = rnd() < self.loss_good
            if rnd() < self.p:
                self._bad = True
        return drop

    @property
    def expected_loss(self) -> float:
        return self.pi_bad * self.loss_bad + (1 - self.pi_bad) * self.loss_good


#: longest mean burst of ``ge-ms``: a minute (beyond it the "channel" is an outage)
MAX_BURST_MS = 60_000.0


#: ge-ms: the longest stretch from time 0 to a first packet over which the path is drawn
#: (the simulator's first packets leave within a window of 0; a link's clock is far from it)
PATH_FROM_ZERO_S = 60.0
#: ge-ms: a gap between packets of more mean cycles than this forgets the state (the chain
#: is mixed to e^-50), instead of drawing every period in it
GAP_CYCLES = 50.0
#: ge-ms: the shortest mean burst (below it a second of stream draws a thousand periods)
MIN_BURST_MS = 1.0


class GilbertElliottTime(LossModel):
    """Gilbert-Elliott in continuous time: the channel is Bad (every packet lost) or Good
    (none lost); Bad lasts ``burst_ms`` on average and holds ``loss`` of the time.

    The seed draws one path of the two-state chain in time (exponential sojourns: Bad for
    ``burst_ms`` on average, Good for ``burst_ms (1 - loss) / loss``, the first state from
    the stationary distribution), and a packet is lost when its send time falls in a Bad
    period. So packets sent at the same instant share a state, a burst costs a stream the
    same time whatever its packet rate, and streams that send different numbers of packets
    meet the same channel on the same seed (paired). Until the fifteenth session each packet
    drew its own transition, so two presets with different packet counts met different
    paths on one seed (the review's `live` at offsets 1, 3 came out 0.67x its baseline on
    07_05 with 40 seeds, by luck).
    """

    def __init__(self, loss: float, burst_ms: float, seed: int = 0) -> None:
        if not 0.0 <= loss < 1.0:
            raise ChannelSpecError(f"loss must be in [0, 1), got {loss:g}")
        if not MIN_BURST_MS <= burst_ms <= MAX_BURST_MS:
            raise ChannelSpecError(
                f"mean burst must be in [{MIN_BURST_MS:g}, {MAX_BURST_MS:g}] ms, got {burst_ms:g}"
            )
        self.loss, self.burst_ms = loss, burst_ms
        self._rng = random.Random(seed)
        self._bad = self._rng.random() < loss  # the stationary distribution
        self._until: float | None = None  # the end of the current period (s)

    def _sojourn(self) -> float:
        """A period of the current state, in seconds (Good: none when nothing is lost)."""
        mean_s = self.burst_ms / 1000.0
        if not self._bad:
            if self.loss == 0.0:
                return math.inf
            mean_s *= (1.0 - self.loss) / self.loss
        return self._rng.expovariate(1.0 / mean_s)

    def lost(self) -> bool:
        raise ChannelSpecError(
            "ge-ms loss needs each packet's send time (LossModel.lost_at); "
            "use ge:LOSS,BURST for a packet-counted channel"
        )

    def lost_at(self, t: float) -> bool:
        if not math.isfinite(t):
            raise ChannelSpecError(f"a packet's send time must be finite, got {t}")
        if self._until is None:
            # the path starts at time 0, so streams whose first packets leave at different
            # ticks meet the same channel (the simulator's times); a clock far from 0 (a
            # link's monotonic time) starts it at its first packet instead (memoryless)
            self._until = (0.0 if 0.0 <= t <= PATH_FROM_ZERO_S else t) + self._sojourn()
        # a packet earlier than the last (reordered on its way in) shares its state
        cycle_s = self.burst_ms / 1000.0 / self.loss if self.loss else math.inf
        if t - self._until > GAP_CYCLES * cycle_s:  # (a long silence: the state forgotten)
            self._bad = self._rng.random() < self.loss
            self._until = t + self._sojourn()
        while t >= self._until:
            self._bad = not self._bad
            self._until += self._sojourn()
        return self._bad

    @property
    def expected_loss(self) -> float:
        return self.loss


class TraceReplay(LossModel):
    def __init__(self, pattern: NDArray[np.bool_], source: str = "trace") -> None:
        self._pattern = np.asarray(pattern, dtype=bool)
        if self._pattern.size == 0:
            raise ChannelSpecError(f"{source}: empty loss trace")
        self._i = 0

    @classmethod
    def from_file(cls, path: str | Path) -> TraceReplay:
        """Read a trace file: a regular file of at most ``MAX_TRACE_BYTES`` bytes.

        A device (``/dev/zero``) or a FIFO is refused before any read, and the file is opened
        non-blocking, so neither can hang the caller or fill its memory.
        """
        p = Path(path)
        try:
            fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        except OSError as e:
            raise ChannelSpecError(f"{p}: cannot read loss trace ({e.strerror})") from e
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise ChannelSpecError(
                    f"{p}: not a regular file; expected a loss trace file of 0s and 1s"
                )
            if st.st_size > MAX_TRACE_BYTES:
                raise ChannelSpecError(
                    f"{p}: loss trace larger than {MAX_TRACE_BYTES:,} bytes "
                    f"({st.st_size:,}); expected a shorter pattern (it cycles)"
                )
            with os.fdopen(fd, "rb", closefd=False) as f:
                data = f.read(MAX_TRACE_BYTES + 1)  # bounded even if the file grows meanwhile
        except OSError as e:
            raise ChannelSpecError(f"{p}: cannot read loss trace ({e.strerror})") from e
        finally:
            os.close(fd)
        if len(data) > MAX_TRACE_BYTES:
            raise ChannelSpecError(f"{p}: loss trace larger than {MAX_TRACE_BYTES:,} bytes")
        text = data.decode("utf-8", errors="replace")
        bits: list[bool] = []
        for n, line in enumerate(text.splitlines(), start=1):
            for ch in line.split("#", 1)[0]:
                if ch in "01":
                    bits.append(ch == "1")
                elif not ch.isspace() and ch != ",":
                    raise ChannelSpecError(f"{p}:{n}: expected 0 or 1 in a loss trace, got {ch!r}")
        return cls(np.array(bits, dtype=bool), str(p))

    def lost(self) -> bool:
        v = bool(self._pattern[self._i])
        self._i = (self._i + 1) % self._pattern.size
        return v

    @property
    def expected_loss(self) -> float:
        return float(self._pattern.mean())


def _check_prob(name: str, v: float) -> None:
    if not 0.0 <= v <= 1.0:
        raise ChannelSpecError(f"{name} must be a probability in [0, 1], got {v:g}")


_SPEC_FORMS = "none, bernoulli:P, ge:LOSS,BURST, ge:P,R,1-H,1-K, ge-ms:LOSS,BURST_MS or trace:FILE"


def parse_loss(spec: str, seed: int = 0) -> LossModel:
    """Build a loss model from a spec string (see the module docstring)."""
    s = spec.strip()
    kind, _, arg = s.partition(":")
    kind = kind.lower()
    if kind not in ("none", "0", "bernoulli", "ge", "ge-ms", "trace"):
        raise ChannelSpecError(
            f"bad loss spec {spec!r}: unknown model {kind!r}; expected {_SPEC_FORMS}"
        )
    try:
        nums = [float(x) for x in arg.split(",")] if arg and kind != "trace" else []
    except ValueError as e:
        raise ChannelSpecError(f"loss spec {spec!r}: expected numbers after '{kind}:'") from e
    if kind in ("none", "0") and not arg:
        return NoLoss()
    if kind == "bernoulli" and len(nums) == 1:
        return Bernoulli(nums[0], seed)
    if kind == "ge" and len(nums) == 2:
        return GilbertElliott.from_loss_burst(nums[0], nums[1], seed)
    if kind == "ge" and len(nums) == 4:
        return GilbertElliott(nums[0], nums[1], nums[2], nums[3], seed=seed)
    if kind == "ge-ms" and len(nums) == 2:
        return GilbertElliottTime(nums[0], nums[1], seed)
    if kind == "trace" and arg:
        return TraceReplay.from_file(arg)
    raise ChannelSpecError(f"bad loss spec {spec!r}: expected {_SPEC_FORMS}")


@dataclass
class Impairments:
    """Everything a link does to a packet besides losing it. Probabilities per packet."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    reorder: float = 0.0  # probability that a packet is held back by an extra delay
    reorder_ms: float = 20.0
    duplicate: float = 0.0
    corrupt: float = 0.0  # probability that one random byte of the packet is changed

    def __post_init__(self) -> None:
        for name in ("reorder", "duplicate", "corrupt"):
            _check_prob(name, getattr(self, name))
        for name in ("delay_ms", "jitter_ms", "reorder_ms"):
            if getattr(self, name) < 0:
                raise ChannelSpecError(f"{name} must be >= 0, got {getattr(self, name):g}")


@dataclass
class LinkModel:
    """A lossy, impaired link: packets in, (delivery time, packet) pairs out."""

    loss: LossModel = field(default_factory=NoLoss)
    impairments: Impairments = field(default_factory=Impairments)
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed ^ 0x5EED)
        self.dropped = 0
        self.passed = 0

    def apply(self, packet: bytes, now: float) -> list[tuple[float, bytes]]:
        """What the link delivers for one packet sent at ``now`` (seconds)."""
        if self.loss.lost_at(now):
            self.dropped += 1
            return []
        self.passed += 1
        imp = self.impairments
        rnd = self._rng.random
        copies = 2 if imp.duplicate and rnd() < imp.duplicate else 1
        out = []
        for _ in range(copies):
            t = now + imp.delay_ms / 1000.0
            if imp.jitter_ms:
                t += rnd() * imp.jitter_ms / 1000.0
            if imp.reorder and rnd() < imp.reorder:
                t += imp.reorder_ms / 1000.0
            data = packet
            if imp.corrupt and packet and rnd() < imp.corrupt:
                b = bytearray(packet)
                i = self._rng.randrange(len(b))
                b[i] ^= self._rng.randrange(1, 256)
                data = bytes(b)
            out.append((t, data))
        return out
