"""SO(3) exp and log against scipy's rotations, on 1000 random rotations with angles spread
over [0, pi] and crowded near 0 and near pi (where the textbook formulas lose accuracy)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from scipy.spatial.transform import Rotation

from iiwa_coop import so3

exp_into = njit(cache=True)(so3.exp_into)  # compiled as iiwa_coop.control.pose compiles them
log_into = njit(cache=True)(so3.log_into)


def _rotation_vectors(n: int, seed: int) -> np.ndarray:
    """n rotation vectors: a third with uniform angles in [0, pi), a third with angles
    10^-14 .. 10^-2 and a third with pi minus 10^-14 .. 10^-2."""
    rng = np.random.default_rng(seed)
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    third = n // 3
    gap = 10.0 ** rng.uniform(-14, -2, size=n)
    angle = rng.uniform(0.0, np.pi, size=n)
    angle[:third] = gap[:third]
    angle[third : 2 * third] = np.pi - gap[third : 2 * third]
    return axis * angle[:, None]


PHI = _rotation_vectors(1000, seed=14)


def _exp_one_by_one(phi: np.ndarray) -> np.ndarray:
    out = np.empty((len(phi), 3, 3))
    for k in range(len(phi)):
        exp_into(phi[k], out[k])
    return out


def _log_one_by_one(rot: np.ndarray) -> np.ndarray:
    out = np.empty((len(rot), 3))
    for k in range(len(rot)):
        log_into(rot[k], out[k])
    return out


EXPS = {"numpy": so3.exp, "compiled": _exp_one_by_one}
LOGS = {"numpy": so3.log, "compiled": _log_one_by_one}


@pytest.mark.parametrize("form", list(EXPS))
def test_exp_equals_scipy(form: str) -> None:
    expected = Rotation.from_rotvec(PHI).as_matrix()
    np.testing.assert_allclose(EXPS[form](PHI), expected, rtol=0, atol=2e-15)


@pytest.mark.parametrize("form", list(LOGS))
def test_log_equals_scipy(form: str) -> None:
    rot = Rotation.from_rotvec(PHI).as_matrix()
    expected = Rotation.from_matrix(rot).as_rotvec()
    got = LOGS[form](rot)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got, PHI, rtol=0, atol=1e-13)  # and the angle stays < pi


def test_the_compiled_forms_equal_the_numpy_ones() -> None:
    rot = Rotation.from_rotvec(PHI).as_matrix()
    np.testing.assert_allclose(_exp_one_by_one(PHI), so3.exp(PHI), rtol=0, atol=2e-15)
    np.testing.assert_allclose(_log_one_by_one(rot), so3.log(rot), rtol=0, atol=1e-15)


@pytest.mark.parametrize("form", list(LOGS))
def test_log_at_exactly_pi_is_a_half_turn_about_the_axis(form: str) -> None:
    rng = np.random.default_rng(3)
    axis = rng.standard_normal((200, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    rot = Rotation.from_rotvec(np.pi * axis).as_matrix()
    phi = LOGS[form](rot)
    np.testing.assert_allclose(np.linalg.norm(phi, axis=1), np.pi, rtol=0, atol=1e-14)
    # +-pi n are the same rotation: compare the matrices and the axis up to its sign
    np.testing.assert_allclose(so3.exp(phi), rot, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.abs(np.sum(phi * axis, axis=1)), np.pi, atol=1e-13)


def test_exp_of_zero_and_log_of_identity() -> None:
    np.testing.assert_array_equal(so3.exp(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(so3.log(np.eye(3)), np.zeros(3))


@pytest.mark.parametrize("shape", [(3,), (5, 3), (2, 4, 3)])
def test_shapes_follow_the_stack(shape: tuple[int, ...]) -> None:
    phi = np.random.default_rng(1).standard_normal(shape)
    rot = so3.exp(phi)
    assert rot.shape == (*shape[:-1], 3, 3)
    assert so3.log(rot).shape == shape
    assert so3.hat(phi).shape == (*shape[:-1], 3, 3)


def test_hat_is_the_cross_product_and_vee_its_inverse() -> None:
    rng = np.random.default_rng(2)
    w, v = rng.standard_normal((50, 3)), rng.standard_normal((50, 3))
    np.testing.assert_allclose(
        np.einsum("nij,nj->ni", so3.hat(w), v), np.cross(w, v), rtol=0, atol=1e-15
    )
    np.testing.assert_array_equal(so3.vee(so3.hat(w)), w)


def test_exp_is_orthonormal_with_unit_determinant() -> None:
    rot = so3.exp(PHI * 7.0)  # angles beyond pi too
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-14)
