"""The per-arm QP (12) and the projection recurrent neural network (16) that solves it.

Per arm i, with task dimension n = 3 and m = 7 joints, the QP (12) is::

    minimize    |x|^2 / 2
    subject to  J_i x = u_i                 (12a)
                lo_i <= x <= hi_i           (12b)

with the escape-velocity bounds (12c)::

    lo = max(alpha (theta_min - theta), dtheta_min)
    hi = min(alpha (theta_max - theta), dtheta_max)

The network (16), with the sign corrected (NOTES.md, erratum 1), is::

    eps x'   = -x + P_[lo,hi](J^T lam)      (16a)
    eps lam' = u - J x                       (16b)

It is the projection network of the monotone variational inequality (29)-(30), with
``F(x, lam) = [x - J^T lam; J x - u]``: its equilibria are exactly the KKT points of (12),
``x* = P_[lo,hi](J^T lam*)`` with ``J x* = u``. The printed ``P(-J^T lam)`` is positive
feedback and diverges. The state ``x`` is the joint-velocity command; ``x`` and ``lam``
carry over between control periods, as in the paper's continuous-time design, so the slow
modes (time constant ``eps / sigma_min(J_F)^2``) need not settle within one period.

How (16) is integrated, and why
-------------------------------
Between switches of the projection, (16) is *affine*: with F the joints whose
``w = J^T lam`` lies inside [lo, hi] ("free") and C the clipped ones (value ``c_j`` = lo_j or
hi_j), time ``tau = t / eps`` and ``K = J_F J_F^T = U diag(kappa) U^T``::

    x_C(tau) = c_C + (x_C(0) - c_C) e^-tau
    x_F(tau) = e^-tau x_F(0) + J_F^T U m(tau)
    lam(tau) = U l(tau)

and each of the n modes k obeys the scalar ODE ``m'' + m' + kappa_k m = g_k + h_k e^-tau``
(``m(0) = 0``, ``m'(0) = l_k(0)``, ``l = m + m'``; ``g = U^T (u - J_C c_C)``,
``h = -U^T (J x(0) - J_C c_C)``), solved in closed form through four
functions of (kappa, tau) (:func:`_mode_functions`). So each piece is integrated *exactly*,
at the cost of one 3 x 3 symmetric eigenproblem per piece and a few exponentials per step.
An explicit scheme must resolve the fastest mode (about ``1.2 / eps``) and loses its
order at every switch of the projection: on the closed-loop test sequence RK4 needed
``h = eps / 5`` (100 steps per 1 ms period, ~400 evaluations of (16)) to agree with this
integrator to 5e-7 rad/s, and ``eps / 20`` for 2e-8.

The switches are found by *conservative advancement*: the derivatives of the state obey
the same linear dynamics, and ``|x_F'|^2 + |lam'|^2`` cannot grow except through the
decaying clipped joints, which gives rigorous bounds on ``|lam'|`` and ``|lam''|`` over the
rest of the piece, hence on how far each ``w_j`` can move. Every step is as long as these
bounds prove that no ``w_j`` reaches a switching level; near a crossing the steps shrink
like Newton steps onto it (quadratic convergence), and in the common case (no switch in the
period) one step covers the whole period. A joint switches when ``w_j`` is beyond its level
by ``SWITCH_BAND_W`` (1e-10 rad/s, a hysteresis that rules out chattering); inside the band
the piece's linear model differs from ``P`` by at most that much. The result is exact up to
round-off and the band: halving ``step_s`` (a cap on the step length) changes ``x`` by
round-off only.

The compiled kernel loops over the arms, allocates only its scratch (a few small arrays
per call), and is deterministic (numba, ``fastmath`` off, sequential).
"""

from __future__ import annotations

import math
from ctypes import c_int
from dataclasses import dataclass

import daqp
import numpy as np
from numba import njit

from iiwa_coop.errors import ConfigError

SWITCH_BAND_W = 1e-10
"""rad/s: a joint switches once ``w_j`` is this far beyond its bound (hysteresis)."""

MAX_STEPS_PER_ARM = 20_000
"""Per arm and call of :meth:`ProjectionRNN.advance`; past it the piece is held (counted)."""

_KAPPA_SPLIT = 0.2  # below: real-eigenvalue formulas; above: cosine/sine formulas
_SERIES_ARG = 1e-6  # |(1/4 - kappa) tau^2| below which sinh(q tau)/q uses its series
_SHORT_STEP = 0.25  # tau max(1, sqrt(kappa)) below which the mode functions use Taylor series
_SERIES_TERMS = 18
_DAQP_OPTIMAL = (1, 2)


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
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 2 and _all_scalars(joint_min, joint_max, vel_min, vel_max):
        if not (joint_min < joint_max and vel_min < vel_max and 0.0 < alpha < math.inf):
            _check_bound_args(joint_min, joint_max, vel_min, vel_max, alpha)
        return _scalar_bounds(
            q, float(joint_min), float(joint_max), float(vel_min), float(vel_max), float(alpha)
        )
    _check_bound_args(joint_min, joint_max, vel_min, vel_max, alpha)
    lo = np.maximum(alpha * (np.subtract(joint_min, q)), vel_min)
    hi = np.minimum(alpha * (np.subtract(joint_max, q)), vel_max)
    return lo, hi


def _all_scalars(a: object, b: object, c: object, d: object) -> bool:
    num = float | int
    return isinstance(a, num) and isinstance(b, num) and isinstance(c, num) and isinstance(d, num)


def _check_bound_args(joint_min, joint_max, vel_min, vel_max, alpha) -> None:
    if not (math.isfinite(alpha) and alpha > 0.0):
        raise ConfigError("alpha", alpha, "a finite number > 0 (1/s)")
    if np.any(np.greater_equal(joint_min, joint_max)):
        raise ConfigError("joint_min", joint_min, "below joint_max elementwise")
    if np.any(np.greater_equal(vel_min, vel_max)):
        raise ConfigError("vel_min", vel_min, "below vel_max elementwise")


@njit(cache=True)
def _scalar_bounds(q, joint_min, joint_max, vel_min, vel_max, alpha):
    """(12c) for scalar limits, in one pass (the common case, every control period)."""
    lo = np.empty_like(q)
    hi = np.empty_like(q)
    scalar_bounds_into(q, joint_min, joint_max, vel_min, vel_max, alpha, lo, hi)
    return lo, hi


@njit(cache=True)
def scalar_bounds_into(q, joint_min, joint_max, vel_min, vel_max, alpha, lo, hi) -> None:
    """(12c) into ``lo``, ``hi`` for scalar limits already checked by
    :func:`velocity_bounds` (compiled: for callers inside a compiled kernel)."""
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            lo[i, j] = max(alpha * (joint_min - q[i, j]), vel_min)
            hi[i, j] = min(alpha * (joint_max - q[i, j]), vel_max)


@dataclass(frozen=True)
class ArmQPs:
    """The QPs (12) of all N arms for one control period, stacked.

    ``jac`` (N, n, m) translational Jacobians, m/rad; ``task_vel`` (N, n) the task velocities
    ``u_i = vhat_i - k e_i`` (10), m/s; ``lo``, ``hi`` (N, m) the bounds (12c), rad/s.
    """

    jac: np.ndarray
    task_vel: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        for name in ("jac", "task_vel", "lo", "hi"):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            object.__setattr__(self, name, arr)
        if self.jac.ndim != 3:
            raise ConfigError("ArmQPs.jac", self.jac.shape, "shape (N, n, m)")
        n_arms, n_task, n_joints = self.jac.shape
        for name, shape in (
            ("task_vel", (n_arms, n_task)),
            ("lo", (n_arms, n_joints)),
            ("hi", (n_arms, n_joints)),
        ):
            if getattr(self, name).shape != shape:
                raise ConfigError(f"ArmQPs.{name}", getattr(self, name).shape, f"shape {shape}")

    @classmethod
    def unchecked(
        cls, jac: np.ndarray, task_vel: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> ArmQPs:
        """The per-period constructor: takes C-contiguous float64 arrays of the shapes above
        as they are (no copies, no checks; :meth:`ProjectionRNN.advance` still checks the
        shapes, the finiteness and lo <= hi)."""
        qps = object.__new__(cls)
        for name, arr in (("jac", jac), ("task_vel", task_vel), ("lo", lo), ("hi", hi)):
            object.__setattr__(qps, name, arr)
        return qps


# ---------------------------------------------------------------------------------------
# Compiled kernel
# ---------------------------------------------------------------------------------------


@njit(cache=True)
def _sym_eig(a: np.ndarray, v: np.ndarray) -> None:
    """Cyclic Jacobi on the symmetric ``a`` (overwritten: its diagonal ends as the
    eigenvalues); ``v`` receives the orthonormal eigenvectors as columns."""
    n = a.shape[0]
    for r in range(n):
        for c in range(n):
            v[r, c] = 1.0 if r == c else 0.0
    for sweep in range(64):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if off == 0.0:
            return
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                app, aqq = a[p, p], a[q, q]
                small = 100.0 * abs(apq)
                if sweep > 3 and abs(app) + small == abs(app) and abs(aqq) + small == abs(aqq):
                    a[p, q] = 0.0
                    a[q, p] = 0.0
                    continue
                theta = (aqq - app) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                tau = s / (1.0 + c)
                a[p, p] = app - t * apq
                a[q, q] = aqq + t * apq
                a[p, q] = 0.0
                a[q, p] = 0.0
                for r in range(n):
                    if r != p and r != q:
                        g, h = a[r, p], a[r, q]
                        a[r, p] = g - s * (h + g * tau)
                        a[p, r] = a[r, p]
                        a[r, q] = h + s * (g - h * tau)
                        a[q, r] = a[r, q]
                for r in range(n):
                    g, h = v[r, p], v[r, q]
                    v[r, p] = g - s * (h + g * tau)
                    v[r, q] = h + s * (g - h * tau)


@njit(cache=True)
def _int_exp(mu: float, tau: float) -> float:
    """``int_0^tau e^(mu s) ds`` for real mu (tau at mu = 0)."""
    if mu == 0.0:
        return tau
    return math.expm1(mu * tau) / mu


@njit(cache=True)
def _damped_int_exp(nu: float, tau: float) -> float:
    """``e^-tau int_0^tau e^(nu s) ds`` for nu >= 0, without overflow at large tau."""
    if nu * tau < 1.0:
        return math.exp(-tau) * _int_exp(nu, tau)
    return (math.exp((nu - 1.0) * tau) - math.exp(-tau)) / nu


@njit(cache=True)
def _mode_series(kappa: float, tau: float) -> tuple[float, float, float, float]:
    """Taylor series in tau of :func:`_mode_functions`, for ``tau max(1, sqrt(kappa)) < 1/4``
    (the k-th terms fall like 4^-k / k!, so ``_SERIES_TERMS`` leave < 1e-25)."""
    a0, a1 = 0.0, 1.0  # G's coefficients a_k, a_{k+1}: a'' + a' + kappa a = 0
    b0, b1 = 0.0, 0.0  # H's coefficients: the same, forced by e^-tau
    forcing = 1.0  # (-1)^k / k!
    tp = tau  # tau^(k+1)
    g, gp, g1, h = tau, 1.0, 0.5 * tau * tau, 0.0
    for k in range(_SERIES_TERMS):
        den = (k + 2.0) * (k + 1.0)
        a2 = -((k + 1.0) * a1 + kappa * a0) / den
        b2 = (forcing - (k + 1.0) * b1 - kappa * b0) / den
        gp += (k + 2.0) * a2 * tp
        tp *= tau
        g += a2 * tp
        h += b2 * tp
        g1 += a2 * tp * tau / (k + 3.0)
        a0, a1, b0, b1 = a1, a2, b1, b2
        forcing *= -1.0 / (k + 1.0)
    return g, gp, g1, h


@njit(cache=True)
def _mode_functions(kappa: float, tau: float) -> tuple[float, float, float, float]:
    """Closed-form solution pieces of ``m'' + m' + kappa m = f`` (one mode of (16)).

    Returns ``G, G', G1, H``: G is the impulse response (``G(0) = 0``, ``G'(0) = 1``),
    ``G1 = int_0^tau G`` (response to a unit constant), ``H`` the response to ``e^-tau``,
    all with zero initial state. Roots ``mu = -1/2 +- q``, ``q^2 = 1/4 - kappa``. Each branch
    is free of cancellation where it is used: Taylor series in tau for short steps, real
    roots for small kappa (where 1/kappa forms would cancel), cosine/sine forms with a
    series for ``sinh(q tau)/q`` elsewhere.
    """
    if tau * max(1.0, math.sqrt(kappa)) < _SHORT_STEP:
        return _mode_series(kappa, tau)
    if kappa < _KAPPA_SPLIT:
        q = math.sqrt(0.25 - kappa)
        mu_slow = -kappa / (0.5 + q)  # -1/2 + q, computed without cancellation
        mu_fast = -0.5 - q
        inv_2q = 0.5 / q
        e_slow = math.exp(mu_slow * tau)
        g = -e_slow * math.expm1(-2.0 * q * tau) * inv_2q
        gp = (mu_slow * e_slow - mu_fast * math.exp(mu_fast * tau)) * inv_2q
        g1 = (_int_exp(mu_slow, tau) - _int_exp(mu_fast, tau)) * inv_2q
        h = (_damped_int_exp(0.5 + q, tau) - _damped_int_exp(kappa / (0.5 + q), tau)) * inv_2q
        return g, gp, g1, h
    qq = 0.25 - kappa
    arg = qq * tau * tau
    if abs(arg) < _SERIES_ARG:
        eh = math.exp(-0.5 * tau)
        e_cosh = eh * (1.0 + arg / 2.0 + arg * arg / 24.0)
        e_sinh = eh * tau * (1.0 + arg / 6.0 + arg * arg / 120.0)
    elif qq > 0.0:
        q = math.sqrt(qq)
        a, b = math.exp((q - 0.5) * tau), math.exp(-(q + 0.5) * tau)
        e_cosh = 0.5 * (a + b)
        e_sinh = 0.5 * (a - b) / q
    else:
        om = math.sqrt(-qq)
        eh = math.exp(-0.5 * tau)
        e_cosh = eh * math.cos(om * tau)
        e_sinh = eh * math.sin(om * tau) / om
    g = e_sinh
    gp = e_cosh - 0.5 * e_sinh
    g1 = (1.0 - g - gp) / kappa
    h = (math.exp(-tau) - gp) / kappa
    return g, gp, g1, h


@njit(cache=True)
def _safe_step(d: float, dd: float, c1: float, c2: float) -> float:
    """Longest step over which ``D(s) >= 0`` is proven, given ``D(0) = d >= 0``,
    ``D'(0) = dd``, ``|D'| <= c1`` and ``|D''| <= c2``."""
    s_lin = d / c1 if c1 > 0.0 else math.inf
    if c2 > 0.0:
        root = math.sqrt(dd * dd + 2.0 * c2 * d)
        s_quad = (dd + root) / c2 if dd >= 0.0 else 2.0 * d / (root - dd)
    else:
        s_quad = math.inf if dd >= 0.0 else d / (-dd)
    return max(s_lin, s_quad)


@njit(cache=True)
def _classify(w: float, lo: float, hi: float) -> int:
    if w < lo:
        return -1
    if w > hi:
        return 1
    return 0


@njit(cache=True)
def check_inputs(jac, u, lo, hi, x, lam) -> int:
    """0 if fine; i + 1 if arm i has lo > hi; -(i + 1) if arm i has a non-finite entry."""
    n_arms, n_task, n_joints = jac.shape
    for i in range(n_arms):
        total = 0.0
        for r in range(n_task):
            total += u[i, r] + lam[i, r]
            for j in range(n_joints):
                total += jac[i, r, j]
        for j in range(n_joints):
            total += lo[i, j] + hi[i, j] + x[i, j]
            if lo[i, j] > hi[i, j]:
                return i + 1
        if not math.isfinite(total):
            return -(i + 1)
    return 0


@njit(cache=True)
def _advance_arm(jac, u, lo, hi, x, lam, tau_total, tau_cap, band, mode, kmat, umat, vec):
    """Integrate (16) for one arm over ``tau_total`` (units of eps), exactly per piece.

    Returns ``(steps, held)``; ``held`` is 1 if ``MAX_STEPS_PER_ARM`` was reached and the
    rest of the interval was integrated without looking for switches.
    """
    n_task, n_joints = jac.shape
    stop = 0.5 * band
    # vec rows: 0 w, 1 w', 2 |J_j|, 3 J^T U (n columns), then n-length scratch rows
    w, wd, colnorm = vec[0], vec[1], vec[2]
    jtu = vec[3 : 3 + n_joints, :n_task]
    base = 3 + n_joints
    kap, jcc, gvec, jx, lamd, jcxd, mvec, lvec = (
        vec[base, :n_task],
        vec[base + 1, :n_task],
        vec[base + 2, :n_task],
        vec[base + 3, :n_task],
        vec[base + 4, :n_task],
        vec[base + 5, :n_task],
        vec[base + 6, :n_task],
        vec[base + 7, :n_task],
    )
    for j in range(n_joints):
        wj, cn = 0.0, 0.0
        for r in range(n_task):
            wj += jac[r, j] * lam[r]
            cn += jac[r, j] * jac[r, j]
        colnorm[j] = math.sqrt(cn)
        mode[j] = _classify(wj, lo[j], hi[j])
    tau_left = tau_total
    steps = 0
    held = 0
    while tau_left > 0.0:
        # --- a new piece: the active set is `mode` ---
        for r in range(n_task):
            jcc[r] = 0.0
            for c in range(n_task):
                kmat[r, c] = 0.0
        for j in range(n_joints):
            if mode[j] == 0:
                for r in range(n_task):
                    for c in range(n_task):
                        kmat[r, c] += jac[r, j] * jac[c, j]
            else:
                cj = lo[j] if mode[j] < 0 else hi[j]
                for r in range(n_task):
                    jcc[r] += jac[r, j] * cj
        _sym_eig(kmat, umat)
        kap_max = 0.0
        for k in range(n_task):
            kap[k] = max(kmat[k, k], 0.0)
            kap_max = max(kap_max, kap[k])
        sq_kap_max = math.sqrt(kap_max)
        for k in range(n_task):
            gk = 0.0
            for r in range(n_task):
                gk += umat[r, k] * (u[r] - jcc[r])
            gvec[k] = gk
            for j in range(n_joints):
                acc = 0.0
                for r in range(n_task):
                    acc += jac[r, j] * umat[r, k]
                jtu[j, k] = acc
        switched = False
        while tau_left > 0.0 and not switched:
            # --- derivatives at the current state, and bounds over the rest of the piece ---
            lam_d2 = 0.0
            for r in range(n_task):
                acc = 0.0
                for j in range(n_joints):
                    acc += jac[r, j] * x[j]
                jx[r] = acc
                lamd[r] = u[r] - acc
                lam_d2 += lamd[r] * lamd[r]
                jcxd[r] = 0.0
            xf_d2 = 0.0
            for j in range(n_joints):
                wj, wdj = 0.0, 0.0
                for r in range(n_task):
                    wj += jac[r, j] * lam[r]
                    wdj += jac[r, j] * lamd[r]
                w[j], wd[j] = wj, wdj
                if mode[j] == 0:
                    xdj = wj - x[j]
                    xf_d2 += xdj * xdj
                else:
                    xdj = (lo[j] if mode[j] < 0 else hi[j]) - x[j]
                    for r in range(n_task):
                        jcxd[r] += jac[r, j] * xdj
            forcing = 0.0
            for r in range(n_task):
                forcing += jcxd[r] * jcxd[r]
            forcing = math.sqrt(forcing)
            b1 = math.sqrt(lam_d2 + xf_d2) + forcing  # >= |lam'| on the rest of the piece
            b2 = sq_kap_max * b1 + forcing  # >= |lam''|
            s = min(tau_left, tau_cap)
            if steps >= MAX_STEPS_PER_ARM:
                held = 1
            else:
                for j in range(n_joints):
                    c1, c2 = colnorm[j] * b1, colnorm[j] * b2
                    if mode[j] == 0:
                        d_lo, d_hi = w[j] - lo[j] + band, hi[j] - w[j] + band
                        if d_lo <= stop or d_hi <= stop:
                            mode[j] = _classify(w[j], lo[j], hi[j])
                            switched = True
                        else:
                            s = min(s, _safe_step(d_lo - 0.5 * stop, wd[j], c1, c2))
                            s = min(s, _safe_step(d_hi - 0.5 * stop, -wd[j], c1, c2))
                    else:
                        sign = -1.0 if mode[j] < 0 else 1.0
                        d = sign * (w[j] - (lo[j] if mode[j] < 0 else hi[j])) + band
                        if d <= stop:
                            mode[j] = _classify(w[j], lo[j], hi[j])
                            switched = True
                        else:
                            s = min(s, _safe_step(d - 0.5 * stop, sign * wd[j], c1, c2))
                if switched:
                    break
            # --- exact step of length s within the piece ---
            for k in range(n_task):
                l0, hk = 0.0, 0.0
                for r in range(n_task):
                    l0 += umat[r, k] * lam[r]
                    hk -= umat[r, k] * (jx[r] - jcc[r])
                g, gp, g1, h = _mode_functions(kap[k], s)
                mvec[k] = l0 * g + gvec[k] * g1 + hk * h
                lvec[k] = l0 * (g + gp) + gvec[k] * (g + g1) + hk * g
            for r in range(n_task):
                acc = 0.0
                for k in range(n_task):
                    acc += umat[r, k] * lvec[k]
                lam[r] = acc
            decay = math.exp(-s)
            for j in range(n_joints):
                if mode[j] == 0:
                    acc = 0.0
                    for k in range(n_task):
                        acc += jtu[j, k] * mvec[k]
                    x[j] = decay * x[j] + acc
                else:
                    cj = lo[j] if mode[j] < 0 else hi[j]
                    x[j] = cj + (x[j] - cj) * decay
            tau_left -= s
            steps += 1
    return steps, held


@njit(cache=True)
def advance_all(jac, u, lo, hi, x, lam, tau_total, tau_cap, steps):
    """Integrate (16) for every arm (inputs checked by :func:`check_inputs`); returns the
    number of arms that hit the step cap, ``steps`` (N,) receives the steps per arm
    (compiled: :meth:`ProjectionRNN.advance` and the controller's kernel)."""
    n_task, n_joints = jac.shape[1], jac.shape[2]
    mode = np.zeros(n_joints, dtype=np.int64)
    kmat = np.zeros((n_task, n_task))
    umat = np.zeros((n_task, n_task))
    vec = np.zeros((3 + n_joints + 8, max(n_joints, n_task)))
    held_arms = 0
    for i in range(jac.shape[0]):
        n_steps, held = _advance_arm(
            jac[i],
            u[i],
            lo[i],
            hi[i],
            x[i],
            lam[i],
            tau_total,
            tau_cap,
            SWITCH_BAND_W,
            mode,
            kmat,
            umat,
            vec,
        )
        steps[i] = n_steps
        held_arms += held
    return held_arms


# ---------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------


class ProjectionRNN:
    """The recurrent network (16) with the corrected sign (NOTES.md, erratum 1), for N arms.

    ``eps x' = -x + P_[lo,hi](J^T lam)``, ``eps lam' = u - J x``: the projection network of
    the variational inequality (29)-(30), whose equilibria are the KKT points of (12). The
    state persists between calls (continuous time across control periods).

    Each call integrates (16) with the QP held, piecewise exactly (see the module
    docstring). ``step_s``, if given, caps the length of one exact step; it changes the
    result only at round-off level, and exists to check that claim.

    Where the bounds make ``u`` unreachable (see :func:`infeasible_arms`), (16) has no
    equilibrium: x is pushed onto the box's boundary and lam winds up (grows without bound)
    until u is reachable again.

    After a call, ``steps`` (N,) holds the number of exact steps each arm took, and
    ``held_arms`` the number of arms that reached ``MAX_STEPS_PER_ARM`` (0 in every case
    measured)."""

    def __init__(
        self,
        n_arms: int,
        eps: float,
        step_s: float | None = None,
        n_joints: int = 7,
        n_task: int = 3,
    ) -> None:
        if not (isinstance(n_arms, int | np.integer) and n_arms >= 1):
            raise ConfigError("n_arms", n_arms, "an integer >= 1")
        if not (math.isfinite(eps) and eps > 0.0):
            raise ConfigError("eps", eps, "a finite number > 0 (s)")
        if step_s is not None and not (math.isfinite(step_s) and step_s > 0.0):
            raise ConfigError("rnn_step", step_s, "None or a finite number > 0 (s)")
        if not (isinstance(n_task, int | np.integer) and 1 <= n_task <= n_joints):
            raise ConfigError("n_task", n_task, f"an integer in [1, n_joints = {n_joints}]")
        self.n_arms, self.eps, self.step_s = int(n_arms), float(eps), step_s
        self.n_joints, self.n_task = int(n_joints), int(n_task)
        self.x = np.zeros((self.n_arms, self.n_joints))
        self.lam = np.zeros((self.n_arms, self.n_task))
        self.steps = np.zeros(self.n_arms, dtype=np.int64)
        self.held_arms = 0
        self.tau_cap = math.inf if step_s is None else step_s / eps  # step cap, units of eps

    def advance(self, qps: ArmQPs, duration_s: float) -> np.ndarray:
        """Integrate (16) over ``duration_s`` with the QPs (12) held; returns ``self.x``
        (the live state: copy it to keep it)."""
        tau_total = self.check_call(qps.jac.shape, duration_s)
        args = (qps.jac, qps.task_vel, qps.lo, qps.hi, self.x, self.lam)
        status = check_inputs(*args)
        held_arms = 0 if status else advance_all(*args, tau_total, self.tau_cap, self.steps)
        self.finish(status, held_arms, qps.lo, qps.hi)
        return self.x

    def check_call(self, jac_shape: tuple[int, ...], duration_s: float) -> float:
        """Check a call's shapes and duration; returns the duration in units of eps."""
        if jac_shape != (self.n_arms, self.n_task, self.n_joints):
            raise ConfigError(
                "ArmQPs.jac", jac_shape, f"shape {(self.n_arms, self.n_task, self.n_joints)}"
            )
        if not duration_s >= 0.0:
            raise ConfigError("duration_s", duration_s, "a number >= 0 (s)")
        return duration_s / self.eps

    def finish(self, status: int, held_arms: int, lo: np.ndarray, hi: np.ndarray) -> None:
        """Take the results of :func:`check_inputs` and :func:`advance_all` (ConfigError
        for bad input)."""
        if status > 0:
            i = status - 1
            raise ConfigError(
                "ArmQPs.lo", lo[i].tolist(), f"<= ArmQPs.hi = {hi[i].tolist()} (arm {i})"
            )
        if status < 0:
            raise ConfigError("ArmQPs", f"arm {-status - 1}", "finite entries and state")
        self.held_arms = held_arms

    def reset(self, x: np.ndarray | None = None, lam: np.ndarray | None = None) -> None:
        """Set the state (zeros where not given)."""
        self.x[:] = 0.0 if x is None else x
        self.lam[:] = 0.0 if lam is None else lam


# ---------------------------------------------------------------------------------------
# Residuals and the exact reference
# ---------------------------------------------------------------------------------------


def equality_residual(qps: ArmQPs, x: np.ndarray) -> np.ndarray:
    """(N,) ``|J_i x_i - u_i|`` (12a), m/s."""
    residual = np.empty(qps.jac.shape[0])
    _residuals(qps.jac, qps.task_vel, qps.lo, qps.hi, np.asarray(x, np.float64), residual)
    return residual


@njit(cache=True)
def _residuals(jac, u, lo, hi, x, residual) -> np.ndarray:
    """Fills ``residual`` with ``|J x - u|`` per arm; returns how far x leaves its box."""
    n_arms, n_task, n_joints = jac.shape
    outside = np.zeros(n_arms)
    for i in range(n_arms):
        total = 0.0
        for r in range(n_task):
            acc = -u[i, r]
            for j in range(n_joints):
                acc += jac[i, r, j] * x[i, j]
            total += acc * acc
        residual[i] = math.sqrt(total)
        for j in range(n_joints):
            outside[i] = max(outside[i], lo[i, j] - x[i, j], x[i, j] - hi[i, j])
    return outside


def solve_exact(
    jac: np.ndarray, task_vel: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """One arm's QP (12) solved by daqp (dual active set, exact to round-off).

    Returns ``x*`` and ``lam*``, the equality multiplier in the RNN's convention
    (``x* = P_[lo,hi](J^T lam*)``, the equilibrium of (16)); ``(None, None)`` if the bounds
    make ``J x = u`` unreachable.
    """
    jac = np.asarray(jac, dtype=np.float64)
    n_task, n_joints = jac.shape
    upper = np.concatenate([hi, task_vel]).astype(np.float64)
    lower = np.concatenate([lo, task_vel]).astype(np.float64)
    sense = np.zeros(n_joints + n_task, dtype=c_int)
    sense[n_joints:] = 5  # equality rows
    x, _, exitflag, info = daqp.solve(
        np.eye(n_joints), np.zeros(n_joints), jac, upper, lower, sense
    )
    if exitflag not in _DAQP_OPTIMAL:
        return None, None
    # daqp's Lagrangian adds +y^T (J x - u): the RNN's lam is -y.
    return np.array(x), -np.array(info["lam"][n_joints:])


def kkt_residuals(
    jac: np.ndarray,
    task_vel: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    lam: np.ndarray,
) -> dict[str, float]:
    """KKT residuals of (12) at ``(x, lam)`` for one arm (infinity norms).

    - ``equality``: ``|J x - u|``; ``bound``: how far x leaves [lo, hi]; ``primal``: the larger.
    - ``dual``: ``|x - P_[lo,hi](J^T lam)|``, the fixed-point form of stationarity.
    - ``complementarity``: with the bound multipliers ``z = J^T lam - x`` split into its
      upper (z > 0) and lower (z < 0) parts, ``max_j |z_j| * (distance of x_j to that bound)``.
    """
    jac, x, lam = np.asarray(jac), np.asarray(x), np.asarray(lam)
    lo, hi = np.asarray(lo), np.asarray(hi)
    equality = float(np.max(np.abs(jac @ x - task_vel)))
    bound = float(max(np.max(lo - x), np.max(x - hi), 0.0))
    w = jac.T @ lam
    z = w - x
    slack = np.where(z > 0.0, np.abs(hi - x), np.abs(x - lo))
    return {
        "primal": max(equality, bound),
        "equality": equality,
        "bound": bound,
        "dual": float(np.max(np.abs(x - np.clip(w, lo, hi)))),
        "complementarity": float(np.max(np.abs(z) * slack)),
    }


def infeasible_arms(qps: ArmQPs, x: np.ndarray, residual_tol: float = 1e-6) -> np.ndarray:
    """(N,) bool: arm i's bounds make ``J_i x = u_i`` unreachable (12 has no solution).

    Cheap on the common path, with a certificate of feasibility per arm: ``x`` itself if
    it is in the box and meets (12b) to ``residual_tol``, else its least-norm correction
    ``x + J^T (J J^T)^-1 (u - J x)``, which meets (12b) exactly, if that is in the box.
    Only arms with neither (near or at infeasibility) are checked exactly (daqp).
    """
    return qp_checks(qps, x, residual_tol)[1]


def qp_checks(
    qps: ArmQPs, x: np.ndarray, residual_tol: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`equality_residual` and :func:`infeasible_arms` of the same ``x``, in one pass
    (the per-period path): ``(residual, infeasible)``."""
    x = np.asarray(x, np.float64)
    n_arms = qps.jac.shape[0]
    residual, flags = np.empty(n_arms), np.empty(n_arms, dtype=np.bool_)
    if certify(qps.jac, qps.task_vel, qps.lo, qps.hi, x, residual_tol, residual, flags):
        check_unsure(qps, flags)
    return residual, flags


def check_unsure(qps: ArmQPs, flags: np.ndarray) -> None:
    """Decide the arms that :func:`certify` left unsure exactly (daqp), in place:
    ``flags`` (N,) bool becomes :func:`infeasible_arms`."""
    for i in np.flatnonzero(flags):
        x_i, _ = solve_exact(qps.jac[i], qps.task_vel[i], qps.lo[i], qps.hi[i])
        flags[i] = x_i is None


@njit(cache=True)
def certify(jac, u, lo, hi, x, tol, residual, unsure) -> int:
    """Fills ``residual`` (12a) and ``unsure``: neither ``x`` nor its least-norm correction
    ``x + J^T (J J^T)^-1 (u - J x)`` is a feasible point of (12) to ``tol``. Returns the
    number of unsure arms (compiled: :func:`qp_checks` and the controller's kernel)."""
    n_arms, n_task, n_joints = jac.shape
    outside = _residuals(jac, u, lo, hi, x, residual)
    gram = np.empty((n_task, n_task))
    step = np.empty(n_task)
    n_unsure = 0
    for i in range(n_arms):
        unsure[i] = not (residual[i] <= tol and outside[i] <= tol)
        if not unsure[i]:
            continue
        for r in range(n_task):
            acc = u[i, r]
            for j in range(n_joints):
                acc -= jac[i, r, j] * x[i, j]
            step[r] = acc
            for c in range(n_task):
                acc = 0.0
                for j in range(n_joints):
                    acc += jac[i, r, j] * jac[i, c, j]
                gram[r, c] = acc
        if not _solve_in_place(gram, step):
            continue  # a singular J: leave the decision to the exact check
        in_box = True
        for j in range(n_joints):
            corrected = x[i, j]
            for r in range(n_task):
                corrected += jac[i, r, j] * step[r]
            in_box = in_box and lo[i, j] - tol <= corrected <= hi[i, j] + tol
        unsure[i] = not in_box
    for i in range(n_arms):
        n_unsure += unsure[i]
    return n_unsure


@njit(cache=True)
def _solve_in_place(a, b) -> bool:
    """Gaussian elimination with partial pivoting: b <- a^-1 b (a is overwritten); False
    if a is singular (a zero pivot)."""
    n = b.size
    for k in range(n):
        p = k
        for r in range(k + 1, n):
            if abs(a[r, k]) > abs(a[p, k]):
                p = r
        if a[p, k] == 0.0:
            return False
        if p != k:
            for c in range(n):
                a[k, c], a[p, c] = a[p, c], a[k, c]
            b[k], b[p] = b[p], b[k]
        for r in range(k + 1, n):
            f = a[r, k] / a[k, k]
            for c in range(k, n):
                a[r, c] -= f * a[k, c]
            b[r] -= f * b[k]
    for k in range(n - 1, -1, -1):
        acc = b[k]
        for c in range(k + 1, n):
            acc -= a[k, c] * b[c]
        b[k] = acc / a[k, k]
    return True
