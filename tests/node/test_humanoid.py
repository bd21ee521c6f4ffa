"""Unity <-> ours coordinates both ways, checked against scipy and the mirror they stand for;
the humanoid name table on the skeletons this project meets; --vmc-map files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from codec.errors import ConfigError
from codec.formats import read_asf, read_bvh
from codec.skeleton import rest_positions
from node.humanoid import (
    HUMANOID_BONES,
    HUMANOID_PARENTS,
    convert_position,
    convert_quat,
    humanoid_map,
    load_map,
    matrix_to_quat_xyzw,
    present_parent,
    quat_xyzw_to_matrix,
)
from sim.synth import builtin_skeleton

M = np.diag([-1.0, 1.0, 1.0])
RNG = np.random.default_rng(7)


def test_conversion_is_its_own_inverse() -> None:
    p = RNG.normal(size=(50, 3))
    q = Rotation.random(50, random_state=1).as_quat()
    assert np.array_equal(convert_position(convert_position(p)), p)
    assert np.array_equal(convert_quat(convert_quat(q)), q)


def test_unity_to_ours_is_the_x_mirror() -> None:
    """A Unity rotation applied to a Unity vector, brought over, equals the converted
    rotation applied to the converted vector: the conversion is a change of frame."""
    q_unity = Rotation.random(200, random_state=2).as_quat()  # x y z w
    v_unity = RNG.normal(size=(200, 3))
    r_ours = quat_xyzw_to_matrix(convert_quat(q_unity))
    rotated_unity = Rotation.from_quat(q_unity).apply(v_unity)
    got = np.einsum("nij,nj->ni", r_ours, convert_position(v_unity))
    np.testing.assert_allclose(got, convert_position(rotated_unity), atol=1e-12)
    np.testing.assert_allclose(r_ours, M @ Rotation.from_quat(q_unity).as_matrix() @ M, atol=1e-12)
    assert np.allclose(np.linalg.det(r_ours), 1.0)  # still rotations, not reflections


def test_ours_to_unity() -> None:
    """The way back: our rotation matrices as Unity quaternions (what recv --vmc sends)."""
    r_ours = Rotation.random(200, random_state=3).as_matrix()
    q_unity = convert_quat(matrix_to_quat_xyzw(r_ours))
    np.testing.assert_allclose(Rotation.from_quat(q_unity).as_matrix(), M @ r_ours @ M, atol=1e-12)
    assert (matrix_to_quat_xyzw(r_ours)[:, 3] >= 0).all()


def test_left_is_left(data_dir: Path) -> None:
    """An avatar's left hand (Unity -X, facing +Z) lands where CMU keeps its left hand (+X)."""
    rest = rest_positions(read_bvh(data_dir / "03_03.bvh").skeleton)
    names = read_bvh(data_dir / "03_03.bvh").skeleton.names
    assert rest[names.index("lHand"), 0] > 0.3 > -0.3 > rest[names.index("rHand"), 0]
    unity_left_hand = np.array([-0.7, 1.4, 0.0])
    assert convert_position(unity_left_hand)[0] > 0


def test_humanoid_tree() -> None:
    assert len(HUMANOID_BONES) == 55
    for i, b in enumerate(HUMANOID_BONES):
        p = HUMANOID_PARENTS[b]
        assert p is None if i == 0 else HUMANOID_BONES.index(p) < i
    assert present_parent("UpperChest", {"Hips", "Spine"}) == "Spine"
    assert present_parent("LeftHand", {"Hips", "UpperChest"}) == "UpperChest"
    assert present_parent("Hips", set()) is None


def _bones(names: tuple[str, ...]) -> dict[str, str]:
    return {names[j]: b for j, b in humanoid_map(names).items()}


def test_table_on_cmu_skeletons(data_dir: Path) -> None:
    bvh = _bones(read_bvh(data_dir / "03_03.bvh").skeleton.names)
    assert (
        bvh["hip"] == "Hips"
        and bvh["lShldr"] == "LeftUpperArm"
        and bvh["rShin"] == ("RightLowerLeg")
    )
    assert bvh["lThumb1"] == "LeftThumbProximal" and "lButtock" not in bvh
    neo = _bones(read_bvh(data_dir / "85_14-neo.bvh").skeleton.names)
    assert neo["Neo_Hips"] == "Hips" and neo["Neo_Spine2"] == "UpperChest"
    assert neo["Neo_LeftToeBase"] == "LeftToes" and neo["Neo_RightForeArm"] == "RightLowerArm"
    amc = _bones(read_asf(data_dir / "07-walk.asf").skeleton.names)
    assert amc["root"] == "Hips" and amc["lhumerus"] == "LeftUpperArm"
    assert amc["lwrist"] == "LeftHand" and "lhand" not in amc  # the palm: LeftHand is taken


def test_table_on_the_builtin_skeleton() -> None:
    b = _bones(builtin_skeleton().names)
    assert b["hips"] == "Hips" and b["lhip"] == "LeftUpperLeg" and b["chest"] == "Chest"
    # its elbow joint starts the upper arm; its wrist joint the forearm
    assert (b["lelbow"], b["lwrist"], b["lhand"]) == ("LeftUpperArm", "LeftLowerArm", "LeftHand")


def test_overrides_and_map_files(tmp_path: Path) -> None:
    names = ("pelvis", "torso", "skull")
    with pytest.raises(ConfigError, match="Hips"):
        humanoid_map(names)
    f = tmp_path / "map.json"
    f.write_text(json.dumps({"pelvis": "Hips", "torso": "Spine", "skull": None}))
    assert humanoid_map(names, load_map(f)) == {0: "Hips", 1: "Spine"}
    for text, what in (
        ("{", "not JSON"),
        ('["Hips"]', "JSON object"),
        ('{"pelvis": "Pelvis"}', "not a humanoid bone"),
    ):
        f.write_text(text)
        with pytest.raises(ConfigError, match=what) as e:
            load_map(f)
        assert str(f) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="cannot read"):
        load_map(tmp_path / "missing.json")
