"""``mocap-node info`` and ``convert`` as a user runs them, errors included."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from node.cli import main
from tests.conftest import CLIP_FRAMES, DATA, needs_data


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "node.cli", *args], capture_output=True, text=True, timeout=120
    )


@needs_data
@pytest.mark.parametrize("clip", sorted(CLIP_FRAMES))
def test_info_json_gives_the_readme_frame_counts(
    clip: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["info", str(DATA / clip), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == CLIP_FRAMES[clip]
    assert {"fps", "joints", "duration_s"} <= info.keys()
    assert info["duration_s"] == pytest.approx(info["frames"] / info["fps"])


def test_convert_builtin_to_bvh_and_npz(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["convert", "builtin:flip", "--fps", "30", "-o", str(tmp_path / "f.bvh")]) == 0
    assert main(["convert", str(tmp_path / "f.bvh"), "-o", str(tmp_path / "f.npz")]) == 0
    npz = np.load(tmp_path / "f.npz")
    assert npz["positions"].shape[0] == 300 and float(npz["fps"]) == 30
    assert main(["info", str(tmp_path / "f.bvh"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["frames"] == 300


def test_cli_error_for_a_malformed_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT hips\n{\n  OFFSET 0 0\n")
    r = run_cli("info", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"{bad}:" in r.stderr
