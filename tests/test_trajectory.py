from __future__ import annotations

import numpy as np
import pytest

from iiwa_coop.config.schema import CircleSpec, LineSpec, RhodoneaSpec
from iiwa_coop.errors import ConfigError
from iiwa_coop.trajectory import (
    PLANES,
    Circle,
    Line,
    Rhodonea,
    Trajectory,
    max_speed_m_s,
)

NORMALS = {"xy": (0.0, 0.0, 1.0), "xz": (0.0, -1.0, 0.0), "yz": (1.0, 0.0, 0.0)}

ALL = [
    *(Circle(0.1, 10.0, plane) for plane in PLANES),
    *(Rhodonea(0.1, 4.0, 10.0, plane) for plane in PLANES),
    Rhodonea(0.05, 2.5, 7.0, "xz"),
    Line((1.0, -2.0, 0.5), 0.02),
]


@pytest.mark.parametrize("traj", ALL, ids=repr)
def test_velocity_is_the_derivative_of_displacement(traj: Trajectory) -> None:
    t = np.linspace(0.0, 12.0, 241)
    h = 1e-5
    fd = (traj.displacement(t + h) - traj.displacement(t - h)) / (2.0 * h)
    v = traj.velocity(t)
    scale = np.abs(v).max()
    assert np.abs(fd - v).max() <= 1e-7 * scale


@pytest.mark.parametrize("traj", ALL, ids=repr)
def test_displacement_starts_at_zero_and_shapes_follow_t(traj: Trajectory) -> None:
    np.testing.assert_array_equal(traj.displacement(0.0), np.zeros(3))
    assert traj.displacement(1.5).shape == (3,)
    assert traj.velocity(1.5).shape == (3,)
    assert traj.displacement(np.arange(4.0)).shape == (4, 3)
    assert traj.velocity(np.arange(4.0)).shape == (4, 3)


@pytest.mark.parametrize("plane", list(PLANES))
def test_circle_stays_at_radius_in_its_plane_counter_clockwise(plane: str) -> None:
    circle = Circle(0.15, 8.0, plane)
    t = np.linspace(0.0, 8.0, 401)
    a, b = PLANES[plane]
    centre = np.zeros(3)
    centre[a] = -0.15  # r_d(0) sits at phi = 0, on the e_a side of the centre
    offset = circle.displacement(t) - centre
    np.testing.assert_allclose(np.linalg.norm(offset, axis=1), 0.15, rtol=1e-12)
    normal_axis = 3 - a - b
    np.testing.assert_array_equal(offset[:, normal_axis], 0.0)
    turning = np.cross(offset, circle.velocity(t)) @ np.array(NORMALS[plane])
    assert np.all(turning > 0.0)
    np.testing.assert_allclose(circle.displacement(8.0), 0.0, atol=1e-15)


@pytest.mark.parametrize(("k", "n_tips"), [(4.0, 8), (2.0, 4), (3.0, 3), (5.0, 5)])
def test_rhodonea_petals(k: float, n_tips: int) -> None:
    amplitude = 0.1
    rose = Rhodonea(amplitude, k, 10.0, "xy")
    t = np.linspace(0.0, 10.0, 200_001)
    point = rose.displacement(t) + np.array([amplitude, 0.0, 0.0])  # centre at the origin
    radius = np.linalg.norm(point, axis=1)
    phi = 2.0 * np.pi * t / 10.0
    np.testing.assert_allclose(radius, amplitude * np.abs(np.cos(k * phi)), atol=1e-15)
    tips = point[radius > amplitude * (1.0 - 1e-9)]
    distinct = np.unique(np.round(tips[:, :2] / amplitude, 3), axis=0)
    assert len(distinct) == n_tips
    assert radius.min() < 1e-6 * amplitude  # every petal closes at the centre


def test_line_is_normalised_and_constant_speed() -> None:
    line = Line((3.0, 0.0, 4.0), 0.02)
    assert line.direction == pytest.approx((0.6, 0.0, 0.8))
    np.testing.assert_allclose(line.displacement(5.0), [0.06, 0.0, 0.08])
    np.testing.assert_allclose(line.velocity(np.zeros(2)), [[0.012, 0.0, 0.016]] * 2)


@pytest.mark.parametrize(
    ("traj", "duration_s", "expected"),
    [
        (Circle(0.1, 10.0), 10.0, 2.0 * np.pi * 0.1 / 10.0),
        (Line((0.0, 1.0, 1.0), 0.03), 3.0, 0.03),
        # |v| = A w sqrt(k^2 sin^2 k phi + cos^2 k phi): peak A w k at k phi = pi / 2
        (Rhodonea(0.1, 4.0, 10.0), 10.0, 0.1 * (2.0 * np.pi / 10.0) * 4.0),
        (Rhodonea(0.1, 0.5, 10.0), 10.0, 0.1 * (2.0 * np.pi / 10.0)),
        # too short to reach the peak: the speed still rises at the end
        (
            Rhodonea(0.1, 4.0, 10.0),
            0.2,
            0.1
            * (2 * np.pi / 10)
            * np.hypot(4 * np.sin(4 * 2 * np.pi * 0.02), np.cos(0.16 * np.pi)),
        ),
    ],
)
def test_max_speed_matches_closed_form(
    traj: Trajectory, duration_s: float, expected: float
) -> None:
    assert max_speed_m_s(traj, duration_s) == pytest.approx(expected, rel=1e-9)


def test_each_schema_section_builds_its_trajectory() -> None:
    """The file's keys (radius, period, speed, ...) map onto the path's parameters."""
    circle = CircleSpec(type="circle", radius=0.2, period=4.0, plane="xz").build()
    assert circle == Circle(radius_m=0.2, period_s=4.0, plane="xz")
    rose = RhodoneaSpec(type="rhodonea", amplitude=0.05, k=3.0, period=8.0).build()
    assert rose == Rhodonea(amplitude_m=0.05, k=3.0, period_s=8.0)
    line = LineSpec(type="line", direction=[0.0, 2.0, 0.0], speed=0.02).build()
    assert line == Line((0.0, 1.0, 0.0), speed_m_s=0.02)


@pytest.mark.parametrize(
    ("kind", "params", "key", "fragment"),
    [
        (Circle, {"plane": "zx"}, "trajectory.plane", "one of xy, xz, yz"),
        (Circle, {"radius_m": -0.1}, "trajectory.radius_m", "> 0"),
        (Rhodonea, {"period_s": 0.0}, "trajectory.period_s", "> 0"),
        (Line, {"direction": (0, 0, 0)}, "trajectory.direction", "non-zero"),
        (Line, {"direction": (1, 0)}, "trajectory.direction", "three finite numbers"),
        (Line, {"speed_m_s": float("nan")}, "trajectory.speed_m_s", ">= 0"),
    ],
)
def test_trajectory_errors(kind: type, params: dict, key: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment) as info:
        kind(**params)
    assert info.value.key == key
