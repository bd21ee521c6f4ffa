import numpy as np
import pytest

from codec.rotations import (
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quat,
    quat_to_matrix,
    slerp,
)

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip_every_order(order: str) -> None:
    rng = np.random.default_rng(1)
    ang = rng.uniform(-179, 179, (500, 3))
    ang[:, 1] = rng.uniform(-89, 89, 500)
    m = euler_to_matrix(ang, order)
    np.testing.assert_allclose(matrix_to_euler(m, order), ang, atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_gimbal_lock_reproduces_matrix(order: str) -> None:
    ang = np.array([[30.0, 90.0, 40.0], [-10.0, -90.0, 5.0]])
    m = euler_to_matrix(ang, order)
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(m, order), order), m, atol=1e-9)


def test_euler_order_matches_bvh_convention() -> None:
    # "ZXY" means Rz @ Rx @ Ry
    a = np.array([10.0, 20.0, 30.0])
    rz = euler_to_matrix(np.array([10.0, 0, 0]), "ZXY")
    rx = euler_to_matrix(np.array([0, 20.0, 0]), "ZXY")
    ry = euler_to_matrix(np.array([0, 0, 30.0]), "ZXY")
    np.testing.assert_allclose(euler_to_matrix(a, "ZXY"), rz @ rx @ ry, atol=1e-12)


def test_quaternions_and_slerp() -> None:
    rng = np.random.default_rng(2)
    m = euler_to_matrix(rng.uniform(-180, 180, (200, 3)), "ZXY")
    q = matrix_to_quat(m)
    np.testing.assert_allclose(quat_to_matrix(q), m, atol=1e-12)
    np.testing.assert_allclose(slerp(q, q, np.zeros(200)), q, atol=1e-12)
    half = slerp(q[:1], q[1:2], np.array([0.5]))
    r = quat_to_matrix(half)[0]
    # the half-way rotation, applied twice relative to the start, reaches the end
    rel = r @ m[0].T
    np.testing.assert_allclose(rel @ rel @ m[0], m[1], atol=1e-9)
