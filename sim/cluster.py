"""Sweeps on a Dask distributed cluster: ``mocap-node sim --scheduler tcp://HOST:8786``.

The jobs are the local sweep's own: :meth:`sim.experiment.Experiment.cases`, each run by
:func:`sim.experiment.run_case`, so a case gives the same result wherever it runs (its loss
pattern comes from its seed, nothing from the machine). The clips are sent to every worker
once (``scatter``, broadcast), the cases are mapped over the cluster, and results come back
in the order of the cases whatever order they finish in. Workers need this package
installed at the same version (``pip install "mocap-node[cluster]"`` then
``dask worker tcp://HOST:8786``).

Needs the ``cluster`` extra (``dask[distributed]``); imported only when ``--scheduler`` is
given, so the default local run does not pay for it.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from typing import Any

from codec.skeleton import Motion

from . import experiment
from .experiment import Case, CaseResult, Experiment

DEFAULT_TIMEOUT_S = 10.0
INSTALL_HINT = 'pip install "mocap-node[cluster]"'


class ClusterError(OSError):
    """The scheduler cannot be reached, has no workers, or Dask is missing (one line)."""


def _run_remote(case: Case, motions: dict[str, Motion], overrides: dict[str, object]) -> CaseResult:
    """One case on a worker: the clips arrive as the scattered dict (set once per process)."""
    for name, motion in motions.items():
        experiment._motions.setdefault(name, motion)
    return experiment.run_case(case, overrides)


def _probe(address: str, timeout_s: float) -> None:
    """Open and close one Dask comm to ``address``, with the handshake, in a private event
    loop: a refused, silent or non-Dask endpoint fails here, before a Client exists (a
    Client that fails to start retries, logs, and blocks the interpreter's exit closing)."""
    import asyncio

    from distributed.comm import connect as comm_connect

    async def handshake() -> None:
        comm = await comm_connect(address, timeout=timeout_s)
        await comm.close()

    asyncio.run(asyncio.wait_for(handshake(), timeout_s + 1.0))


def connect(address: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> Any:
    """A ``distributed.Client`` on ``address`` with at least one worker, or a one-line
    ClusterError within about ``timeout_s`` (twice that at most: reaching the scheduler,
    then waiting for a worker)."""
    try:
        from distributed import Client
    except ImportError as e:
        raise ClusterError(f"--scheduler needs Dask distributed: {INSTALL_HINT}") from e
    # the client logs its own retries and tracebacks: the caller prints one line instead
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        _probe(address, timeout_s)
        client = Client(address, timeout=timeout_s, set_as_default=False)
    except Exception as e:  # any failure to talk to it is the same answer to the user
        reason = (str(e).splitlines() or [""])[0] or type(e).__name__
        if isinstance(e, MemoryError):
            reason = "it does not speak the Dask protocol"
        raise ClusterError(
            f"cannot reach the Dask scheduler at {address!r} within {timeout_s:g} s ({reason})"
        ) from None
    finally:
        log.setLevel(level)
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except (OSError, TimeoutError) as e:
        client.close()
        raise ClusterError(
            f"the Dask scheduler at {address!r} has no worker after {timeout_s:g} s "
            f"(start one with `dask worker {address}`)"
        ) from e
    return client


def run_on_cluster(
    ex: Experiment,
    scheduler: str | Any,
    progress: Callable[[int, int], None] | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> list[CaseResult]:
    """Run ``ex``'s cases on the cluster of ``scheduler`` (an address, or a Client that stays
    open); returns the results in case order, as :meth:`Experiment.run` does."""
    own = isinstance(scheduler, str)
    client: Any = connect(scheduler, timeout_s) if own else scheduler
    try:
        from distributed import as_completed

        cases = ex.cases()
        run_id = uuid.uuid4().hex[:12]
        [motions] = client.scatter([ex.motions], broadcast=True)
        futures = client.map(
            _run_remote,
            cases,
            motions=motions,
            overrides=ex.overrides,
            pure=False,
            # unique per sweep: a shared scheduler treats equal keys as the same result
            key=[f"mocap-sim-{run_id}-{i}" for i in range(len(cases))],
        )
        where = {f.key: i for i, f in enumerate(futures)}
        results: list[CaseResult | None] = [None] * len(cases)
        for done, fut in enumerate(as_completed(futures, loop=client.loop), start=1):
            results[where[fut.key]] = fut.result()
            if progress:
                progress(done, len(cases))
        return [r for r in results if r is not None]
    finally:
        if own:
            client.close()
