"""Sweeps on a Dask cluster (sim --scheduler): the same jobs give the local run's results."""

from __future__ import annotations

import dataclasses
import json
import socket
from pathlib import Path

import pytest

from node.cli import main
from node.sources import load_motion
from sim.experiment import CaseResult, Experiment

distributed = pytest.importorskip(
    "distributed", reason='needs Dask distributed: pip install "mocap-node[cluster]"'
)
from sim.cluster import ClusterError, connect, run_on_cluster  # noqa: E402

WALK = load_motion("builtin:walk", fps=30)


def _without_timing(r: CaseResult) -> str:
    """Every field but the timing, exactly (repr: floats to the last bit, NaN equal to NaN)."""
    d = dataclasses.asdict(r)
    d.pop("frame_ms_p99")  # the decoder's wall-clock time per frame: a measurement, not a result
    return repr(d)


@pytest.fixture(scope="module")
def cluster() -> object:
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as c:
        yield c


def test_a_sweep_on_a_local_cluster_equals_the_local_run(cluster: object) -> None:
    ex = Experiment(
        {"builtin:walk": WALK}, ["default", "interleaved"], [0.5], [10.0], seeds=2, genie=False
    )
    local = ex.run(workers=1)
    seen: list[tuple[int, int]] = []
    with distributed.Client(cluster, set_as_default=False) as client:
        remote = run_on_cluster(ex, client, progress=lambda i, n: seen.append((i, n)))
    assert [r.case for r in remote] == [r.case for r in local] == ex.cases()
    assert [_without_timing(r) for r in remote] == [_without_timing(r) for r in local]
    assert seen == [(i, len(local)) for i in range(1, len(local) + 1)]  # the progress bar


def test_sim_command_with_scheduler_writes_the_local_results(
    cluster: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["sim", "--clip", "builtin:walk", "--strategies", "default", "--seeds", "2"]
    argv += ["--loss", "0.6", "--burst", "12", "--no-genie"]
    assert main([*argv, "--workers", "1", "--json", str(tmp_path / "local.json")]) == 0
    address = cluster.scheduler_address  # type: ignore[attr-defined]
    assert address.startswith("tcp://")
    assert main([*argv, "--scheduler", address, "--json", str(tmp_path / "dask.json")]) == 0
    assert "2/2 runs" in capsys.readouterr().err
    rows = [json.loads((tmp_path / f).read_text())["results"] for f in ("local.json", "dask.json")]
    for r in rows[0] + rows[1]:
        r.pop("frame_ms_p99")
    assert rows[0] == rows[1] and len(rows[0]) == 1


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_an_unreachable_scheduler_is_one_line_within_the_timeout(
    capsys: pytest.CaptureFixture[str],
) -> None:
    address = f"tcp://127.0.0.1:{_closed_port()}"
    with pytest.raises(ClusterError, match=r"cannot reach the Dask scheduler .* within 1 s"):
        connect(address, timeout_s=1.0)
    argv = ["sim", "--clip", "builtin:walk", "--strategies", "default", "--seeds", "1"]
    assert main([*argv, "--scheduler", address, "--scheduler-timeout", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"mocap-node sim: error: cannot reach the Dask scheduler at '{address}' within 1 s "
        f"(Timed out trying to connect to {address} after 1 s)"
    ]
    assert main([*argv, "--scheduler", "tcp://127.0.0.1", "--scheduler-timeout", "1"]) == 2
    assert "cannot reach the Dask scheduler at 'tcp://127.0.0.1'" in capsys.readouterr().err
    assert main([*argv, "--scheduler", address, "--workers", "2"]) == 2
    assert "--workers sets local processes" in capsys.readouterr().err
