"""Desired paths in closed form: the command node's d_0(t) = r_d(t) - r_d(0) and v_d(t).

Every function takes t as a scalar (returns (3,)) or a (T,) array (returns (T, 3)).
Metres, seconds, world frame. A planar path lies in the plane spanned by its two axes
(e_a, e_b) = (x, y), (x, z) or (y, z), and turns counter-clockwise about the plane
normal e_a x e_b (+z for xy, -y for xz, +x for yz). The paper gives neither the circle's
plane and start point nor the rhodonea's size and petal count (NOTES.md 6); the defaults
here are this project's choice.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from iiwa_coop.errors import ConfigError

PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


class Trajectory(Protocol):
    def displacement(self, t_s: float | np.ndarray) -> np.ndarray:
        """d_0 = r_d(t) - r_d(0), metres, world frame."""
        ...

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        """v_d(t) = d/dt r_d, m/s."""
        ...


def _check_positive(key: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0.0):
        raise ConfigError(key, value, "a finite number > 0")


def _check_plane(plane: str) -> None:
    if plane not in PLANES:
        raise ConfigError("trajectory.plane", plane, f"one of {', '.join(PLANES)}")


def _in_plane(plane: str, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Stack in-plane coordinates (u along e_a, w along e_b) into (..., 3)."""
    out = np.zeros((*np.shape(u), 3))
    a, b = PLANES[plane]
    out[..., a] = u
    out[..., b] = w
    return out


@dataclass(frozen=True)
class Circle:
    """r_d = centre + R (cos phi, sin phi) in the plane, phi = 2 pi t / period, from phi = 0."""

    radius_m: float = 0.1
    period_s: float = 10.0
    plane: str = "xy"

    def __post_init__(self) -> None:
        _check_positive("trajectory.radius_m", self.radius_m)
        _check_positive("trajectory.period_s", self.period_s)
        _check_plane(self.plane)

    def displacement(self, t_s: float | np.ndarray) -> np.ndarray:
        phi = 2.0 * np.pi * np.asarray(t_s, dtype=float) / self.period_s
        return _in_plane(
            self.plane, self.radius_m * (np.cos(phi) - 1.0), self.radius_m * np.sin(phi)
        )

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        rate = 2.0 * np.pi / self.period_s
        phi = rate * np.asarray(t_s, dtype=float)
        speed = self.radius_m * rate
        return _in_plane(self.plane, -speed * np.sin(phi), speed * np.cos(phi))


@dataclass(frozen=True)
class Rhodonea:
    """Rose r_d = A cos(k phi) (cos phi, sin phi) in the plane, phi = 2 pi t / period.

    An integer k traces 2k petals per period when k is even and k petals (each twice) when
    k is odd. Starts at the tip (A, 0).
    """

    amplitude_m: float = 0.1
    k: float = 4.0
    period_s: float = 10.0
    plane: str = "xy"

    def __post_init__(self) -> None:
        _check_positive("trajectory.amplitude_m", self.amplitude_m)
        _check_positive("trajectory.k", self.k)
        _check_positive("trajectory.period_s", self.period_s)
        _check_plane(self.plane)

    def displacement(self, t_s: float | np.ndarray) -> np.ndarray:
        phi = 2.0 * np.pi * np.asarray(t_s, dtype=float) / self.period_s
        radius = self.amplitude_m * np.cos(self.k * phi)
        return _in_plane(self.plane, radius * np.cos(phi) - self.amplitude_m, radius * np.sin(phi))

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        rate = 2.0 * np.pi / self.period_s
        phi = rate * np.asarray(t_s, dtype=float)
        k = self.k
        radius = self.amplitude_m * np.cos(k * phi)
        radius_rate = -self.amplitude_m * k * np.sin(k * phi)
        u = radius_rate * np.cos(phi) - radius * np.sin(phi)
        w = radius_rate * np.sin(phi) + radius * np.cos(phi)
        return _in_plane(self.plane, rate * u, rate * w)


@dataclass(frozen=True)
class Line:
    """Straight line at constant speed along ``direction`` (normalised here)."""

    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    speed_m_s: float = 0.01

    def __post_init__(self) -> None:
        direction = np.asarray(self.direction, dtype=float)
        if direction.shape != (3,) or not np.all(np.isfinite(direction)):
            raise ConfigError("trajectory.direction", self.direction, "three finite numbers")
        largest = float(np.abs(direction).max())
        if largest == 0.0:
            raise ConfigError("trajectory.direction", self.direction, "a non-zero vector")
        direction = direction / largest  # so that the norm cannot overflow (1e308 entries)
        norm = float(np.linalg.norm(direction))
        if not (np.isfinite(self.speed_m_s) and self.speed_m_s >= 0.0):
            raise ConfigError("trajectory.speed_m_s", self.speed_m_s, "a finite number >= 0")
        object.__setattr__(self, "direction", tuple((direction / norm).tolist()))

    def displacement(self, t_s: float | np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)[..., None]
        return t * self.speed_m_s * np.array(self.direction)

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        shape = (*np.shape(t_s), 3)
        return np.broadcast_to(self.speed_m_s * np.array(self.direction), shape).copy()


def max_speed_m_s(traj: Trajectory, duration_s: float) -> float:
    """max |v_d(t)| over 0 <= t <= duration_s.

    Dense sampling (20001 points), then a golden-section refinement between the best
    sample's neighbours, so the peak between samples is found too (to about 1e-9 relative
    on smooth paths).
    """
    _check_positive("duration_s", duration_s)
    t = np.linspace(0.0, duration_s, 20001)
    speed = np.linalg.norm(traj.velocity(t), axis=1)
    best = int(np.argmax(speed))
    lo, hi = float(t[max(best - 1, 0)]), float(t[min(best + 1, t.size - 1)])
    refined = _golden_max(
        lambda s: float(np.linalg.norm(traj.velocity(s))), lo, hi, 1e-12 * max(duration_s, 1.0)
    )
    return max(float(speed[best]), refined)


_INV_PHI = (np.sqrt(5.0) - 1.0) / 2.0


def _golden_max(f: Callable[[float], float], lo: float, hi: float, tol: float) -> float:
    """The largest value of ``f`` found by golden-section search on [lo, hi], down to an
    interval of ``tol`` (for ``f`` unimodal there)."""
    a, b = lo, hi
    c, d = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - _INV_PHI * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + _INV_PHI * (b - a)
            fd = f(d)
    return max(fc, fd, f(lo), f(hi))
