"""The trajectory's orientation (``trajectory.orientation``): R_d(0) = I, w_d against finite
differences of R_d through the log map, the waypoints reached at rest, and the schema."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from iiwa_coop import so3
from iiwa_coop.config.load import parse_scenario
from iiwa_coop.errors import ConfigError
from iiwa_coop.trajectory import (
    HOLD,
    Circle,
    Line,
    Orientation,
    Oscillation,
    Product,
    Rhodonea,
    Waypoints,
)

TURN = Waypoints((10.0,), ((0.0, 0.0, 0.5),))
TILT = Oscillation((1.0, 0.0, 0.0), 0.2, 5.0)
ALL: list[Orientation] = [
    HOLD,
    TILT,
    Oscillation((1.0, -2.0, 0.5), -0.7, 3.0),
    TURN,
    Waypoints((1.0, 2.5, 4.0), ((0.3, 0.0, 0.0), (0.3, -0.4, 0.2), (0.0, 0.0, 2.9))),
    Product((TURN, TILT)),
    Product((TILT, Oscillation((0.0, 1.0, 0.0), 0.3, 2.0), TURN)),
]


@pytest.mark.parametrize("orientation", ALL, ids=repr)
def test_angular_velocity_is_the_log_map_derivative_of_the_rotation(orientation) -> None:
    t = np.linspace(0.0, 12.0, 481)
    h = 1e-5
    ahead, behind = orientation.rotation(t + h), orientation.rotation(np.abs(t - h))
    # R(t + h) R(t - h)^T = exp(2 h [w]x) + O(h^3): world-frame angular velocity
    w_fd = so3.log(ahead @ np.swapaxes(behind, -1, -2)) / (2.0 * h)
    w = orientation.angular_velocity(t)
    inside = t > h  # t - h < 0 is outside the trajectory's domain
    scale = max(float(np.abs(w).max()), 1.0)
    assert np.abs(w_fd[inside] - w[inside]).max() <= 1e-7 * scale


@pytest.mark.parametrize("orientation", ALL, ids=repr)
def test_starts_at_identity_orthonormal_and_shapes_follow_t(orientation) -> None:
    np.testing.assert_allclose(orientation.rotation(0.0), np.eye(3), rtol=0, atol=1e-16)
    assert orientation.rotation(1.5).shape == (3, 3)
    assert orientation.angular_velocity(1.5).shape == (3,)
    rot = orientation.rotation(np.linspace(0.0, 12.0, 97))
    assert rot.shape == (97, 3, 3)
    assert orientation.angular_velocity(np.arange(4.0)).shape == (4, 3)
    eye = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), eye, atol=1e-14)


def test_hold_is_identity_and_zero() -> None:
    t = np.linspace(0.0, 10.0, 11)
    np.testing.assert_array_equal(HOLD.rotation(t), np.broadcast_to(np.eye(3), (11, 3, 3)))
    np.testing.assert_array_equal(HOLD.angular_velocity(t), np.zeros((11, 3)))


def test_oscillation_is_a_sinusoidal_angle_about_its_axis() -> None:
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    osc = Oscillation((1.0, -2.0, 0.5), -0.7, 3.0)
    t = np.linspace(0.0, 6.0, 61)
    expected = Rotation.from_rotvec((-0.7 * np.sin(2 * np.pi * t / 3.0))[:, None] * axis)
    np.testing.assert_allclose(osc.rotation(t), expected.as_matrix(), atol=1e-15)


def test_waypoints_are_reached_at_rest_and_held_after_the_last() -> None:
    phi = ((0.3, 0.0, 0.0), (0.3, -0.4, 0.2), (0.0, 0.0, 2.9))
    way = Waypoints((1.0, 2.5, 4.0), phi)
    for t_k, phi_k in zip((1.0, 2.5, 4.0), phi, strict=True):
        expected = Rotation.from_rotvec(phi_k).as_matrix()
        np.testing.assert_allclose(way.rotation(t_k), expected, atol=1e-15)
        np.testing.assert_array_equal(way.angular_velocity(t_k), np.zeros(3))
    after = np.array([4.0, 5.0, 100.0])
    np.testing.assert_allclose(
        way.rotation(after),
        np.broadcast_to(Rotation.from_rotvec(phi[2]).as_matrix(), (3, 3, 3)),
        atol=1e-15,
    )
    np.testing.assert_array_equal(way.angular_velocity(after), np.zeros((3, 3)))
    # between waypoints the turn is about one fixed axis, the shortest way
    mid = way.rotation(1.75) @ way.rotation(1.0).T
    delta = so3.log(way.rotation(2.5) @ way.rotation(1.0).T)
    np.testing.assert_allclose(so3.log(mid), 0.5 * delta, atol=1e-15)


def test_product_turns_the_tilt_axis_with_the_turn() -> None:
    """[turn, tilt]: at t = 10 s the tilt axis is the payload's x axis turned 0.5 rad."""
    tray = Product((TURN, TILT))
    t = 10.0 + 1.25  # tilt at its peak (+0.2 rad), the turn complete
    turned_x = Rotation.from_rotvec([0.0, 0.0, 0.5]).apply([1.0, 0.0, 0.0])
    expected = Rotation.from_rotvec(0.2 * turned_x) * Rotation.from_rotvec([0.0, 0.0, 0.5])
    np.testing.assert_allclose(tray.rotation(t), expected.as_matrix(), atol=1e-15)


def test_paths_carry_their_orientation() -> None:
    for path in (Circle(orientation=TILT), Rhodonea(orientation=TILT), Line(orientation=TILT)):
        np.testing.assert_array_equal(path.rotation(1.3), TILT.rotation(1.3))
        np.testing.assert_array_equal(path.angular_velocity(1.3), TILT.angular_velocity(1.3))
    np.testing.assert_array_equal(Circle().rotation(2.0), np.eye(3))


def test_bad_waypoints_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="increasing"):
        Waypoints((2.0, 1.0), ((0.0, 0.0, 0.1), (0.0, 0.0, 0.2)))
    with pytest.raises(ConfigError, match="axis"):
        Oscillation((0.0, 0.0, 0.0), 0.1, 1.0)


def _scenario(orientation: object) -> dict:
    trajectory = {"type": "circle", "radius": 0.1, "period": 10.0}
    if orientation is not None:
        trajectory["orientation"] = orientation
    return {
        "name": "t",
        "mode": "kinematic",
        "duration": 1.0,
        "arms": {"count": 3},
        "topology": {"graph": "ring", "leaders": [1]},
        "trajectory": trajectory,
    }


def test_schema_builds_one_part_a_product_or_hold() -> None:
    s, _ = parse_scenario(_scenario(None))
    assert s.trajectory.build().orientation is HOLD
    one = {"type": "oscillate", "axis": [1.0, 0.0, 0.0], "amplitude": 0.2, "period": 5.0}
    s, _ = parse_scenario(_scenario(one))
    assert s.trajectory.build().orientation == TILT
    both = [{"type": "waypoints", "points": [{"t": 10.0, "axis_angle": [0.0, 0.0, 0.5]}]}, one]
    s, _ = parse_scenario(_scenario(both))
    built = s.trajectory.build()
    np.testing.assert_array_equal(built.rotation(3.0), Product((TURN, TILT)).rotation(3.0))


@pytest.mark.parametrize(
    ("orientation", "key"),
    [
        ({"type": "oscillate", "amplitude": 4.0}, "trajectory.orientation[0].amplitude"),
        ({"type": "spin"}, "trajectory.orientation[0].type"),
        ({"type": "oscillate", "axes": [1.0, 0.0, 0.0]}, "trajectory.orientation[0].axes"),
        ({"type": "waypoints", "points": []}, "trajectory.orientation[0].points"),
        (
            {"type": "waypoints", "points": [{"t": 1.0, "axis_angle": [0.0, "a", 0.0]}]},
            "trajectory.orientation[0].points[0].axis_angle[1]",
        ),
    ],
)
def test_schema_names_the_bad_key(orientation: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_scenario(_scenario(orientation))
    assert err.value.key == key
