"""The projection recurrent neural network (16) that solves the per-arm QP (12)
(:mod:`iiwa_coop.control.qp`: the QP as data, its bounds, the exact solver and the residuals).

The network (16), with the sign corrected (docs/paper.md, erratum 1), is::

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
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from iiwa_coop.control.qp import ArmQPs
from iiwa_coop.errors import ConfigError

SWITCH_BAND_W = 1e-10
"""rad/s: a joint switches once ``w_j`` is this far beyond its bound (hysteresis)."""

MAX_STEPS_PER_ARM = 20_000
"""Per arm and call of :meth:`ProjectionRNN.advance`; past it the piece is held (counted)."""

_KAPPA_SPLIT = 0.2  # below: real-eigenvalue formulas; above: cosine/sine formulas
_SERIES_ARG = 1e-6  # |(1/4 - kappa) tau^2| below which sinh(q tau)/q uses its series
_SHORT_STEP = 0.25  # tau max(1, sqrt(kappa)) below which the mode functions use Taylor series
_SERIES_TERMS = 18


class Scratch(NamedTuple):
    """One arm's working arrays in :func:`_advance_arm` (reused from arm to arm)."""

    mode: np.ndarray  # (m,) -1, 0, 1: joint clipped at lo, free, clipped at hi
    kmat: np.ndarray  # (n, n) K = J_F J_F^T (warm: B^T K B), overwritten by the eigenvalues
    umat: np.ndarray  # (n, n) K's eigenvectors U
    w: np.ndarray  # (m,) J^T lam
    wd: np.ndarray  # (m,) its derivative
    colnorm: np.ndarray  # (m,) |J_j|
    jtb: np.ndarray  # (m, n) J_F^T B, the warm-started eigenproblem's (_sym_eig_warm)
    kappa: np.ndarray  # (n,) the modes' eigenvalues
    jcc: np.ndarray  # (n,) J_C c_C
    g: np.ndarray  # (n,) U^T (u - J_C c_C)
    jx: np.ndarray  # (n,) J x
    lam_dot: np.ndarray  # (n,) lam'
    jcx_dot: np.ndarray  # (n,) J_C x_C'
    m: np.ndarray  # (n,) the modes m_k
    um: np.ndarray  # (n,) U m, so that x_F moves by J_F^T U m
    ell: np.ndarray  # (n,) the modes l_k = m_k + m_k'


# ---------------------------------------------------------------------------------------
# Compiled kernel
# ---------------------------------------------------------------------------------------


_TINY_ANGLE_THETA = 134217728.0  # 2^27
_SMALL_ANGLE_THETA = 1e4  # series for the rotation of nearly diagonal 2 x 2 blocks
_ULP_SQUARED = 2.0**-104  # warm Jacobi's stop: sum_{p<q} a_pq^2 <= this * sum_p a_pp^2


@njit(cache=True, inline="always")
def _jacobi_rotate(a: np.ndarray, v: np.ndarray, p: int, q: int, series: bool = False) -> None:
    """One Jacobi rotation of the symmetric ``a`` (n, n) that zeroes ``a[p, q]`` (nonzero),
    accumulated into the eigenvector columns ``v`` (Rutishauser's form, ``theta = (a_qq -
    a_pp) / (2 a_pq)``, ``t = tan``).

    For ``|theta| > 2^27`` (the last sweeps' tiny angles) ``theta^2 + 1`` rounds to
    ``theta^2`` and ``t^2 + 1`` to 1, so ``t = 1 / (2 theta)``, ``cos = 1`` give the closed
    form's bits without its two square roots. With ``series`` (the warm-started sweeps,
    whose blocks are nearly diagonal), for ``|theta| > 1e4`` the closed forms are replaced
    by their series in ``x = 1 / (2 theta)`` (``|x| < 5e-5``): ``t = x - x^3``, ``sin = t
    (1 - t^2 / 2)``, ``sin / (1 + cos) = t (1/2 - t^2 / 8)``, whose next terms are below
    1e-17 relative: the same rotation to round-off, without square roots or divisions."""
    n = a.shape[0]
    app, aqq, apq = a[p, p], a[q, q], a[p, q]
    theta = (aqq - app) / (2.0 * apq)
    t: float
    sin_t: float
    tau: float
    if abs(theta) > _TINY_ANGLE_THETA:
        t = 0.5 / theta
        sin_t, tau = t, 0.5 * t
    elif series and abs(theta) > _SMALL_ANGLE_THETA:
        x = 0.5 / theta
        t = x * (1.0 - x * x)
        t2 = t * t
        sin_t = t * (1.0 - 0.5 * t2)
        tau = t * (0.5 - 0.125 * t2)
    else:
        t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
        if theta < 0.0:
            t = -t
        cos_t = 1.0 / math.sqrt(t * t + 1.0)
        sin_t = t * cos_t
        tau = sin_t / (1.0 + cos_t)
    a[p, p] = app - t * apq
    a[q, q] = aqq + t * apq
    a[p, q] = 0.0
    a[q, p] = 0.0
    for r in range(n):
        if r != p and r != q:
            g, h = a[r, p], a[r, q]
            a[r, p] = g - sin_t * (h + g * tau)
            a[p, r] = a[r, p]
            a[r, q] = h + sin_t * (g - h * tau)
            a[q, r] = a[r, q]
    for r in range(n):
        g, h = v[r, p], v[r, q]
        v[r, p] = g - sin_t * (h + g * tau)
        v[r, q] = h + sin_t * (g - h * tau)


@njit(cache=True)
def _sym_eig(a: np.ndarray, v: np.ndarray) -> None:
    """Cyclic Jacobi on the symmetric ``a`` (overwritten: its diagonal ends as the
    eigenvalues); ``v`` receives the orthonormal eigenvectors as columns."""
    n = a.shape[0]
    for r in range(n):
        for col in range(n):
            v[r, col] = 1.0 if r == col else 0.0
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
                _jacobi_rotate(a, v, p, q)


@njit(cache=True)
def _sym_eig_warm(jac, mode, basis, jtb, a, v):
    """The eigenproblem of ``K = J_F J_F^T`` (the columns of ``jac`` (n, m) whose ``mode``
    is 0, free) started from the orthonormal ``basis`` (n, n), the previous piece's
    eigenvectors (updated to this piece's on return): cyclic Jacobi on ``B^T K B``, formed
    as ``(J_F^T B)^T (J_F^T B)`` in the scratch ``jtb`` (m, n), which is nearly diagonal
    when K moved little. It stops once the upper off-diagonal entries' norm is below one
    ulp of the diagonal's (squared: ``2^-104`` of it), round-off for the eigenvalues and,
    for the eigenvectors, round-off over the gaps. ``a`` (n, n) ends with the eigenvalues
    on its diagonal, ``v = basis`` the eigenvectors. The basis stays orthonormal to
    round-off per call, which adds up from piece to piece like a random walk (docs/pose.md).
    Used for task dimensions above 3 (``controller.task: pose``), where a cold start costs
    about twice the sweeps."""
    n, n_joints = jac.shape
    for j in range(n_joints):
        if mode[j] == 0:
            for c in range(n):
                acc = 0.0
                for k in range(n):
                    acc += jac[k, j] * basis[k, c]
                jtb[j, c] = acc
    for r in range(n):
        for c in range(r, n):
            acc = 0.0
            for j in range(n_joints):
                if mode[j] == 0:
                    acc += jtb[j, r] * jtb[j, c]
            a[r, c] = acc
            a[c, r] = acc
    for r in range(n):
        for c in range(n):
            v[r, c] = basis[r, c]
    for _ in range(64):
        off, diag = 0.0, 0.0
        for p in range(n):
            diag += a[p, p] * a[p, p]
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if off <= _ULP_SQUARED * diag:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                _jacobi_rotate(a, v, p, q, True)
    for r in range(n):
        for c in range(n):
            basis[r, c] = v[r, c]


@njit(cache=True)
def _free_gram_into(jac, mode, out):
    """``out`` (n, n) = ``J_F J_F^T``, the columns of ``jac`` (n, m) whose ``mode`` is 0."""
    n_task, n_joints = jac.shape
    for r in range(n_task):
        for c in range(n_task):
            out[r, c] = 0.0
    for j in range(n_joints):
        if mode[j] == 0:
            for r in range(n_task):
                for c in range(n_task):
                    out[r, c] += jac[r, j] * jac[c, j]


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
def check_inputs(jac, u, lo, hi, x, lam):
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
def _advance_arm(jac, u, lo, hi, x, lam, tau_total, tau_cap, band, sc, basis):
    """Integrate (16) for one arm over ``tau_total`` (units of eps), exactly per piece,
    in the scratch ``sc`` (:class:`Scratch`). ``basis`` (n, n): the arm's eigenvectors of
    its last piece, for the warm-started eigenproblem (:func:`_sym_eig_warm`); None for
    the cold start (:func:`_sym_eig`).

    Returns ``(steps, held)``; ``held`` is 1 if ``MAX_STEPS_PER_ARM`` was reached and the
    rest of the interval was integrated without looking for switches.
    """
    n_task, n_joints = jac.shape
    stop = 0.5 * band
    mode, kmat, umat, w, wd, colnorm, jtb = (
        sc.mode, sc.kmat, sc.umat, sc.w, sc.wd, sc.colnorm, sc.jtb
    )  # fmt: skip
    kap, jcc, gvec, jx, lamd, jcxd, mvec, um, lvec = (
        sc.kappa, sc.jcc, sc.g, sc.jx, sc.lam_dot, sc.jcx_dot, sc.m, sc.um, sc.ell
    )  # fmt: skip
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
        for j in range(n_joints):
            if mode[j] != 0:
                cj = lo[j] if mode[j] < 0 else hi[j]
                for r in range(n_task):
                    jcc[r] += jac[r, j] * cj
        if basis is None:  # None: compiled without the warm start (numba prunes it)
            _free_gram_into(jac, mode, kmat)
            _sym_eig(kmat, umat)
        else:
            _sym_eig_warm(jac, mode, basis, jtb, kmat, umat)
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
                acc, acc_m = 0.0, 0.0
                for k in range(n_task):
                    acc += umat[r, k] * lvec[k]
                    acc_m += umat[r, k] * mvec[k]
                lam[r] = acc
                um[r] = acc_m
            decay = math.exp(-s)
            for j in range(n_joints):
                if mode[j] == 0:
                    acc = 0.0
                    for r in range(n_task):
                        acc += jac[r, j] * um[r]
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
    return advance_all_warm(jac, u, lo, hi, x, lam, tau_total, tau_cap, steps, None)


@njit(cache=True)
def advance_all_warm(jac, u, lo, hi, x, lam, tau_total, tau_cap, steps, basis):
    """:func:`advance_all` with each arm's eigenproblems warm-started from ``basis[i]``
    (N, n, n), updated in place; a None ``basis`` is the cold start."""
    scratch = _new_scratch(jac.shape[1], jac.shape[2])
    held_arms = 0
    for i in range(jac.shape[0]):
        args = (jac[i], u[i], lo[i], hi[i], x[i], lam[i], tau_total, tau_cap, SWITCH_BAND_W)
        if basis is None:  # None: compiled without the warm start (numba prunes it)
            n_steps, held = _advance_arm(*args, scratch, None)
        else:
            n_steps, held = _advance_arm(*args, scratch, basis[i])
        steps[i] = n_steps
        held_arms += held
    return held_arms


@njit(cache=True)
def _new_scratch(n_task, n_joints):
    return Scratch(
        np.zeros(n_joints, dtype=np.int64),
        np.zeros((n_task, n_task)),
        np.zeros((n_task, n_task)),
        np.zeros(n_joints),
        np.zeros(n_joints),
        np.zeros(n_joints),
        np.zeros((n_joints, n_task)),
        np.zeros(n_task),
        np.zeros(n_task),
        np.zeros(n_task),
        np.zeros(n_task),
        np.zeros(n_task),
        np.zeros(n_task),
        np.zeros(n_task),
        np.zeros(n_task),
        np.zeros(n_task),
    )


SLACK_BOUND = 1e12
"""The slack joints' bounds in the least-squares form: never reached (``|s| = |u - J x| /
sigma`` at the equilibrium), finite so that every input stays finite."""


@njit(cache=True)
def advance_resolved(
    jac, u, lo, hi, x, lam, linear, slack, least_squares, sigma, tau_total, tau_cap, steps
):
    """Integrate the network for every arm with the objective ``|x|^2 / 2 + c^T x``
    (``linear`` (N, m) holds c) and, for the arms flagged in ``least_squares`` (N,), the
    least-squares form with the slack ``s`` (``slack`` (N, n), zeroed for the others).

    Both reduce to (16) itself, so :func:`_advance_arm` integrates them exactly:

    - the linear term is a shift, ``x~ = x + c``: ``eps x~' = -x~ + P_[lo+c, hi+c](J^T lam)``,
      ``eps lam' = (u + J c) - J x~``, which is (16) on the shifted QP and, in x, is
      ``eps x' = -x + P_[lo,hi](J^T lam - c)``;
    - the least-squares form is (16) on the augmented QP with ``J~ = [J, sigma I]`` and the
      slack unbounded: ``eps s' = -s + sigma lam``, ``eps lam' = u - J x - sigma s``.

    Returns the number of arms that hit the step cap (as :func:`advance_all`)."""
    n_arms, n_task, n_joints = jac.shape
    n_aug = n_joints + n_task
    plain, augmented = _new_scratch(n_task, n_joints), _new_scratch(n_task, n_aug)
    jac_s, u_s = np.empty((n_task, n_joints)), np.empty(n_task)
    lo_s, hi_s, x_s = np.empty(n_joints), np.empty(n_joints), np.empty(n_joints)
    jac_a, lo_a, hi_a, x_a = (
        np.zeros((n_task, n_aug)), np.empty(n_aug), np.empty(n_aug), np.empty(n_aug)
    )  # fmt: skip
    held_arms = 0
    for i in range(n_arms):
        for r in range(n_task):
            acc = u[i, r]
            for j in range(n_joints):
                acc += jac[i, r, j] * linear[i, j]
            u_s[r] = acc
        for j in range(n_joints):
            c = linear[i, j]
            lo_s[j], hi_s[j], x_s[j] = lo[i, j] + c, hi[i, j] + c, x[i, j] + c
        if least_squares[i]:
            for r in range(n_task):
                for j in range(n_joints):
                    jac_a[r, j] = jac[i, r, j]
                jac_a[r, n_joints + r] = sigma
                lo_a[n_joints + r], hi_a[n_joints + r] = -SLACK_BOUND, SLACK_BOUND
                x_a[n_joints + r] = slack[i, r]
            lo_a[:n_joints], hi_a[:n_joints], x_a[:n_joints] = lo_s, hi_s, x_s
            n_steps, held = _advance_arm(
                jac_a, u_s, lo_a, hi_a, x_a, lam[i], tau_total, tau_cap, SWITCH_BAND_W,
                augmented, None,
            )  # fmt: skip
            x_s[:] = x_a[:n_joints]
            slack[i, :] = x_a[n_joints:]
        else:
            for r in range(n_task):
                slack[i, r] = 0.0
                for j in range(n_joints):
                    jac_s[r, j] = jac[i, r, j]
            n_steps, held = _advance_arm(
                jac_s, u_s, lo_s, hi_s, x_s, lam[i], tau_total, tau_cap, SWITCH_BAND_W, plain,
                None,
            )  # fmt: skip
        for j in range(n_joints):
            x[i, j] = x_s[j] - linear[i, j]
        steps[i] = n_steps
        held_arms += held
    return held_arms


# ---------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------


REDUNDANCY = ("min_norm", "centring")
INFEASIBLE = ("paper", "least_squares")


@dataclass(frozen=True)
class Resolution:
    """How the network resolves the redundancy and an infeasible QP (docs/redundancy.md).

    - ``redundancy``: ``min_norm``, the paper's ``|x|^2 / 2`` (12); ``centring``,
      ``|x|^2 / 2 + c^T x`` with ``c = centring_gain (q - q_mid) / (range / 2)^2``
      (:func:`iiwa_coop.control.qp.centring_into`), rad^2/s.
    - ``infeasible``: ``paper``, (16) always (lam winds up while (12) is infeasible);
      ``least_squares``, while an arm's (12) is certified infeasible, the least-squares form
      (:func:`iiwa_coop.control.qp.solve_least_squares`) with ``least_squares_leak`` (1/s, the
      ``mu = sigma^2`` of ``|J x - u|^2 / (2 mu)``): its point is the bounded least-squares
      one and ``|lam| = |u - J x| / mu`` stays bounded.
    """

    redundancy: str = "min_norm"
    centring_gain: float = 2.0
    infeasible: str = "paper"
    least_squares_leak: float = 1e-3

    def __post_init__(self) -> None:
        if self.redundancy not in REDUNDANCY:
            raise ConfigError("controller.redundancy", self.redundancy, " | ".join(REDUNDANCY))
        if self.infeasible not in INFEASIBLE:
            raise ConfigError("controller.infeasible", self.infeasible, " | ".join(INFEASIBLE))
        if not (math.isfinite(self.centring_gain) and self.centring_gain >= 0.0):
            raise ConfigError("controller.centring_gain", self.centring_gain, "a number >= 0")
        leak = self.least_squares_leak
        if not (math.isfinite(leak) and leak > 0.0):
            raise ConfigError("controller.least_squares_leak", leak, "a finite number > 0")

    @property
    def paper(self) -> bool:
        """The paper's scheme (16) exactly."""
        return self.redundancy == "min_norm" and self.infeasible == "paper"


PAPER = Resolution()


class ProjectionRNN:
    """The recurrent network (16) with the corrected sign (docs/paper.md, erratum 1), for N arms.

    ``eps x' = -x + P_[lo,hi](J^T lam)``, ``eps lam' = u - J x``: the projection network of
    the variational inequality (29)-(30), whose equilibria are the KKT points of (12). The
    state persists between calls (continuous time across control periods).

    Each call integrates (16) with the QP held, piecewise exactly (see the module
    docstring). ``step_s``, if given, caps the length of one exact step; it changes the
    result only at round-off level, and exists to check that claim.

    Where the bounds make ``u`` unreachable (see
    :func:`~iiwa_coop.control.qp.infeasible_arms`), (16) has no equilibrium: x is pushed
    onto the box's boundary and lam winds up (grows without bound) until u is reachable
    again.

    With ``qps.linear`` (a linear term c) the network is ``eps x' = -x + P(J^T lam - c)``;
    the arms flagged in ``least_squares`` run the least-squares form with the slack state
    ``slack`` (N, n) (:func:`advance_resolved`, ``resolution.least_squares_leak``).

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
        resolution: Resolution = PAPER,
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
        self.slack = np.zeros((self.n_arms, self.n_task))
        self.resolution = resolution
        self.sigma = math.sqrt(resolution.least_squares_leak)
        self.steps = np.zeros(self.n_arms, dtype=np.int64)
        # the warm start of each arm's eigenproblems, for task dimensions above 3
        self.basis: np.ndarray | None = None
        if self.n_task > 3:
            self.basis = np.zeros((self.n_arms, self.n_task, self.n_task))
            self.basis[:] = np.eye(self.n_task)
        self.held_arms = 0
        self.tau_cap = math.inf if step_s is None else step_s / eps  # step cap, units of eps

    def advance(
        self, qps: ArmQPs, duration_s: float, least_squares: np.ndarray | None = None
    ) -> np.ndarray:
        """Integrate (16) over ``duration_s`` with the QPs (12) held; returns ``self.x``
        (the live state: copy it to keep it). ``least_squares`` (N,) bool: the arms to run
        in the least-squares form (none if None)."""
        tau_total = self.check_call(qps.jac.shape, duration_s)
        args = (qps.jac, qps.task_vel, qps.lo, qps.hi, self.x, self.lam)
        status = check_inputs(*args)
        if status:
            held_arms = 0
        elif qps.linear is None and (least_squares is None or not least_squares.any()):
            held_arms = advance_all_warm(*args, tau_total, self.tau_cap, self.steps, self.basis)
        else:
            linear = np.zeros_like(self.x) if qps.linear is None else qps.linear
            if not np.isfinite(linear).all():
                raise ConfigError("ArmQPs.linear", "non-finite", "finite entries")
            flags = np.zeros(self.n_arms, np.bool_) if least_squares is None else least_squares
            held_arms = advance_resolved(
                *args, linear, self.slack, flags, self.sigma, tau_total, self.tau_cap, self.steps
            )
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
        self.slack[:] = 0.0
        if self.basis is not None:
            self.basis[:] = np.eye(self.n_task)
