"""Desired paths in closed form: the command node's d_0(t) = r_d(t) - r_d(0) and v_d(t),
and the payload's desired orientation R_d(t) and angular velocity w_d(t).

Every function takes t as a scalar (returns (3,), or (3, 3) for a rotation) or a (T,) array
(returns (T, 3), or (T, 3, 3)). Metres, radians, seconds, world frame. A planar path lies
in the plane spanned by its two axes (e_a, e_b) = (x, y), (x, z) or (y, z), and turns
counter-clockwise about the plane normal e_a x e_b (+z for xy, -y for xz, +x for yz). The
paper gives neither the circle's plane and start point nor the rhodonea's size and petal
count (docs/paper.md, what the paper does not give); the defaults here are this project's choice.

The orientation (``trajectory.orientation``, :class:`Orientation`) is a world-frame
rotation relative to the payload's initial orientation: the payload's desired orientation
is ``R_d(t) R_payload(0)``, with ``R_d(0) = I``, and ``R_d' = [w_d]x R_d``. It is one of
:class:`Hold` (the default: ``R_d = I``, ``w_d = 0``), :class:`Oscillation` (a sinusoidal
angle about a fixed axis), :class:`Waypoints` (rest-to-rest turns through axis-angle
waypoints), or the :class:`Product` of several.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from iiwa_coop import so3
from iiwa_coop.errors import ConfigError

PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}
SAMPLE_BLOCK = 1024  # control periods of a path sampled at once (SampledTrajectory)


class Orientation(Protocol):
    """The payload's desired orientation over time, relative to its initial one."""

    def rotation(self, t_s: float | np.ndarray) -> np.ndarray:
        """R_d(t), world frame, relative to the initial orientation (R_d(0) = I)."""
        ...

    def angular_velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        """w_d(t), rad/s, world frame: R_d' = [w_d]x R_d."""
        ...


class Trajectory(Orientation, Protocol):
    """The payload's desired path: its displacement and velocity in closed form, and its
    desired orientation."""

    def displacement(self, t_s: float | np.ndarray) -> np.ndarray:
        """d_0 = r_d(t) - r_d(0), metres, world frame."""
        ...

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        """v_d(t) = d/dt r_d, m/s."""
        ...


def _unit_axis(key: str, axis: tuple[float, float, float]) -> tuple[float, float, float]:
    vec = np.asarray(axis, dtype=float)
    if vec.shape != (3,) or not np.all(np.isfinite(vec)) or not np.any(vec):
        raise ConfigError(key, list(axis), "three finite numbers, not all zero")
    vec = vec / np.abs(vec).max()
    x, y, z = (vec / np.linalg.norm(vec)).tolist()
    return (x, y, z)


def _stacked(t_s: float | np.ndarray, value: np.ndarray) -> np.ndarray:
    """A constant (3,) or (3, 3) value at every time of ``t_s``."""
    return np.broadcast_to(value, (*np.shape(t_s), *value.shape)).copy()


@dataclass(frozen=True)
class Hold:
    """Hold the initial orientation: R_d = I, w_d = 0."""

    def rotation(self, t_s: float | np.ndarray) -> np.ndarray:
        return _stacked(t_s, np.eye(3))

    def angular_velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        return _stacked(t_s, np.zeros(3))


HOLD = Hold()


@dataclass(frozen=True)
class Oscillation:
    """A rotation about the fixed world ``axis`` by the angle
    ``theta(t) = amplitude sin(2 pi t / period)``: R_d = exp(theta n), w_d = theta' n."""

    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    amplitude_rad: float = 0.1
    period_s: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis", _unit_axis("trajectory.orientation.axis", self.axis))
        if not (np.isfinite(self.amplitude_rad) and abs(self.amplitude_rad) <= np.pi):
            raise ConfigError(
                "trajectory.orientation.amplitude", self.amplitude_rad, "a number in [-pi, pi]"
            )
        _check_positive("trajectory.orientation.period", self.period_s)

    def _angle(self, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rate = 2.0 * np.pi / self.period_s
        phase = rate * np.asarray(t_s, dtype=float)
        return self.amplitude_rad * np.sin(phase), self.amplitude_rad * rate * np.cos(phase)

    def rotation(self, t_s: float | np.ndarray) -> np.ndarray:
        angle, _ = self._angle(t_s)
        return so3.exp(angle[..., None] * np.array(self.axis))

    def angular_velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        _, rate = self._angle(t_s)
        return rate[..., None] * np.array(self.axis)


def smoothstep5(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The quintic ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` on [0, 1] (clipped outside) and
    ``ds/dtau``: s goes 0 to 1 with zero rate and acceleration at both ends."""
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    rate = 30.0 * tau**2 * (1.0 - tau) ** 2
    return s, rate


@dataclass(frozen=True)
class Waypoints:
    """Rest-to-rest turns through the orientations ``exp(axis_angle_k)`` (world frame,
    relative to the initial one) reached at the times ``times_s`` (increasing, > 0), from
    R_d = I at t = 0; held after the last.

    Between waypoints k and k + 1 (``R_0 = I`` at ``t_0 = 0``) the turn is about the fixed
    world axis of ``delta_k = log(R_{k+1} R_k^T)``: ``R_d = exp(s(tau) delta_k) R_k`` and
    ``w_d = s'(tau) delta_k / (t_{k+1} - t_k)`` with the quintic :func:`smoothstep5` of
    ``tau = (t - t_k) / (t_{k+1} - t_k)``: zero angular velocity (and acceleration) at every
    waypoint. Each turn takes the short way (``|delta_k| <= pi``)."""

    times_s: tuple[float, ...] = (10.0,)
    axis_angles_rad: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.5),)
    _knots: np.ndarray = field(init=False, repr=False, compare=False)  # (K + 1,) s
    _starts: np.ndarray = field(init=False, repr=False, compare=False)  # (K + 1, 3, 3)
    _deltas: np.ndarray = field(init=False, repr=False, compare=False)  # (K, 3) rad

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=float)
        key = "trajectory.orientation.waypoints"
        if times.ndim != 1 or times.size == 0 or len(self.axis_angles_rad) != times.size:
            raise ConfigError(
                key, list(self.times_s), "one or more waypoints, each t and axis_angle"
            )
        if not (np.all(np.isfinite(times)) and times[0] > 0.0 and np.all(np.diff(times) > 0.0)):
            raise ConfigError(f"{key}[].t", times.tolist(), "increasing times > 0 (s)")
        phi = np.asarray(self.axis_angles_rad, dtype=float)
        if phi.shape != (times.size, 3) or not np.all(np.isfinite(phi)):
            raise ConfigError(f"{key}[].axis_angle", phi.tolist(), "three finite numbers each")
        starts = np.concatenate([[np.eye(3)], so3.exp(phi)])
        deltas = so3.log(starts[1:] @ np.swapaxes(starts[:-1], -1, -2))
        object.__setattr__(self, "_knots", np.concatenate([[0.0], times]))
        object.__setattr__(self, "_starts", starts)
        object.__setattr__(self, "_deltas", deltas)

    def _segment(self, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per time: the segment k, s(tau) and ds/dt."""
        knots = self._knots
        t = np.asarray(t_s, dtype=float)
        k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 2)
        length = knots[k + 1] - knots[k]
        s, rate = smoothstep5((t - knots[k]) / length)
        return k, s, rate / length

    def rotation(self, t_s: float | np.ndarray) -> np.ndarray:
        k, s, _ = self._segment(t_s)
        return so3.exp(s[..., None] * self._deltas[k]) @ self._starts[k]

    def angular_velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        k, _, rate = self._segment(t_s)
        return rate[..., None] * self._deltas[k]


@dataclass(frozen=True)
class Product:
    """``R_d = R_1 R_2 ... R_n`` of the ``parts`` (each a world-frame rotation relative to
    the initial orientation), so part k turns about axes carried by parts 1..k-1 (a tilt
    about the payload's own axis after a turn about the vertical: ``[turn, tilt]``);
    ``w_d = w_1 + R_1 w_2 + R_1 R_2 w_3 + ...``."""

    parts: tuple[Orientation, ...] = ()

    def rotation(self, t_s: float | np.ndarray) -> np.ndarray:
        rot = HOLD.rotation(t_s)
        for part in self.parts:
            rot = rot @ part.rotation(t_s)
        return rot

    def angular_velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        rot, w = HOLD.rotation(t_s), HOLD.angular_velocity(t_s)
        for part in self.parts:
            w = w + np.einsum("...ij,...j->...i", rot, part.angular_velocity(t_s))
            rot = rot @ part.rotation(t_s)
        return w


class _Oriented:
    """The orientation half of a :class:`Trajectory`: its ``orientation``'s R_d and w_d."""

    orientation: Orientation

    def rotation(self, t_s: float | np.ndarray) -> np.ndarray:
        return self.orientation.rotation(t_s)

    def angular_velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        return self.orientation.angular_velocity(t_s)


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
class Circle(_Oriented):
    """r_d = centre + R (cos phi, sin phi) in the plane, phi = 2 pi t / period, from phi = 0."""

    radius_m: float = 0.1
    period_s: float = 10.0
    plane: str = "xy"
    orientation: Orientation = HOLD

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
class Rhodonea(_Oriented):
    """Rose r_d = A cos(k phi) (cos phi, sin phi) in the plane, phi = 2 pi t / period.

    An integer k traces 2k petals per period when k is even and k petals (each twice) when
    k is odd. Starts at the tip (A, 0).
    """

    amplitude_m: float = 0.1
    k: float = 4.0
    period_s: float = 10.0
    plane: str = "xy"
    orientation: Orientation = HOLD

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
class Line(_Oriented):
    """Straight line at constant speed along ``direction`` (normalised here)."""

    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    speed_m_s: float = 0.01
    orientation: Orientation = HOLD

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
    """``max |v_d(t)|`` over 0 <= t <= duration_s.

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


class SampledTrajectory:
    """``trajectory`` sampled at the control periods (``dt_s`` apart), ``SAMPLE_BLOCK``
    periods at a time (one vectorised evaluation): the one a run's controller and recorder
    share. Times off the control grid, and arrays of times, are evaluated directly."""

    def __init__(self, trajectory: Trajectory, dt_s: float) -> None:
        self.trajectory, self.dt_s = trajectory, dt_s
        self._first = 0
        self._d = self._v = np.zeros((0, 3))
        self._t_last: float | None = None
        self._last = (self._d, self._v)

    def at_step(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """``(d_0, v_d)`` of period ``step`` (views into the block)."""
        k = step - self._first
        if not 0 <= k < len(self._d):
            t_s = np.arange(step, step + SAMPLE_BLOCK) * self.dt_s
            self._d = self.trajectory.displacement(t_s)
            self._v = self.trajectory.velocity(t_s)
            self._first, k = step, 0
        return self._d[k], self._v[k]

    def block(self, step: int) -> tuple[int, np.ndarray, np.ndarray]:
        """The sampled block that holds period ``step``, as :meth:`at_step` reads it: the
        block's first period, then ``d_0`` and ``v_d`` (B, 3) of its periods."""
        self.at_step(step)
        return self._first, self._d, self._v

    def _sample(self, t_s: float | np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The sample at ``t_s`` if it is a control period's time, else None."""
        if not isinstance(t_s, float | int) or t_s < 0.0:
            return None
        if t_s == self._t_last:  # the controller asks for both at the same t
            return self._last
        step = round(t_s / self.dt_s)
        if step * self.dt_s != t_s:
            return None
        self._t_last, self._last = t_s, self.at_step(step)
        return self._last

    def displacement(self, t_s: float | np.ndarray) -> np.ndarray:
        sample = self._sample(t_s)
        return self.trajectory.displacement(t_s) if sample is None else sample[0]

    def velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        sample = self._sample(t_s)
        return self.trajectory.velocity(t_s) if sample is None else sample[1]

    def rotation(self, t_s: float | np.ndarray) -> np.ndarray:
        return self.trajectory.rotation(t_s)

    def angular_velocity(self, t_s: float | np.ndarray) -> np.ndarray:
        return self.trajectory.angular_velocity(t_s)
