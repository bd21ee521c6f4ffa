import numpy as np
import pytest

from codec.errors import ConfigError
from codec.skeleton import inverse_kinematics, positions, resample
from node.sources import load_motion
from tests.conftest import CLIP_FRAMES, DATA, needs_data


def _fk_ik_fk_error_mm(spec: str) -> float:
    m = load_motion(spec)
    p = positions(m)
    back = positions(inverse_kinematics(m.skeleton, p, m.fps))
    return float(np.abs(back - p).max() * 1000)


@needs_data
@pytest.mark.parametrize("clip", sorted(CLIP_FRAMES))
def test_fk_ik_fk_round_trip_on_every_shared_clip(clip: str) -> None:
    assert _fk_ik_fk_error_mm(str(DATA / clip)) <= 0.1


@pytest.mark.parametrize("name", ["walk", "jump", "flip"])
def test_fk_ik_fk_round_trip_builtin(name: str) -> None:
    assert _fk_ik_fk_error_mm(f"builtin:{name}") <= 0.1


def test_ik_restores_bone_lengths_from_noisy_positions() -> None:
    m = load_motion("builtin:walk").slice(0, 60)
    p = positions(m)
    noisy = p + np.random.default_rng(0).normal(scale=0.01, size=p.shape)
    back = positions(inverse_kinematics(m.skeleton, noisy, m.fps))
    par = np.array(m.skeleton.parents[1:])
    lengths = np.linalg.norm(back[:, 1:] - back[:, par], axis=-1)
    np.testing.assert_allclose(
        lengths, np.broadcast_to(m.skeleton.bone_lengths()[1:], lengths.shape), atol=1e-9
    )


def test_resample_integer_ratio_is_exact_decimation() -> None:
    m = load_motion("builtin:flip")
    r = resample(m, 30)
    assert r.fps == 30 and r.n_frames == 300
    np.testing.assert_array_equal(r.rotations, m.rotations[::4])


def test_resample_fractional_ratio_interpolates() -> None:
    m = load_motion("builtin:walk")
    r = resample(m, 50)
    assert r.n_frames == int((m.n_frames - 1) / 2.4) + 1
    # frame 5 at 50 fps is t = 0.1 s = frame 12 at 120 fps exactly
    np.testing.assert_allclose(positions(r)[5], positions(m)[12], atol=1e-9)
    # a frame between two samples lies where blending its neighbours puts it (to within 1 mm)
    mid = positions(r)[1]  # t = 0.02 s = frame 2.4
    blend = 0.6 * positions(m)[2] + 0.4 * positions(m)[3]
    assert np.abs(mid - blend).max() < 1e-3


def test_resample_rejects_bad_rate() -> None:
    with pytest.raises(ConfigError):
        resample(load_motion("builtin:walk"), 0)
