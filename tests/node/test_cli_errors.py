"""Every command, given bad input, exits non-zero with one clear line and no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

CASES = [
    # (arguments, what the line must say)
    (["info", "missing.bvh"], "missing.bvh: file not found"),
    (["convert", "notes.txt", "-o", "o.bvh"], "unknown motion format"),
    (["convert", "builtin:walk", "-o", "o.gif"], "must end in .bvh or .npz"),
    (["info", "notes.txt"], "unknown motion format"),
    (["info", "builtin:dance"], "unknown built-in motion 'dance'"),
    (["convert", "builtin:walk", "--fps", "-3", "-o", "o.bvh"], "--fps must be positive"),
    (["send", "missing.bvh", "--link", "udp://127.0.0.1:9"], "file not found"),
    (["send", "builtin:walk", "--link", "nowhere"], "bad link URL 'nowhere'"),
    (
        ["send", "builtin:walk", "--link", "udp://127.0.0.1:9", "--preset", "fastest"],
        "invalid choice: 'fastest'",
    ),
    (["send", "builtin:walk", "--link", "udp://127.0.0.1:9", "--fps", "-1"], "positive"),
    (["recv", "--link", "ftp://x"], "unknown scheme 'ftp'"),
    (
        ["send", "builtin:walk", "--link", "udp://127.0.0.1:9?mtu=1400&reorder_ms=5"],
        "unknown option 'reorder_ms'; accepted: mtu, ttl",
    ),
    (["recv", "--link", "serial:///dev/null?parity=E"], "unknown option 'parity'"),
    (["recv", "--link", "udp://127.0.0.1:9", "--frames", "0"], "must be positive"),
    (
        [
            "relay",
            "--listen",
            "udp://127.0.0.1:9",
            "--forward",
            "udp://127.0.0.1:9",
            "--loss",
            "ge:1.7,3",
        ],
        "loss must be in [0, 1), got 1.7",
    ),
    (
        [
            "relay",
            "--listen",
            "udp://127.0.0.1:9",
            "--forward",
            "udp://127.0.0.1:9",
            "--loss",
            "gauss",
        ],
        "bad loss spec",
    ),
    (
        [
            "relay",
            "--listen",
            "udp://127.0.0.1:9",
            "--forward",
            "udp://127.0.0.1:9",
            "--duplicate",
            "3",
        ],
        "must be in [0, 1]",
    ),
    (["sim", "--clip", "builtin:walk", "--loss", "1.7"], "--loss must be in [0, 1), got 1.7"),
    (["sim", "--clip", "builtin:walk", "--strategies", "nope"], "unknown strategy 'nope'"),
    (["sim", "--clip", "missing.amc"], "missing.amc: file not found"),
    (["demo", "--clip", "missing.bvh"], "missing.bvh: file not found"),
    (["bench", "ldpc", "--blocks", "3"], "--blocks must be at least 100"),
    (["bench", "everything"], "invalid choice: 'everything'"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
]


@pytest.mark.parametrize("args, needle", CASES, ids=[" ".join(c[0][:2]) for c in CASES])
def test_bad_input_is_one_clear_line(args: list[str], needle: str, tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("not a motion\n")
    r = subprocess.run(
        [sys.executable, "-m", "node.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert needle in lines[0], lines[0]
    assert "Traceback" not in r.stderr


def test_wrong_format_file(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.bvh"
    bad.write_bytes(bytes(range(256)) * 4)
    r = subprocess.run(
        [sys.executable, "-m", "node.cli", "send", str(bad), "--link", "udp://127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and str(bad) in r.stderr


def _relay_with_loss(spec: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    """``relay --loss SPEC`` with its address space capped, so reading without bound fails
    fast (MemoryError) instead of eating the machine; a hang shows as TimeoutExpired."""

    def cap_memory() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

    return subprocess.run(
        [
            sys.executable,
            "-m",
            "node.cli",
            "relay",
            "--listen",
            "udp://127.0.0.1:9",
            "--forward",
            "udp://127.0.0.1:9",
            "--loss",
            spec,
        ],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=tmp_path,
        preexec_fn=cap_memory,
    )


@pytest.mark.parametrize("kind", ["/dev/zero", "fifo", "oversized"])
def test_a_loss_trace_that_is_not_a_bounded_regular_file_is_one_clear_line(
    kind: str, tmp_path: Path
) -> None:
    """``trace:/dev/zero`` read without bound (a hang, then MemoryError); a FIFO blocked in
    open(); a trace above MAX_TRACE_BYTES was read whole. Each is now refused at once."""
    from sim.channel import MAX_TRACE_BYTES

    if kind == "/dev/zero":
        path, needle = "/dev/zero", "not a regular file"
    elif kind == "fifo":
        path, needle = str(tmp_path / "pipe"), "not a regular file"
        os.mkfifo(path)
    else:
        path, needle = str(tmp_path / "big.txt"), f"larger than {MAX_TRACE_BYTES:,} bytes"
        with open(path, "wb") as f:
            f.truncate(MAX_TRACE_BYTES + 1)  # sparse: costs no disk
    r = _relay_with_loss(f"trace:{path}", tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and path in lines[0] and needle in lines[0], r.stderr
