"""Readers and writer against the shared CMU clips, an independent BVH reader, and bad input."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from codec.errors import MotionFormatError
from codec.formats import read_amc, read_asf, read_bvh, write_bvh
from codec.skeleton import positions
from node.motion_tools import write_positions_npz
from node.sources import find_asf, load_motion
from tests.conftest import CLIP_FRAMES, DATA, needs_data
from tests.motion_files import TINY_ASF

bvh_pkg = pytest.importorskip("bvh", reason="the independent reader 'bvh' (test extra) is missing")
if TYPE_CHECKING:
    from bvh import Bvh  # the type only; importorskip above is the import


@needs_data
@pytest.mark.parametrize("clip", sorted(CLIP_FRAMES))
def test_every_shared_clip_loads_with_its_frame_count(clip: str) -> None:
    m = load_motion(str(DATA / clip))
    assert m.n_frames == CLIP_FRAMES[clip]
    assert np.isfinite(positions(m)).all()
    # a human: between 1.2 and 2.0 m tall at rest, whatever the file's units were
    assert 1.2 < m.skeleton.height() < 2.0


@needs_data
def test_asf_is_found_by_subject_number(tmp_path: Path) -> None:
    assert find_asf(DATA / "07_05-walk.amc").name == "07-walk.asf"
    (tmp_path / "85.asf").write_text("x")
    (tmp_path / "8.asf").write_text("x")
    (tmp_path / "85_14.amc").write_text("x")
    assert find_asf(tmp_path / "85_14.amc").name == "85.asf"


@needs_data
def test_cmu_asf_units_convert_to_metres() -> None:
    asf = read_asf(DATA / "07-walk.asf")
    # lfemur: length 6.92462 ASF units -> metres with (1/0.45) * 2.54 / 100
    j = asf.joint_of_bone["ltibia"]
    np.testing.assert_allclose(
        np.linalg.norm(asf.skeleton.offsets[j]), 6.92462 / 0.45 * 0.0254, rtol=1e-5
    )


def _axis_matrix(axis: str, a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    rows = {
        "X": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "Y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "Z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return np.moveaxis(np.array(rows), [0, 1], [-2, -1])


def _independent_fk(doc: Bvh) -> dict[str, np.ndarray]:
    """Joint positions from the independent reader's parse, with our own small FK loop."""
    names = doc.get_joints_names()
    out: dict[str, np.ndarray] = {}
    rot: dict[str, np.ndarray] = {}
    frames = np.array(doc.frames, dtype=np.float64)
    for name in names:
        ch = doc.joint_channels(name)
        idx = doc.get_joint_channels_index(name)
        vals = frames[:, idx : idx + len(ch)]
        off = np.array(doc.joint_offset(name))
        t = np.broadcast_to(off, (len(frames), 3)).copy()
        r = np.broadcast_to(np.eye(3), (len(frames), 3, 3)).copy()
        for k, c in enumerate(ch):
            if c.endswith("position"):
                t[:, "XYZ".index(c[0])] = vals[:, k]
            else:
                r = r @ _axis_matrix(c[0], np.radians(vals[:, k]))
        parent = doc.joint_parent(name)
        if parent is None:
            out[name], rot[name] = t, r
        else:
            pn = parent.name
            out[name] = out[pn] + np.einsum("fij,fj->fi", rot[pn], t)
            rot[name] = rot[pn] @ r
    return out


@needs_data
@pytest.mark.parametrize("clip", ["85_14-neo.bvh", "03_03.bvh", "07_05-walk.amc"])
def test_written_bvh_reads_back_in_an_independent_reader(clip: str, tmp_path: Path) -> None:
    src = DATA / clip
    m = load_motion(str(src), fps=30)
    out = tmp_path / "out.bvh"
    write_bvh(m, out)
    doc = bvh_pkg.Bvh(out.read_text())
    assert doc.nframes == m.n_frames
    assert abs(doc.frame_time - 1 / 30) < 1e-6
    ours = [n for n, e in zip(m.skeleton.names, m.skeleton.end_site) if not e]
    assert doc.get_joints_names() == ours
    for j, name in enumerate(m.skeleton.names):
        if m.skeleton.end_site[j]:
            continue
        p = doc.joint_parent(name)
        par = m.skeleton.parents[j]
        assert (p.name if p is not None else None) == (m.skeleton.names[par] if par >= 0 else None)
        np.testing.assert_allclose(doc.joint_offset(name), m.skeleton.offsets[j], atol=1e-6)
    # channel values: the motion's own Euler angles and translations (metres), column by column
    got = np.array(doc.frames, dtype=np.float64)
    eu = m.euler_angles()
    col = 0
    for name in ours:
        j = m.skeleton.names.index(name)
        order = m.skeleton.rotation_order(j)
        for c in doc.joint_channels(name):
            if c.endswith("position"):
                want = m.translations[:, j, "XYZ".index(c[0])]
            else:
                want = eu[:, j, order.index(c[0])] if order else np.zeros(m.n_frames)
            np.testing.assert_allclose(got[:, col], want, atol=1e-4)
            col += 1
    if src.suffix == ".bvh":
        # a BVH source keeps its exact angle values through read -> resample -> write
        orig = read_bvh(src)
        step = round(orig.fps / 30)
        assert orig.euler is not None
        np.testing.assert_allclose(eu, orig.euler[::step], atol=1e-9)


@needs_data
@pytest.mark.parametrize("clip", ["85_14-neo.bvh", "131_04-dance.amc", "003_01.bvh"])
def test_bvh_and_npz_describe_the_same_positions(clip: str, tmp_path: Path) -> None:
    m = load_motion(str(DATA / clip), fps=30)
    write_bvh(m, tmp_path / "o.bvh")
    write_positions_npz(tmp_path / "o.npz", m)
    npz = np.load(tmp_path / "o.npz")
    names = list(npz["names"])
    assert npz["positions"].shape == (m.n_frames, m.skeleton.n_joints, 3)
    assert list(npz["frame_index"]) == list(range(m.n_frames))
    assert float(npz["fps"]) == 30
    fk = _independent_fk(bvh_pkg.Bvh((tmp_path / "o.bvh").read_text()))
    for name, pos in fk.items():
        np.testing.assert_allclose(pos, npz["positions"][:, names.index(name)], atol=1e-4)


GOOD_BVH = """HIERARCHY
ROOT hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT knee
\t{
\t\tOFFSET 0 -40 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 10 0 0
0 91 0 5 0 0 20 0 0
"""


def _write(tmp_path: Path, text: str, name: str = "m.bvh") -> Path:
    p = tmp_path / name
    p.write_bytes(text.encode())
    return p


def test_bvh_tolerates_crlf_tabs_trailing_space_and_any_channel_order(tmp_path: Path) -> None:
    text = GOOD_BVH.replace("\n", "  \r\n")
    m = read_bvh(_write(tmp_path, text))
    assert m.n_frames == 2 and m.fps == 30.0
    assert m.skeleton.names == ("hips", "knee", "knee_End")
    assert m.skeleton.rotation_order(1) == "XYZ"
    # cm -> m; the knee bends 10 degrees about X
    a = np.radians(10)
    np.testing.assert_allclose(
        positions(m)[0, 2], [0, 0.5 - 0.4 * np.cos(a), -0.4 * np.sin(a)], atol=1e-12
    )


BAD_BVH_CASES = {
    "truncated hierarchy": (GOOD_BVH[: GOOD_BVH.index("End Site")], 9, "unexpected end"),
    "wrong value count": (
        GOOD_BVH.replace("0 91 0 5 0 0 20 0 0", "0 91 0 5 0 0 20 0"),
        20,
        "expected 9 values on a frame line, got 8",
    ),
    "non-numeric": (GOOD_BVH.replace("0 91 0 5", "0 9x1 0 5"), 20, "'9x1'"),
    "zero frames": (GOOD_BVH.replace("Frames: 2", "Frames: 0"), 17, "at least one frame"),
    "missing frames": (GOOD_BVH.replace("0 91 0 5 0 0 20 0 0\n", ""), 19, "expected 2 frame lines"),
    "bad keyword": (GOOD_BVH.replace("JOINT knee", "JOYNT knee"), 6, "expected 'JOINT'"),
    "no motion": (GOOD_BVH[: GOOD_BVH.index("MOTION")], None, "no MOTION section"),
}


@pytest.mark.parametrize("case", sorted(BAD_BVH_CASES))
def test_bad_bvh_names_file_line_and_expectation(case: str, tmp_path: Path) -> None:
    text, line, needle = BAD_BVH_CASES[case]
    p = _write(tmp_path, text)
    with pytest.raises(MotionFormatError) as e:
        read_bvh(p)
    msg = str(e.value)
    assert msg.startswith(str(p)), msg
    assert needle in msg, msg
    if line is not None:
        assert e.value.line == line, msg


def test_empty_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(MotionFormatError, match="file is empty"):
        read_bvh(_write(tmp_path, "  \n"))
    with pytest.raises(MotionFormatError, match="file not found"):
        read_bvh(tmp_path / "nope.bvh")


def test_amc_errors_name_the_line(tmp_path: Path) -> None:
    asf = read_asf(_write(tmp_path, TINY_ASF, "01.asf"))
    good = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nlfemur 10 0 0\n"
    m = read_amc(_write(tmp_path, good, "01_01.amc"), asf)
    assert m.n_frames == 1
    cases = {
        "unknown bone": (good.replace("lfemur 10", "lfoot 10"), 5, "unknown bone 'lfoot'"),
        "value count": (good.replace("lfemur 10 0 0", "lfemur 10 0"), 5, "expected 3 values"),
        "non-numeric": (good.replace("lfemur 10", "lfemur ten"), 5, "'ten'"),
        "zero frames": (":FULLY-SPECIFIED\n:DEGREES\n", None, "no frames"),
    }
    for text, line, needle in cases.values():
        p = _write(tmp_path, text, "01_02.amc")
        with pytest.raises(MotionFormatError) as e:
            read_amc(p, asf)
        assert needle in str(e.value) and str(p) in str(e.value)
        assert e.value.line == line


def test_truncated_asf_and_missing_skeleton(tmp_path: Path) -> None:
    p = _write(tmp_path, TINY_ASF[: TINY_ASF.index("  end")], "02.asf")
    with pytest.raises(MotionFormatError, match="not closed"):
        read_asf(p)
    amc = _write(tmp_path, "1\nroot 0 0 0 0 0 0\n", "99_01.amc")
    with pytest.raises(MotionFormatError, match="no skeleton found"):
        load_motion(str(amc))


def _chain_bvh(depth: int) -> str:
    head = [
        "HIERARCHY",
        "ROOT hips",
        "{",
        "OFFSET 0 0 0",
        "CHANNELS 3 Zrotation Xrotation Yrotation",
    ]
    for d in range(depth - 1):
        head += [f"JOINT j{d}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    head += ["End Site", "{", "OFFSET 0 1 0", "}", *["}"] * depth]
    values = " ".join(["1"] * (3 * depth))
    return "\n".join([*head, "MOTION", "Frames: 1", "Frame Time: 0.01", values]) + "\n"


def test_a_bvh_nested_far_beyond_the_recursion_limit_reads_and_writes(tmp_path: Path) -> None:
    """Reader and writer walk the tree with explicit stacks: 5,000 levels, no RecursionError."""
    m = read_bvh(_write(tmp_path, _chain_bvh(5000)))
    assert m.skeleton.n_joints == 5001 and m.skeleton.parents[-1] == 4999
    write_bvh(m, tmp_path / "o.bvh")
    back = read_bvh(tmp_path / "o.bvh")
    assert back.skeleton.names == m.skeleton.names
    assert back.skeleton.parents == m.skeleton.parents
    np.testing.assert_allclose(back.euler_angles(), m.euler_angles(), atol=1e-6)


def test_the_writer_refuses_a_frame_rate_the_reader_would_refuse(tmp_path: Path) -> None:
    m = read_bvh(_write(tmp_path, GOOD_BVH))
    for fps in (1e-300, 1e6):
        slow = type(m)(m.skeleton, fps, m.rotations, m.translations, m.euler, m.source)
        with pytest.raises(ValueError, match="BVH frame time must be between"):
            write_bvh(slow, tmp_path / "slow.bvh")
    assert not (tmp_path / "slow.bvh").exists()


@pytest.mark.parametrize(
    "frame_time, fps", [("0.0333333", 30.0), ("100", 0.01), ("3600", 1 / 3600), ("1e-5", 1e5)]
)
def test_frame_times_at_the_ends_of_the_range_keep_their_rate(
    frame_time: str, fps: float, tmp_path: Path
) -> None:
    """The snap to whole rates ("0.033333" is 30 fps) never rounds a slow rate to 0."""
    m = read_bvh(_write(tmp_path, GOOD_BVH.replace("0.0333333", frame_time)))
    assert m.fps == pytest.approx(fps, rel=1e-6)


def test_an_asf_bone_defined_twice_names_its_line(tmp_path: Path) -> None:
    bones = TINY_ASF[TINY_ASF.index("  begin") : TINY_ASF.index(":hierarchy")]
    text = TINY_ASF.replace(":hierarchy", bones + ":hierarchy", 1)
    p = _write(tmp_path, text, "03.asf")
    with pytest.raises(MotionFormatError, match="bone 'lfemur' is defined twice") as e:
        read_asf(p)
    assert e.value.line == 19
