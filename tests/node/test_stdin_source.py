"""``mocap-node send -``: JSON lines on standard input, the header checked line by line, bad
frame lines skipped with their line number, and a clip's positions through a real link."""

from __future__ import annotations

import io
import json
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from codec.errors import ConfigError
from codec.skeleton import positions
from node.jsonl_source import MAX_LINE_BYTES, JsonlSource, parse_header
from node.sources import load_motion
from tests.node._procs import CLI, Nodes, free_udp_port

JOINTS = ["hips", "spine", "head", "lhand", "rhand"]
HEADER: dict[str, object] = {"joints": JOINTS, "parents": [-1, 0, 1, 1, 1]}
REST = [[0, 1, 0], [0, 1.2, 0], [0, 1.5, 0], [0.3, 1.3, 0], [-0.3, 1.3, 0]]


def _line(d: object) -> bytes:
    return json.dumps(d).encode() + b"\n"


@pytest.mark.parametrize(
    ("header", "what"),
    [
        ("nope", "not JSON"),
        ({"joints": ["a"]}, "expected a header"),
        ({**HEADER, "fps": 30, "extra": 1}, "unknown header field"),
        ({**HEADER, "fps": 0}, "fps must be"),
        ({**HEADER, "fps": True}, "fps must be"),
        ({**HEADER, "fps": 30, "units": "ft"}, "units"),
        ({"joints": ["a", "a"], "parents": [-1, 0], "fps": 30}, "unique"),
        ({"joints": ["a", "b"], "parents": [-1, 1], "fps": 30}, r"parents\[1\]"),
        ({"joints": ["a", "b"], "parents": [0, 0], "fps": 30}, r"parents\[0\]"),
        ({"joints": ["a", "b"], "parents": [-1], "fps": 30}, "one entry per joint"),
        ({"joints": ["a\n"], "parents": [-1], "fps": 30}, "printable"),
        ({"joints": [f"j{i}" for i in range(300)], "parents": [-1] * 300, "fps": 30}, "1 to 255"),
    ],
)
def test_bad_headers_are_one_line_errors(header: object, what: str) -> None:
    text = header.encode() if isinstance(header, str) else json.dumps(header).encode()
    with pytest.raises(ConfigError, match=what) as e:
        parse_header(text, "stdin:3")
    assert str(e.value).startswith("stdin:3: ") and "\n" not in str(e.value)


def _read_all(data: bytes) -> tuple[JsonlSource, list[np.ndarray]]:
    src = JsonlSource(io.BytesIO(data))
    got = []
    deadline = time.monotonic() + 10
    while not src.ended and time.monotonic() < deadline:
        src.poll(time.monotonic() + 0.01)
        f, new = src.frame_at(time.monotonic())
        if new and f is not None:
            got.append(f.positions)
    return src, got


def test_bad_frame_lines_are_skipped_with_their_line_number() -> None:
    rest = np.array(REST, dtype=float)
    lines = [
        _line({**HEADER, "fps": 30, "units": "cm"}),
        _line({"positions": (rest * 100).tolist()}),
        b"\n",  # blank: ignored
        b"{not json\n",
        _line({"positions": REST[:4]}),
        _line({"positions": [[0, 1, "x"]] * 5}),
        _line({"positions": [[0, 1, float("nan")]] * 5}),
        _line({"positions": [[1e9, 0, 0]] * 5}),
        _line({"pos": REST}),
        b'{"positions": [' + b" " * MAX_LINE_BYTES + b"]}\n",  # overlong: skipped whole
        _line({"positions": (rest * 100 + 1).tolist()}),
    ]
    src, got = _read_all(b"".join(lines))
    assert src.skeleton is not None and src.skeleton.names == tuple(JOINTS)
    assert len(got) == 2 and src.bad_lines == 7
    np.testing.assert_allclose(got[0], rest)  # centimetres read as metres
    np.testing.assert_allclose(got[1], rest + 0.01)
    reports = []
    while not src.reports.empty():
        reports.append(src.reports.get())
    assert [r.split(":")[1] for r in reports] == ["4", "5", "6", "7", "8", "9", "10"]
    assert "expected 5 positions" in reports[1] and "finite" in reports[3]
    # the skeleton: offsets from the first frame, the leaves End Sites
    sk = src.skeleton
    np.testing.assert_allclose(sk.offsets[3], [0.3, 0.1, 0.0])
    assert sk.channels[3] == () and len(sk.channels[1]) == 3 and len(sk.channels[0]) == 6


def test_a_bad_header_is_fatal() -> None:
    src = JsonlSource(io.BytesIO(b'{"joints": []}\n' + _line({"positions": REST})))
    with pytest.raises(ConfigError, match="stdin:1"):
        for _ in range(200):
            src.poll(time.monotonic() + 0.01)
    src = JsonlSource(io.BytesIO(_line({**HEADER, "fps": 30}) + b"garbage\n"))
    with pytest.raises(ConfigError, match="no valid frame"):
        for _ in range(200):
            src.poll(time.monotonic() + 0.01)


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[Nodes]:
    started = Nodes(tmp_path)
    yield started
    started.close()


def test_stdin_clip_through_a_link(nodes: Nodes, data_dir: Path, tmp_path: Path) -> None:
    """A CMU clip's joint positions as JSON lines (one bad line among them) piped into
    ``send -`` -> UDP -> ``recv --positions``: every frame once, within 1 mm (mean; 1.5 mm at
    most: 16-bit positions)."""
    m = load_motion(str(data_dir / "03_03.bvh"), fps=30).slice(0, 60)
    pos = positions(m)
    sk = m.skeleton
    feed = tmp_path / "take.jsonl"
    with feed.open("wb") as f:
        f.write(_line({"joints": list(sk.names), "parents": list(sk.parents), "fps": 30}))
        for k, p in enumerate(pos):
            f.write(_line({"positions": p.tolist()}))
            if k == 10:
                f.write(b'{"positions": 7}\n')
    link = f"udp://127.0.0.1:{free_udp_port()}"
    rx = nodes.start(
        "recv", "--link", link, "--positions", str(tmp_path / "r.npz"), ready=True, tty=True
    )
    rx.wait_ready()
    with feed.open("rb") as stdin:
        tx = subprocess.run(
            [*CLI, "send", "-", "--link", link, "--preset", "interactive", "--quiet"],
            stdin=stdin,
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert tx.returncode == 0, tx.stderr
    assert "stdin:13: " in tx.stderr and "line skipped" in tx.stderr  # header is line 1
    assert "sent 60 frames" in tx.stderr and "60 from the source, 0 held" in tx.stderr
    rx.wait_status(frames=60)
    rx.interrupt()
    d = np.load(tmp_path / "r.npz")
    assert d["frame_index"][:60].tolist() == list(range(60))
    err = np.linalg.norm(d["positions"][:60] - pos, axis=-1) * 1000
    print(f"stdin -> positions: mean {err.mean():.3f} mm, max {err.max():.3f} mm")
    assert err.mean() < 1.0 and err.max() < 1.5


def test_stdin_header_error_exits_with_one_line(tmp_path: Path) -> None:
    link = f"udp://127.0.0.1:{free_udp_port()}"
    tx = subprocess.run(
        [*CLI, "send", "-", "--link", link, "--quiet"],
        input='{"joints": ["a"], "parents": [0], "fps": 30}\n',
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert tx.returncode == 2
    last = tx.stderr.strip().splitlines()[-1]
    assert last.startswith("mocap-node send: error: stdin:1: parents[0]") and "-1" in last


def test_a_silent_producer_is_held_then_the_session_ends_cleanly() -> None:
    """The producer writes one frame and stays silent with its pipe open: the frame is held
    until --source-timeout, then the sender ends with exit 0 (its reader thread still
    blocked on standard input, which once aborted the interpreter at exit)."""
    link = f"udp://127.0.0.1:{free_udp_port()}"
    tx = subprocess.Popen(
        [*CLI, "send", "-", "--link", link, "--preset", "interactive", "--quiet"]
        + ["--source-timeout", "1"],
        stdin=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert tx.stdin is not None
    try:
        tx.stdin.write(json.dumps({**HEADER, "fps": 30}) + "\n")
        tx.stdin.write(json.dumps({"positions": REST}) + "\n")
        tx.stdin.flush()
        tx.wait(timeout=120)  # stdin stays open (and silent) until the sender has ended
        assert tx.stderr is not None
        err = tx.stderr.read()
    finally:
        if tx.poll() is None:
            tx.kill()
        tx.stdin.close()
    assert tx.returncode == 0, err
    assert "1 from the source" in err and "ended by source silent for 1 s" in err
    assert "Fatal" not in err


def test_random_bytes_never_raise_beyond_a_skipped_line() -> None:
    """Whatever a frame line holds, parse_frame answers with positions or a ValueError."""
    from node.jsonl_source import parse_frame

    rng = np.random.default_rng(5)
    good = json.dumps({"positions": REST}).encode()
    for n in range(len(good)):
        _try(parse_frame, good[:n])
    for _ in range(500):
        b = bytearray(good)
        for i in rng.integers(0, len(b), 3):
            b[i] = int(rng.integers(0, 256))
        _try(parse_frame, bytes(b))


def _try(parse: object, line: bytes) -> None:
    try:
        out = parse(line, 5, 1.0)  # type: ignore[operator]
    except ValueError:
        return
    assert out.shape == (5, 3) and np.isfinite(out).all()
