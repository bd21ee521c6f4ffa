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
from tests.motion_files import TINY_ASF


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


# -- crafted motion files: one clear line naming file, line and expectation -----------------


def _bvh(frame_time: str = "0.0333333", offset: str = "0 0 0", depth: int = 1) -> str:
    """A small BVH: a root and ``depth - 1`` joints, each nested in the one before."""
    head = [
        "HIERARCHY",
        "ROOT hips",
        "{",
        f"  OFFSET {offset}",
        "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ]
    for d in range(depth - 1):
        head += [f"JOINT j{d}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    head += ["End Site", "{", "OFFSET 0 1 0", "}", *["}"] * (depth - 1), "}"]
    values = " ".join(["0"] * (6 + 3 * (depth - 1)))
    return "\n".join([*head, "MOTION", "Frames: 2", f"Frame Time: {frame_time}", values, values])


_AMC = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nlfemur 10 0 0\n"

# name: (file name, its text, extra convert arguments, line the message names, what it says)
CRAFTED = {
    "bvh nested 1200 deep converts": ("deep.bvh", _bvh(depth=1200), [], None, None),
    "bvh nan offset": ("nan.bvh", _bvh(offset="nan 0 0"), [], 4, "finite number in OFFSET"),
    "bvh inf offset": ("inf.bvh", _bvh(offset="0 inf 0"), [], 4, "finite number in OFFSET"),
    "bvh frame time 1e-300": ("tiny.bvh", _bvh("1e-300"), ["--fps", "30"], 13, "frame time"),
    "bvh frame time 1e5": ("slow.bvh", _bvh("1e5"), [], 13, "frame time between"),
    "bvh frame time nan": ("ftnan.bvh", _bvh("nan"), [], 13, "finite number in Frame Time"),
    "asf root axis QQQ": (
        "01.asf",
        TINY_ASF.replace("   axis XYZ", "   axis QQQ"),
        [],
        7,
        "axis order of X, Y and Z",
    ),
    "asf bone axis XY": (
        "01.asf",
        TINY_ASF.replace("axis 0 0 20 XYZ", "axis 0 0 20 XY"),
        [],
        16,
        "axis order of X, Y and Z",
    ),
    "asf length nan": (
        "01.asf",
        TINY_ASF.replace("length 10", "length nan"),
        [],
        15,
        "finite number in length",
    ),
    "asf length missing": (
        "01.asf",
        TINY_ASF.replace("length 10", "length"),
        [],
        15,
        "expected 1 value after 'length'",
    ),
    "asf position of two values": (
        "01.asf",
        TINY_ASF.replace("position 0 0 0", "position 0 0"),
        [],
        8,
        "expected 3 values after 'position'",
    ),
    "asf units length inf": (
        "01.asf",
        TINY_ASF.replace("length 0.45", "length inf"),
        [],
        3,
        "finite number in units length",
    ),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
@pytest.mark.parametrize("command", ["info", "convert"])
def test_a_crafted_motion_file_is_one_clear_line(case: str, command: str, tmp_path: Path) -> None:
    name, text, extra, line, needle = CRAFTED[case]
    bad = tmp_path / name
    bad.write_text(text)
    target = bad
    if name.endswith(".asf"):  # the CLI reads an ASF through the AMC beside it
        target = tmp_path / "01_01.amc"
        target.write_text(_AMC)
    out = tmp_path / "out.bvh"
    args = [command, str(target)] + ([*extra, "-o", str(out)] if command == "convert" else [])
    r = run_cli(*args)
    assert "Traceback" not in r.stderr, r.stderr
    if needle is None:  # a valid file, however odd: it must simply work
        assert r.returncode == 0, r.stderr
        if command == "convert":
            assert run_cli("info", str(out)).returncode == 0
        return
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert f"{bad}:{line}: expected" in lines[0], lines[0]
    assert needle in lines[0], lines[0]
    assert not out.exists()  # nothing non-finite or half-read is ever written out


@pytest.mark.parametrize("fps", ["1e7", "1e300", "inf"])
def test_convert_to_an_absurd_rate_is_one_clear_line(fps: str, tmp_path: Path) -> None:
    """``resample`` refuses a rate that would build more than MAX_RESAMPLED_JOINT_FRAMES
    (a MemoryError or ValueError traceback before), and a rate that is not finite."""
    out = tmp_path / "o.bvh"
    r = run_cli("convert", "builtin:walk", "--fps", fps, "-o", str(out))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "joint-frames; expected a lower rate" in r.stderr or "finite" in r.stderr
    assert not out.exists()
