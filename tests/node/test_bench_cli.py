"""The benchmark commands run and print the documented JSON (their numbers are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from node.cli import main


def test_bench_ldpc_json_has_the_documented_fields(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "ldpc", "--json", "--blocks", "200"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = {c["name"] for c in out["cases"]}
    assert {"paper", "k96m48", "k96m48-erasure"} <= names
    for c in out["cases"]:
        for key in (
            "k",
            "m",
            "us_per_block_p50",
            "frame_ms_p50",
            "frame_ms_p99",
            "frame_ms_worst",
            "fer",
            "ldpc_pkg_us_per_block_p50",
        ):
            assert key in c
        assert 0.0 <= c["fer"] <= 1.0
        # the per-block figure is the per-frame median over that frame's blocks (as many as
        # the worst case decoded)
        blocks = sum(c["worst_status"].values())
        assert blocks > 0 and c["us_per_block_p50"] * blocks == pytest.approx(
            c["frame_ms_p50"] * 1e3
        )
        # the worst case ran BP on every block, and BP solved none of them (all went on to OSD)
        assert c["worst_iterations_min"] >= 1 and c["worst_status"]["BP"] == 0


def test_bench_rejects_too_few_blocks(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "ldpc", "--blocks", "5"]) == 2
    assert "--blocks must be at least 100" in capsys.readouterr().err


def test_bench_transports_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "transports", "--json", "--blocks", "200"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = {t["name"] for t in out["transports"]}
    assert {"udp-64", "udp-1200", "serial-64", "serial-1200", "can-64", "virtual-64"} <= names
    for t in out["transports"]:
        assert t["received"] == t["packets"] and t["packets_per_s"] > 0


def test_bench_decode_times_frames_that_lost_every_key() -> None:
    from node import bench_decode

    res = bench_decode.run_decode_bench(seconds=25.0, every=20)
    cases = res["cases"]
    assert isinstance(cases, list)
    presets = {c["preset"] for c in cases}
    assert {"paper", "duplicate", "default"} <= presets
    for c in cases:
        assert c["frames_timed"] > 0 and c["all_keys_lost"]
    # the timed frames took the recovery path, not only interpolation: presets that carry
    # redundancy got keys of frames that lost all of their own back; one without has none
    share = {c["preset"]: c["recovered_share"] for c in cases}
    assert min(share["paper"], share["duplicate"], share["default"]) > 0, share
    assert share["simple"] == 0, share


def test_bench_decode_on_a_clip_at_any_rate_with_several_performers(data_dir: Path) -> None:
    from node import bench_decode

    clip = str(data_dir / "85_14-neo.bvh")
    res = bench_decode.run_decode_bench(clip, 60.0, ["interactive", "limits"], 2, seconds=8.0)
    assert "85_14-neo.bvh" in str(res["clip"])
    cases = res["cases"]
    assert isinstance(cases, list) and [c["preset"] for c in cases] == ["interactive", "limits"]
    for c in cases:
        assert c["fps"] == 60.0 and c["performers"] == 2 and c["frames_timed"] > 0
        assert c["deadline_ms"] == pytest.approx(1000 / 60)
        assert c["all_keys_lost"] and c["recovered_share"] > 0
    assert cases[1]["keys_per_frame"] == 255  # the most keys a stream carries
