"""The benchmark commands run and print the documented JSON (their numbers are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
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
        assert c["exact_share"] == pytest.approx(1.0 - c["fer"])
        assert sum(c["status"].values()) == 200  # every block decoded for the success rate
        # the worst case decoded one frame of blocks
        assert sum(c["worst_status"].values()) == 31
        # the side-by-side speed-up is the ratio of the two per-block medians reported
        if c["ldpc_pkg_us_per_block_p50"] is not None:
            assert c["speedup_vs_ldpc_pkg"] == pytest.approx(
                c["ldpc_pkg_us_per_block_p50"] / c["us_per_block_p50"]
            )
            assert 0.0 <= c["ldpc_pkg_exact_share"] <= 1.0
        # the cost model: per edge and iteration, ours and the floor loop's, both measured
        assert c["bp_ns_per_edge_iter"] > 0 and c["floor_ns_per_edge_iter"] > 0
        assert c["edges"] == 3 * c["k"]  # column weight 3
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
        assert c["live_sessions"] == 2  # both decoded to the end
        assert c["deadline_ms"] == pytest.approx(1000 / 60)
        assert c["all_keys_lost"] and c["recovered_share"] > 0
    assert cases[1]["keys_per_frame"] == 255  # the most keys a stream carries


def test_bench_decode_json_has_every_field_and_a_stage_breakdown(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["bench", "decode", "--json", "--preset", "default", "--keys", "60"]) == 0
    out = json.loads(capsys.readouterr().out)
    (case,) = out["cases"]
    for key in (
        "preset",
        "keys_per_frame",
        "fps",
        "performers",
        "frame_ms_p50",
        "frame_ms_p99",
        "frame_ms_max",
        "frame_cpu_ms_p99",
        "deadline_ms",
    ):
        assert key in case
    assert 60 <= case["keys_per_frame"] <= 80 and "grown to" in out["clip"]
    from codec.stream.decoder import STAGES

    assert set(case["stages"]) == {"packet", *STAGES, "session"}
    for v in case["stages"].values():
        assert 0.0 <= v["ms_p50"] <= v["ms_p99"]
    # the stages that always run on a frame that lost its keys took time
    for s in ("interpolate", "decode", "ik", "status"):
        assert case["stages"][s]["ms_p50"] > 0, s


def test_grown_rig_streams_its_copies_like_the_originals() -> None:
    from codec.skeleton import positions
    from codec.stream import preset
    from node.bench_decode import grow_rig
    from node.sources import load_motion

    m = load_motion("builtin:walk", fps=30).slice(0, 20)
    wide = grow_rig(m, 200)
    n = preset("default", wide.skeleton).n_keys
    assert 200 <= n <= 255 and wide.n_frames == m.n_frames
    p, pw = positions(m), positions(wide)
    j = m.skeleton.n_joints
    assert np.array_equal(pw[:, :j], p)
    # a copied joint keeps its distance to the original's position: it moves with it
    names = wide.skeleton.names
    copies = [i for i, n in enumerate(names) if n.endswith("_copy1")]
    assert copies
    c = copies[-1]  # the deepest joint of the first copy
    orig = names.index(names[c].removesuffix("_copy1"))
    d = np.linalg.norm(pw[:, c] - p[:, orig], axis=1)
    np.testing.assert_allclose(d, d[0], atol=1e-9)


def test_receiver_cpu_counts_the_receive_session_only() -> None:
    from codec.stream import preset
    from node.bench_decode import bench_motion, receiver_cpu

    m, _ = bench_motion(None, 30.0, 20.0)  # longer than default's 10 s of delay
    cfg = preset("default", m.skeleton)
    r = receiver_cpu(m, cfg, "ge:0.3,5")
    assert r["cpu_s"] > 0 and r["stream_s"] > 0 and r["keys_per_frame"] == cfg.n_keys
    assert r["cpu_s_per_stream_s"] == pytest.approx(r["cpu_s"] / r["stream_s"])


def test_bench_decode_cpu_needs_the_clips(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "decode", "--cpu", "--data", "/nonexistent/clips"]) == 2
    assert "--cpu needs the shared CMU clips" in capsys.readouterr().err
