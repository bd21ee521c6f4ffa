"""``mocap-node config``, ``send --config`` and ``sim --config``: TOML stream configs, written
from the presets, read back checked, with one-line errors naming the file and the line."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from codec.errors import ConfigError
from codec.stream import PRESETS, preset
from node import config_file
from node.cli import main
from node.sources import load_motion
from tests.node._procs import Nodes, free_udp_port

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FLIP = load_motion("builtin:flip", fps=30)


def _show(name: str, capsys: pytest.CaptureFixture[str]) -> str:
    assert main(["config", "show", name]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_round_trips_through_toml(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _show(name, capsys)
    doc = tomllib.loads(text)
    assert doc["strategy"] == preset(name, FLIP.skeleton).strategy
    f = tmp_path / f"{name}.toml"
    f.write_text(text)
    built = config_file.load(f).build(FLIP.skeleton)
    # the very config the preset gives: same wire form, same hash (so a receiver cannot tell)
    assert built.to_bytes() == preset(name, FLIP.skeleton).to_bytes()
    assert main(["config", "check", str(f), "--clip", "builtin:walk"]) == 0
    assert "ok" in capsys.readouterr().out


def test_a_file_may_start_from_a_preset(tmp_path: Path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('preset = "interactive"\nwindow = 10\noffsets = [2, 9]\n[quantizer]\nlo = -8.0\n')
    cfg = config_file.load(f).build(FLIP.skeleton)
    assert (cfg.window, cfg.offsets, cfg.quantizer.lo) == (10, (2, 9), -8.0)
    assert cfg.quantizer.hi == preset("interactive", FLIP.skeleton).quantizer.hi
    assert cfg.syndrome_bits == preset("interactive", FLIP.skeleton).syndrome_bits


def test_a_field_set_back_to_its_default_is_taken(tmp_path: Path) -> None:
    """Fields the wire form leaves out at their default (fec_parity, syndrome_code; and
    performer, which no preset sets) are the file's when it sets them, not the preset's."""
    f = tmp_path / "ldpc.toml"
    f.write_text('preset = "interactive"\nsyndrome_code = "ldpc"\nsyndrome_bits = 48\n')
    assert preset("interactive", FLIP.skeleton).syndrome_code == "rc"
    assert config_file.load(f).build(FLIP.skeleton).syndrome_code == "ldpc"
    for bad, want in (("fec_parity = false", "int, got bool"), ("fec_parity = 0.0", "int")):
        typed = tmp_path / "typed.toml"
        typed.write_text(f'preset = "interactive"\n{bad}\n')  # not taken as the default 0
        with pytest.raises(ConfigError, match=rf"typed\.toml:2: fec_parity: expected {want}"):
            config_file.load(typed).build(FLIP.skeleton)
    fec = tmp_path / "fec.toml"
    fec.write_text('preset = "interactive-fec"\nfec_parity = 0\n')  # not the preset's 127
    with pytest.raises(ConfigError, match=r"fec\.toml.*fec_parity must be in \[1, 400\]"):
        config_file.load(fec).build(FLIP.skeleton)


def test_a_preset_at_another_rate_keeps_its_times(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`config show PRESET --fps F` prints the preset as a stream at F gets it (a latency
    class keeps its window and offsets in time), and a file that starts from a preset at
    another rate gets the same."""
    assert main(["config", "show", "default", "--fps", "120"]) == 0
    text = capsys.readouterr().out
    doc = tomllib.loads(text)
    want = preset("default", FLIP.skeleton, fps=120.0)
    assert (doc["fps"], doc["window"], doc["offsets"]) == (120.0, want.window, list(want.offsets))
    # 60 and -80, -130, -181 at 30 fps, scaled (a frame comes off the window for the delay,
    # and -320 moves to -319 off a residue: tests/codec/test_presets.py)
    assert want.window == 238 and want.offsets == (-319, -520, -724)
    f = tmp_path / "d120.toml"
    f.write_text(text)
    assert config_file.load(f).build(FLIP.skeleton).to_bytes() == want.to_bytes()
    short = tmp_path / "short.toml"
    short.write_text('preset = "default"\nfps = 120.0\n')
    assert config_file.load(short).build(FLIP.skeleton).to_bytes() == want.to_bytes()
    # a bad rate still gets its one-line error with the file's line
    bad = tmp_path / "bad.toml"
    bad.write_text('preset = "default"\nfps = -5.0\n')
    with pytest.raises(ConfigError, match=r"bad\.toml:2: fps"):
        config_file.load(bad)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("window = 0\n", r"bad\.toml:1: window: must be in \[1, 600\], got 0"),
        ("fps = 30.0\nwindow = 12.5\n", r"bad\.toml:2: window: expected int, got float"),
        ("\n\nwindw = 12\n", r"bad\.toml:3: unknown field 'windw'; expected one of"),
        ("[quantizer]\nkind = 'fixed'\nbits = 99\n", r"bad\.toml:3: quantizer\.bits: must be in"),
        ("[quantizer]\nbitz = 9\n", r"bad\.toml:2: unknown field quantizer\.bitz"),
        ("quantizer = 3\n", r"bad\.toml:1: quantizer must be a table"),
        ("offsets = [3, 3]\n", r"bad\.toml:1: offsets must be distinct"),
        ('strategy = "ildpc"\nsyndrome_bits = 8\ncheck_bits = 8\n', r"bad\.toml:\d: .*check_bits"),
        ('preset = "fastest"\n', r"bad\.toml:1: preset must be one of"),
        ('strategy = "fec"\n', r"bad\.toml: fec_parity must be in"),
        ("window = \n", r"bad\.toml: not valid TOML: .*line 1"),
        ('\nperformer = "a\\u0000"\n', r"bad\.toml:2: performer"),
    ],
)
def test_bad_files_are_one_line_errors_with_file_and_line(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["config", "check", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mocap-node config: error: ")
    assert re.search(message, err), err


def test_files_that_are_not_config_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    big = tmp_path / "big.toml"
    big.write_text("# x\n" * (config_file.MAX_CONFIG_FILE_BYTES // 4 + 1))
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'name = "caf\xe9"\n')
    for path, message in (
        ("/dev/zero", "not a regular file"),
        (str(tmp_path / "missing.toml"), "cannot read config file"),
        (str(big), "larger than"),
        (str(latin), "latin.toml:1: config file is not UTF-8"),
    ):
        assert main(["config", "check", path]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err


def test_sim_takes_config_files_beside_presets(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "myfec.toml"
    f.write_text('preset = "interactive-fec"\nfec_parity = 150\n')
    g = tmp_path / "mycopy.toml"
    g.write_text('preset = "interactive-copy"\n')
    out = tmp_path / "r.json"
    argv = ["sim", "--clip", "builtin:flip", "--strategies", f"interactive,{f}", "--config", str(g)]
    argv += ["--loss", "0.3", "--burst-ms", "200", "--seeds", "1", "--workers", "1"]
    assert main([*argv, "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["results"]
    assert [r["strategy"] for r in rows] == ["interactive", "myfec", "mycopy"]
    fec = rows[1]
    assert fec["bytes_per_frame"] > preset("interactive-fec", FLIP.skeleton).bytes_per_frame
    for r in rows:
        assert r["burst_ms"] == 200 and r["burst"] is None
        assert 0 <= r["wrong_share"] <= 1 and r["genie_mpjpe_mm_mean"] >= 0
    g.write_text("fps = 60.0\n")
    assert main([*argv[:-6], "--seeds", "1"]) == 2
    assert "fps 60 differs from --fps 30" in capsys.readouterr().err


def test_send_config_through_a_ge_ms_relay_to_recv(tmp_path: Path) -> None:
    """A fec config from a file, over UDP through a relay losing packets in time (ge-ms):
    the receiver learns it from the carousel alone and rebuilds lost packets."""
    f = tmp_path / "fec.toml"
    f.write_text('preset = "interactive-fec"\nwindow = 10\n')
    a, b = free_udp_port(), free_udp_port()
    nodes = Nodes(tmp_path)
    try:
        rx = nodes.start(
            "recv", "--link", f"udp://127.0.0.1:{b}", "--frames", "200",
            "--positions", str(tmp_path / "r.npz"), "--stats-json", str(tmp_path / "s.json"),
            "--quiet", ready=True,
        )  # fmt: skip
        rx.wait_ready()
        relay = nodes.start(
            "relay", "--listen", f"udp://127.0.0.1:{a}", "--forward", f"udp://127.0.0.1:{b}",
            "--loss", "ge-ms:0.2,60", "--seed", "3", "--duration", "60", ready=True,
        )  # fmt: skip
        relay.wait_ready()
        tx = nodes.start(
            "send", "builtin:flip", "--link", f"udp://127.0.0.1:{a}", "--config", str(f),
            "--duration", "10", "--quiet",
        )  # fmt: skip
        rx.finish()
        tx.interrupt()
        assert "dropped" in relay.interrupt()
    finally:
        nodes.close()
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["frames"] == 200
    assert st["keys_received_share"] < 0.95 and st["keys_recovered_share"] > 0
    d = np.load(tmp_path / "r.npz")
    assert np.array_equal(d["frame_index"], np.arange(200))
