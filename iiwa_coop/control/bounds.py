"""The escape-velocity joint-speed bounds (12c): :func:`velocity_bounds`, checked and in
numpy (no compiled code, so the checks that run before a simulation load no numba).
:func:`escape_bounds` is the formula, written once: the compiled kernels compile it
(:func:`iiwa_coop.control.qp.scalar_bounds_into`, the fast path every control period)."""

from __future__ import annotations

import math

import numpy as np

from iiwa_coop.errors import ConfigError


def velocity_bounds(
    q: np.ndarray,
    joint_min: float | np.ndarray,
    joint_max: float | np.ndarray,
    vel_min: float | np.ndarray,
    vel_max: float | np.ndarray,
    alpha: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Escape-velocity joint-speed bounds (12c), rad/s.

    ``lo = max(alpha (theta_min - q), dtheta_min)``, ``hi = min(alpha (theta_max - q),
    dtheta_max)``. With ``lo <= x <= hi`` and Euler steps ``q += dt x`` with ``alpha dt <= 1``,
    a joint inside its range never leaves it.

    Args:
        q: (N, m) joint angles, rad.
        joint_min, joint_max: angle limits, rad; scalars, (m,) or (N, m).
        vel_min, vel_max: speed limits, rad/s; scalars, (m,) or (N, m).
        alpha: escape gain, 1/s (> 0).

    Returns:
        lo, hi: (N, m) arrays.

    Raises:
        ConfigError: alpha is not a finite number > 0, or a minimum is not below its
            maximum.

    Every control period, with limits already checked, the compiled
    :func:`iiwa_coop.control.qp.scalar_bounds_into` computes the same bounds, bit for bit,
    for scalar limits.
    """
    if not (math.isfinite(alpha) and alpha > 0.0):
        raise ConfigError("alpha", alpha, "a finite number > 0 (1/s)")
    if np.any(np.greater_equal(joint_min, joint_max)):
        raise ConfigError("joint_min", joint_min, "below joint_max elementwise")
    if np.any(np.greater_equal(vel_min, vel_max)):
        raise ConfigError("vel_min", vel_min, "below vel_max elementwise")
    return escape_bounds(
        np.asarray(q, dtype=np.float64), joint_min, joint_max, vel_min, vel_max, alpha
    )


def escape_bounds(q, joint_min, joint_max, vel_min, vel_max, alpha):
    """(12c) without checks: ``lo = max(alpha (theta_min - q), dtheta_min)``, ``hi =
    min(alpha (theta_max - q), dtheta_max)``, for arrays (numpy, broadcast) or scalars
    (compiled by :mod:`iiwa_coop.control.qp`)."""
    lo = np.maximum(alpha * np.subtract(joint_min, q), vel_min)
    hi = np.minimum(alpha * np.subtract(joint_max, q), vel_max)
    return lo, hi
