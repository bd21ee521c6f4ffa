"""Shared fixtures: where the shared CMU clips are, and a skip when they are absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import codec

_HERE = Path(__file__).resolve().parent
# Default: ../shared/data/cmu beside the repo, found from this file. scripts/test.sh runs a copy
# of tests/ in a temporary directory, where that guess is wrong, so it sets MOCAP_DATA.
DATA = Path(os.environ.get("MOCAP_DATA", _HERE.parent.parent / "shared" / "data" / "cmu"))


def pytest_report_header() -> str:
    # Says which copy of the code is under test: the source tree (editable install) or an
    # installed wheel in site-packages.
    return f"mocap-node under test: {Path(codec.__file__).resolve().parent.parent}"


# Frame counts from ../shared/data/cmu/README.md
CLIP_FRAMES = {
    "03_03.bvh": 299,
    "003_01.bvh": 215,
    "003_02.bvh": 182,
    "07_05-walk.amc": 517,
    "131_04-dance.amc": 1086,
    "135_06-martialArts.amc": 3261,
    "85_14-neo.bvh": 700,
}

needs_data = pytest.mark.skipif(
    not DATA.is_dir(),
    reason=f"shared CMU clips not found at {DATA} (set MOCAP_DATA to the folder to run these)",
)


@pytest.fixture
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"shared CMU clips not found at {DATA}")
    return DATA
