"""Rotations as axis-angle vectors: the exponential and logarithm of SO(3), hat and vee.

A rotation vector ``phi = theta n`` (unit axis n, angle theta in [0, pi]) and its matrix
``R = exp([phi]x)`` (Rodrigues)::

    exp(phi) = I + (sin theta / theta) [phi]x + ((1 - cos theta) / theta^2) [phi]x^2

``log`` is its inverse on angles in [0, pi]. Both are written for the two places where the
textbook formulas lose accuracy:

- near theta = 0, ``sin theta / theta`` and ``(1 - cos theta) / theta^2`` are evaluated by
  their Taylor series (and ``theta / sin theta`` in the logarithm);
- near theta = pi, the skew part ``(R - R^T) / 2 = sin theta [n]x`` vanishes, so the
  logarithm takes the axis from the symmetric part ``(R + R^T) / 2 - cos theta I =
  (1 - cos theta) n n^T`` (its largest column), the sign of n from the skew part, and the
  angle from ``atan2(|skew|, cos theta)``, which is accurate at both ends.

:func:`exp`, :func:`log`, :func:`hat` and :func:`vee` take stacks (..., 3) or (..., 3, 3)
(numpy). :func:`exp_into` and :func:`log_into` are the same formulas on one rotation in
plain scalar code, which :mod:`iiwa_coop.control.pose` compiles for the controller's kernels; this
module itself loads no compiler (the scenario's checks use it). tests/test_so3.py checks
both against scipy's rotations.
"""

from __future__ import annotations

import math

import numpy as np

_SMALL_ANGLE = 1e-4  # rad: below it the Taylor series (error < theta^6 / 5040 ~ 2e-28)
_NEAR_PI_COS = -0.5  # cos theta below it (theta > 2 pi / 3): the axis from the symmetric part


def exp_into(phi: np.ndarray, out: np.ndarray) -> None:
    """``out`` (3, 3) <- exp([phi]x) for one rotation vector ``phi`` (3,), rad."""
    x, y, z = phi[0], phi[1], phi[2]
    theta2 = x * x + y * y + z * z
    if theta2 < _SMALL_ANGLE * _SMALL_ANGLE:
        a = 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0  # sin(theta) / theta
        b = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0  # (1 - cos(theta)) / theta^2
    else:
        theta = math.sqrt(theta2)
        a = math.sin(theta) / theta
        half = math.sin(0.5 * theta)
        b = 2.0 * half * half / theta2  # 1 - cos = 2 sin^2(theta / 2), no cancellation
    out[0, 0] = 1.0 - b * (y * y + z * z)
    out[1, 1] = 1.0 - b * (x * x + z * z)
    out[2, 2] = 1.0 - b * (x * x + y * y)
    out[0, 1] = b * x * y - a * z
    out[1, 0] = b * x * y + a * z
    out[0, 2] = b * x * z + a * y
    out[2, 0] = b * x * z - a * y
    out[1, 2] = b * y * z - a * x
    out[2, 1] = b * y * z + a * x


def log_into(rot: np.ndarray, out: np.ndarray) -> None:
    """``out`` (3,) <- the rotation vector of ``rot`` (3, 3), angle in [0, pi], rad."""
    sx = 0.5 * (rot[2, 1] - rot[1, 2])
    sy = 0.5 * (rot[0, 2] - rot[2, 0])
    sz = 0.5 * (rot[1, 0] - rot[0, 1])
    sin_theta = math.sqrt(sx * sx + sy * sy + sz * sz)
    cos_theta = 0.5 * (rot[0, 0] + rot[1, 1] + rot[2, 2] - 1.0)
    theta = math.atan2(sin_theta, cos_theta)
    if cos_theta >= _NEAR_PI_COS:
        if theta < _SMALL_ANGLE:
            t2 = theta * theta
            scale = 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0  # theta / sin(theta)
        else:
            scale = theta / sin_theta
        out[0], out[1], out[2] = scale * sx, scale * sy, scale * sz
        return
    # near pi: (R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) n n^T, its largest column
    k = 0
    for r in range(1, 3):
        if rot[r, r] > rot[k, k]:
            k = r
    col0 = 0.5 * (rot[0, k] + rot[k, 0]) - (cos_theta if k == 0 else 0.0)
    col1 = 0.5 * (rot[1, k] + rot[k, 1]) - (cos_theta if k == 1 else 0.0)
    col2 = 0.5 * (rot[2, k] + rot[k, 2]) - (cos_theta if k == 2 else 0.0)
    norm = math.sqrt(col0 * col0 + col1 * col1 + col2 * col2)  # (1 - cos) |n_k| > 0
    n0, n1, n2 = col0 / norm, col1 / norm, col2 / norm
    if n0 * sx + n1 * sy + n2 * sz < 0.0:  # sin(theta) n is the skew part, sin(theta) >= 0
        n0, n1, n2 = -n0, -n1, -n2
    out[0], out[1], out[2] = theta * n0, theta * n1, theta * n2


def hat(w: np.ndarray) -> np.ndarray:
    """[w]x: vectors (..., 3) to skew-symmetric matrices (..., 3, 3), ``hat(w) @ v = w x v``."""
    w = np.asarray(w, dtype=np.float64)
    out = np.zeros((*w.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def vee(mat: np.ndarray) -> np.ndarray:
    """The inverse of :func:`hat` on the skew part: (..., 3, 3) to (..., 3)."""
    mat = np.asarray(mat, dtype=np.float64)
    skew = 0.5 * (mat - np.swapaxes(mat, -1, -2))
    return np.stack([skew[..., 2, 1], skew[..., 0, 2], skew[..., 1, 0]], axis=-1)


def exp(phi: np.ndarray) -> np.ndarray:
    """exp([phi]x): rotation vectors (..., 3), rad, to rotation matrices (..., 3, 3)."""
    phi = np.asarray(phi, dtype=np.float64)
    theta2 = np.sum(phi * phi, axis=-1)[..., None, None]
    small = theta2 < _SMALL_ANGLE * _SMALL_ANGLE
    theta = np.sqrt(np.where(small, 1.0, theta2))
    half = np.sin(0.5 * theta)
    a = np.where(small, 1.0 - theta2 / 6.0 + theta2**2 / 120.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - theta2 / 24.0 + theta2**2 / 720.0, 2.0 * half * half / theta**2)
    k = hat(phi)
    return np.eye(3) + a * k + b * (k @ k)


def log(rot: np.ndarray) -> np.ndarray:
    """The rotation vectors (..., 3), angles in [0, pi], of rotation matrices (..., 3, 3)."""
    rot = np.asarray(rot, dtype=np.float64)
    skew = vee(rot)
    sin_theta = np.linalg.norm(skew, axis=-1)
    cos_theta = 0.5 * (np.trace(rot, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(sin_theta, cos_theta)
    small = theta < _SMALL_ANGLE
    t2 = theta * theta
    scale = np.where(
        small, 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0, theta / np.where(small, 1.0, sin_theta)
    )
    out = scale[..., None] * skew
    near = cos_theta < _NEAR_PI_COS
    if np.any(near):
        r, c, s, th = rot[near], cos_theta[near], skew[near], theta[near]
        k = np.argmax(np.diagonal(r, axis1=-2, axis2=-1), axis=-1)
        rows = np.arange(len(k))
        col = 0.5 * (r[rows, :, k] + r[rows, k, :])
        col[rows, k] -= c
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        axis *= np.where(np.sum(axis * s, axis=-1) < 0.0, -1.0, 1.0)[:, None]
        out[near] = th[:, None] * axis
    return out
