from __future__ import annotations

import numpy as np
import pytest

from sim.channel import loss_stats
from transports import open_transport


def _run(spec: str, seed: int, n: int, name: str) -> np.ndarray:
    with (
        open_transport(f"virtual://{name}?loss={spec}&seed={seed}") as a,
        open_transport(f"virtual://{name}") as b,
    ):
        for i in range(n):
            a.send(i.to_bytes(4, "little"))
        got = set()
        while (p := b.recv(0)) is not None:
            got.add(int.from_bytes(p, "little"))
    return np.array([i not in got for i in range(n)])


@pytest.mark.parametrize(
    "spec, loss, burst",
    [("ge:0.74,35", 0.74, 35.0), ("ge:0.3,5", 0.3, 5.0), ("bernoulli:0.1", 0.1, 1 / 0.9)],
)
def test_realised_loss_and_burst_match_the_model(spec: str, loss: float, burst: float) -> None:
    """10^5 packets per seed. At burst 35 that is only ~2,100 bursts, whose mean has a ~2 %
    standard error, so the burst check pools three seeds (3 x 10^5 packets); the loss rate is
    checked seed by seed."""
    runs = [_run(spec, seed, 100_000, f"stats-{spec}-{seed}") for seed in (1, 2, 3)]
    for lost in runs:
        assert abs(loss_stats(lost).loss_rate - loss) <= 0.02 * max(loss, 0.5)
    pooled = [loss_stats(lost) for lost in runs]
    mean_burst = sum(s.lost for s in pooled) / sum(s.bursts for s in pooled)
    assert abs(mean_burst - burst) <= 0.02 * burst


def test_every_endpoint_sees_the_same_pattern_and_not_itself() -> None:
    with (
        open_transport("virtual://fan?loss=bernoulli:0.5&seed=9") as a,
        open_transport("virtual://fan") as b,
        open_transport("virtual://fan") as c,
    ):
        for i in range(200):
            a.send(bytes([i]))
        got_b = [b.recv(0) for _ in range(200)]
        got_c = [c.recv(0) for _ in range(200)]
        assert got_b == got_c
        assert a.recv(0) is None


def test_delay_reorder_duplicate_corrupt() -> None:
    # a reordered packet is held back by the link model's fixed extra delay (not a URL option)
    url = "virtual://imp?delay_ms=20&reorder=0.3&duplicate=0.2&corrupt=0.1&seed=2"
    with open_transport(url) as a, open_transport("virtual://imp") as b:
        for i in range(300):
            a.send(i.to_bytes(2, "big") * 8)
        assert b.recv(0) is None  # nothing before the delay
        got = []
        while (p := b.recv(0.2)) is not None:
            got.append(p)
    assert len(got) > 300  # duplicates
    ids = [int.from_bytes(p[:2], "big") for p in got if p == p[:2] * 8]
    assert ids != sorted(ids)  # reordered
    assert sum(p != p[:2] * 8 for p in got) > 10  # corrupted


_COLLECT_UNDER_THE_LOCK = """
import gc
from transports import UrlError, open_transport, virtual
with virtual._lock:
    try:
        open_transport("virtual://refused?loss=ge:1.7,3")
    except UrlError:
        pass
    gc.collect()
assert "refused" not in virtual.open_channels()
print("ok")
"""


def test_a_refused_endpoint_collected_while_the_registry_is_locked_does_not_deadlock() -> None:
    """An endpoint whose URL its __init__ refused is collected later, whenever the garbage
    collector runs, and closes itself from __del__. That hung a whole test run: it was
    collected inside the leak check's open_channels, which held the registry's lock, and
    its close took the lock again in the same thread. Now a refused endpoint's close
    touches no registry (it never joined a channel). In a process of its own, so that a
    regression fails here instead of hanging the run."""
    import subprocess
    import sys

    try:
        run = subprocess.run(
            [sys.executable, "-c", _COLLECT_UNDER_THE_LOCK],
            capture_output=True,
            text=True,
            timeout=60,
        )
    except subprocess.TimeoutExpired:
        pytest.fail("closing a refused endpoint deadlocked on the registry lock")
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr
