"""The live commands' user errors: one line on stderr and exit status 2, before any link
or socket is opened."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from tests.node._procs import CLI


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL
    )


@pytest.mark.parametrize(
    ("args", "what"),
    [
        (("send", "vmc://nohost", "--link", "udp://127.0.0.1:9"), "vmc://HOST:PORT"),
        (("send", "vmc://h:1", "--link", "udp://127.0.0.1:9", "--source-lag-ms", "-1"), "must be"),
        (("recv", "--link", "udp://127.0.0.1:9", "--vmc", "127.0.0.1:0"), "HOST:PORT"),
        (("recv", "--link", "udp://127.0.0.1:9", "--vmc-map", "m.json"), "needs --vmc"),
    ],
)
def test_live_usage_errors(args: tuple[str, ...], what: str) -> None:
    r = _run(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and what in lines[0], r.stderr


def test_bad_vmc_map_file(tmp_path: Path) -> None:
    f = tmp_path / "m.json"
    f.write_text('{"hip": "Pelvis"}')
    r = _run("recv", "--link", "udp://127.0.0.1:9", "--vmc", "127.0.0.1:39540", "--vmc-map", str(f))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0] and "not a humanoid bone" in lines[0]
