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

Inequality rows ``A x <= b`` (collision avoidance's dampers, docs/avoidance.md) add
multipliers ``mu >= 0`` with ``eps mu' = [A x - b]^+_mu`` (:func:`advance_rows_arm`): while a
row is active it is an equality row of (16) with ``lam_k = -mu_k``, while inactive it is
absent, so each piece is (16) with the active rows appended to J and is integrated by the
same kernel; the rows switch with the joints' band.

The compiled kernel loops over the arms, allocates only its scratch (a few small arrays
per call), and is deterministic (numba, ``fastmath`` off, sequential).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import types
from numba.extending import overload

from iiwa_coop.control.eigen import free_gram_into, sym_eig, sym_eig_warm
from iiwa_coop.control.qp import ArmQPs, Inequalities
from iiwa_coop.errors import ConfigError
from iiwa_coop.jit import borrowed, borrowing, keep_alive, njit, row_or_none

SWITCH_BAND_W = 1e-10
"""rad/s: a joint switches once ``w_j`` is this far beyond its bound (hysteresis)."""

MAX_STEPS_PER_ARM = 20_000
"""Per arm and call of :meth:`ProjectionRNN.advance`; past it the piece is held (counted)."""

_KAPPA_SPLIT = 0.2  # below: real-eigenvalue formulas; above: cosine/sine formulas
_SERIES_ARG = 1e-6  # |(1/4 - kappa) tau^2| below which sinh(q tau)/q uses its series
_SHORT_STEP = 0.25  # tau max(1, sqrt(kappa)) below which the mode functions use Taylor series
_SERIES_TERMS = 18


class PieceArrays(NamedTuple):
    """One arm's working arrays in :func:`_advance_arm` (reused from arm to arm)."""

    mode: np.ndarray  # (m,) -1, 0, 1: joint clipped at lo, free, clipped at hi
    kmat: np.ndarray  # (n, n) K = J_F J_F^T (warm: B^T K B), overwritten by the eigenvalues
    umat: np.ndarray  # (n, n) K's eigenvectors U
    w: np.ndarray  # (m,) J^T lam
    wd: np.ndarray  # (m,) its derivative
    xd: np.ndarray  # (m,) x' (read by the inequality rows' switch test)
    colnorm: np.ndarray  # (m,) |J_j|
    jtb: np.ndarray  # (m, n) J_F^T B, the warm-started eigenproblem's (sym_eig_warm)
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


class Rows(NamedTuple):
    """Inequality rows ``A_i x_i <= b_i`` of every arm and their multipliers, stacked:
    ``a`` (N, P, m), ``b`` (N, P), ``mu`` (N, P) (>= 0), ``n_rows`` (N,) int64, arm i's
    rows being its first ``n_rows[i]`` of the P slots."""

    a: np.ndarray
    b: np.ndarray
    mu: np.ndarray
    n_rows: np.ndarray


def rows_or_none(a, b, mu, n_rows):
    """``Rows(a, b, mu, n_rows)``, or None where ``n_rows`` is None (in a kernel chosen by
    the arguments' type, so that a callee taking the rows compiles once:
    :func:`iiwa_coop.jit.row_or_none`)."""
    return None if n_rows is None else Rows(a, b, mu, n_rows)


@overload(rows_or_none)
def _rows_or_none(a, b, mu, n_rows):
    if isinstance(n_rows, types.NoneType):
        return lambda a, b, mu, n_rows: None
    return lambda a, b, mu, n_rows: Rows(a, b, mu, n_rows)


class RowState(NamedTuple):
    """One arm's inequality rows ``a x <= b`` inside :func:`_advance_arm`: ``a`` (p, m) and
    ``b`` (p,) the rows, ``mode`` (p,) 1 active, 0 inactive, ``n_eq`` the number of
    equality rows, which come first in ``jac`` and ``lam``; the active rows follow them in
    the order of ``a`` (:func:`_place_rows`), the inactive ones are left out. ``held`` (p,)
    each row's ``lam`` (``-mu``) while the rows are placed anew."""

    a: np.ndarray
    b: np.ndarray
    mode: np.ndarray
    n_eq: int
    held: np.ndarray


@njit(cache=True)
def _place_rows(jac, u, lam, rows):
    """Write the active rows after the equality rows of ``jac``, ``u`` and ``lam`` (``lam``
    from ``rows.held``), in the order of ``rows.a``; returns the number of rows in use.
    Leaving the inactive rows out changes nothing but the cost: in (16) such a row would be
    a zero row of ``jac`` with ``u = lam = 0``, an exact zero block of ``K`` and an idle
    mode."""
    a, b, mode, n_eq, held = rows
    r = n_eq
    for k in range(b.size):
        if mode[k] == 1:
            for j in range(a.shape[1]):
                jac[r, j] = a[k, j]
            u[r], lam[r] = b[k], held[k]
            r += 1
    return r


@njit(cache=True)
def _rows_in_use(rows):
    """The equality rows and the active inequality rows: how many rows :func:`_place_rows`
    put in use."""
    n = rows.n_eq
    for k in range(rows.mode.size):
        n += rows.mode[k]
    return n


@njit(cache=True)
def _column_norms(jac, colnorm):
    """``colnorm[j] = |J_j|``, the column norms of ``jac`` (n, m)."""
    for j in range(jac.shape[1]):
        cn = 0.0
        for r in range(jac.shape[0]):
            cn += jac[r, j] * jac[r, j]
        colnorm[j] = math.sqrt(cn)


@njit(cache=True)
def _row_events(jac, u, x, lam, rows, sc, band, b1, b2, sq_kap_max, s):
    """The inequality rows' part of conservative advancement: the step ``s`` shortened so
    that no row reaches its switching level, or -1 after switching the rows that did.

    An active row k (``mu_k = -lam[r]``, r its place) turns inactive once ``mu_k <=
    -band / 2`` (``mu_k`` is then set to 0); an inactive row turns active once ``g_k = a_k x
    - b_k >= band / 2``; after a switch the rows are placed anew (:func:`_place_rows`). The
    bounds: ``|mu'| <= |lam'| <= b1``, ``|mu''| <= b2``; ``|x_F'| <= b1`` (the same energy
    argument as for lam), ``|x_C'|`` decays, so ``|g'| <= |a_k| (b1 + |x_C'(0)|)`` and
    ``|g''| <= |a_k| (b1 (1 + sigma_max(J_F)) + |x_C'(0)|)``."""
    a, b, mode, n_eq, held = rows
    stop = 0.5 * band
    xc = 0.0
    for j in range(x.size):
        if sc.mode[j] != 0:
            xc += sc.xd[j] * sc.xd[j]
    xc = math.sqrt(xc)
    switched = False
    r = n_eq  # the place of the next active row
    for k in range(b.size):
        if mode[k] == 1:
            held[k] = lam[r]
            d = band - lam[r]  # mu + band
            if d <= stop:
                mode[k] = 0
                held[k] = 0.0
                switched = True
            else:
                s = min(s, _safe_step(d - 0.5 * stop, -sc.lam_dot[r], b1, b2))
            r += 1
        else:
            g, gd, an = -b[k], 0.0, 0.0
            for j in range(x.size):
                g += a[k, j] * x[j]
                gd += a[k, j] * sc.xd[j]
                an += a[k, j] * a[k, j]
            an = math.sqrt(an)
            d = band - g
            if d <= stop:
                mode[k] = 1
                held[k] = 0.0
                switched = True
            else:
                c1 = an * (b1 + xc)
                c2 = an * (b1 * (1.0 + sq_kap_max) + xc)
                s = min(s, _safe_step(d - 0.5 * stop, -gd, c1, c2))
    if not switched:
        return s
    n_rows = _place_rows(jac, u, lam, rows)
    _column_norms(jac[:n_rows], sc.colnorm)
    return -1.0


class RowWork(NamedTuple):
    """The working arrays of :func:`_advance_rows` for up to p rows of width up to m and n
    equality rows (reused from arm to arm, of either width): the piece's ``jac`` ((n + p)
    m,) flat, ``u``, ``lam`` (n + p,), the rows' ``mode``, ``held`` (p,)
    (:class:`RowState`), a shifted copy of the rows ``a`` (p m,) flat, ``b``, ``mu`` (p,)
    (:func:`_shifted_rows`) and the piece's :class:`PieceArrays`."""

    jac: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    mode: np.ndarray
    held: np.ndarray
    a: np.ndarray
    b: np.ndarray
    mu: np.ndarray
    piece: PieceArrays


@njit(cache=True)
def _new_row_work(n_task, n_rows, n_cols):
    n_all = n_task + n_rows
    return RowWork(
        np.empty(n_all * n_cols), np.empty(n_all), np.empty(n_all),
        np.zeros(n_rows, dtype=np.int64), np.zeros(n_rows), np.zeros(n_rows * n_cols),
        np.empty(n_rows), np.empty(n_rows), _new_piece_arrays(n_all, n_cols),
    )  # fmt: skip


@njit(cache=True)
def advance_rows_arm(jac, u, lo, hi, x, lam, a, b, mu, tau_total, tau_cap):
    """Integrate the primal-dual network of the QP ``min |x|^2 / 2`` s.t. ``J x = u``,
    ``lo <= x <= hi``, ``a x <= b`` for one arm over ``tau_total`` (units of eps)::

        eps x'   = -x + P_[lo,hi](J^T lam - a^T mu)
        eps lam' = u - J x
        eps mu'  = [a x - b]^+_mu      (mu' = a x - b, held at 0 while mu = 0 and a x < b)

    Each piece is (16) with the active rows appended to J (``lam = -mu`` there), so
    :func:`_advance_arm` integrates it exactly; ``x``, ``lam`` (n,) and ``mu`` (p,) are
    updated in place (``mu >= 0`` on return). Returns ``(steps, held)``."""
    work = _new_row_work(jac.shape[0], b.size, jac.shape[1])
    return _advance_rows(jac, u, lo, hi, x, lam, a, b, mu, tau_total, tau_cap, work)


@njit(cache=True)
def _advance_rows(jac, u, lo, hi, x, lam, a, b, mu, tau_total, tau_cap, work):
    """:func:`advance_rows_arm` in the workspace ``work`` (:class:`RowWork`, for at least
    ``b.size`` rows of the width of ``jac``)."""
    n_task, n_cols = jac.shape
    n_rows = b.size
    n_all = n_task + n_rows
    jac_r = work.jac[: n_all * n_cols].reshape((n_all, n_cols))
    u_r, lam_r = work.u[:n_all], work.lam[:n_all]
    mode, held = work.mode[:n_rows], work.held[:n_rows]
    mode[:] = 0
    for r in range(n_task):
        u_r[r], lam_r[r] = u[r], lam[r]
        for j in range(n_cols):
            jac_r[r, j] = jac[r, j]
    for k in range(n_rows):
        m_k = max(mu[k], 0.0)
        g = -b[k]
        for j in range(n_cols):
            g += a[k, j] * x[j]
        if m_k > 0.0 or g > 0.0:
            mode[k] = 1
            held[k] = -m_k
    rows = RowState(a, b, mode, n_task, held)
    _place_rows(jac_r, u_r, lam_r, rows)
    steps, n_held = _advance_arm(
        jac_r, u_r, lo, hi, x, lam_r, tau_total, tau_cap, SWITCH_BAND_W, borrowed(work.piece),
        None, rows,
    )  # fmt: skip
    for r in range(n_task):
        lam[r] = lam_r[r]
    r = n_task
    for k in range(n_rows):
        mu[k] = 0.0
        if mode[k] == 1:
            mu[k] = max(-lam_r[r], 0.0)
            r += 1
    return steps, n_held


@njit(cache=True, inline="always")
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
def _advance_arm(jac, u, lo, hi, x, lam, tau_total, tau_cap, band, sc, basis, rows):
    """Integrate (16) for one arm over ``tau_total`` (units of eps), exactly per piece,
    in the scratch ``sc`` (:class:`PieceArrays`). ``basis`` (n, n): the arm's eigenvectors of
    its last piece, for the warm-started eigenproblem
    (:func:`~iiwa_coop.control.eigen.sym_eig_warm`); None for the cold start
    (:func:`~iiwa_coop.control.eigen.sym_eig`).

    ``rows`` (:class:`RowState`, or None for (16) alone): the rows ``n_eq..`` of ``jac``,
    ``u`` and ``lam`` in use are the active inequality rows ``a_k x <= b_k`` with ``lam =
    -mu`` (the piece is (16) with them appended; an inactive row's ``mu_k`` rests at 0, and
    the row is left out); a row switches with the same band as the joints
    (:func:`advance_rows_arm`), and the next piece has the rows then in use.

    Returns ``(steps, held)``; ``held`` is 1 if ``MAX_STEPS_PER_ARM`` was reached and the
    rest of the interval was integrated without looking for switches.
    """
    n_task, n_joints = jac.shape
    if rows is not None:  # None: compiled without the rows (numba prunes it)
        n_task = _rows_in_use(rows)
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
        # --- a new piece: the active set is `mode` (and the rows') ---
        if rows is not None:
            n_task = _rows_in_use(rows)
        for r in range(n_task):
            jcc[r] = 0.0
        for j in range(n_joints):
            if mode[j] != 0:
                cj = lo[j] if mode[j] < 0 else hi[j]
                for r in range(n_task):
                    jcc[r] += jac[r, j] * cj
        piece_eigen_into(jac, mode, basis, jtb, kmat, umat, rows, n_task)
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
                if rows is not None:  # None: compiled without the rows (numba prunes it)
                    sc.xd[j] = xdj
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
                if rows is not None:  # None: compiled without the rows (numba prunes it)
                    s = _row_events(jac, u, x, lam, rows, sc, band, b1, b2, sq_kap_max, s)
                    if s < 0.0:
                        switched = True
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


def piece_eigen_into(jac, mode, basis, jtb, kmat, umat, rows, n_task):
    """A new piece's eigenproblem (its active set ``mode``): the free Gram matrix into
    ``kmat`` and its eigenvectors into ``umat``, of the leading ``n_task`` blocks (the rows
    in use) with ``rows``, cold without ``basis``, else warm-started from ``basis``
    (:func:`~iiwa_coop.control.eigen.sym_eig_warm`). In a kernel chosen by the types of
    ``rows`` and ``basis``, so that only the one a specialization takes compiles
    (:func:`iiwa_coop.jit.row_or_none`)."""
    if rows is not None:
        free_gram_into(jac[:n_task], mode, kmat[:n_task, :n_task])
        sym_eig(kmat[:n_task, :n_task], umat[:n_task, :n_task])
    elif basis is None:
        free_gram_into(jac, mode, kmat)
        sym_eig(kmat, umat)
    else:
        sym_eig_warm(jac, mode, basis, jtb, kmat, umat)


@overload(piece_eigen_into)
def _piece_eigen_into(jac, mode, basis, jtb, kmat, umat, rows, n_task):
    if not isinstance(rows, types.NoneType):

        def leading(jac, mode, basis, jtb, kmat, umat, rows, n_task):
            free_gram_into(jac[:n_task], mode, kmat[:n_task, :n_task])
            sym_eig(kmat[:n_task, :n_task], umat[:n_task, :n_task])

        return leading
    if isinstance(basis, types.NoneType):

        def cold(jac, mode, basis, jtb, kmat, umat, rows, n_task):
            free_gram_into(jac, mode, kmat)
            sym_eig(kmat, umat)

        return cold
    return lambda jac, mode, basis, jtb, kmat, umat, rows, n_task: sym_eig_warm(
        jac, mode, basis, jtb, kmat, umat
    )


@njit(cache=True)
def advance_all(jac, u, lo, hi, x, lam, tau_total, tau_cap, steps):
    """Integrate (16) for every arm (inputs checked by :func:`check_inputs`); returns the
    number of arms that hit the step cap, ``steps`` (N,) receives the steps per arm
    (compiled: :meth:`ProjectionRNN.advance` and the controller's kernel)."""
    return advance_all_warm(jac, u, lo, hi, x, lam, tau_total, tau_cap, steps, None, None)


@njit(cache=True)
def advance_all_warm(jac, u, lo, hi, x, lam, tau_total, tau_cap, steps, basis, rows=None):
    """:func:`advance_all` with each arm's eigenproblems warm-started from ``basis[i]``
    (N, n, n), updated in place; a None ``basis`` is the cold start. ``rows``
    (:class:`Rows`, or None): an arm with inequality rows (its first ``n_rows[i]``) is
    integrated by :func:`advance_rows_arm` with its multipliers ``mu`` (updated); an arm
    without any, as without ``rows``."""
    owned = _new_piece_arrays(jac.shape[1], jac.shape[2])
    scratch = borrowed(owned)
    row_work = None
    if rows is not None:  # None: compiled without the rows (numba prunes it)
        row_work = _new_row_work(jac.shape[1], rows.b.shape[1], jac.shape[2])
    held_arms = 0
    for i in range(jac.shape[0]):
        args = (jac[i], u[i], lo[i], hi[i], x[i], lam[i], tau_total, tau_cap, SWITCH_BAND_W)
        if rows is not None:  # noqa: SIM102 (numba prunes a test of rows alone, not an "and")
            if rows.n_rows[i] > 0:
                n = rows.n_rows[i]
                n_steps, held = _advance_rows(
                    jac[i], u[i], lo[i], hi[i], x[i], lam[i], rows.a[i, :n], rows.b[i, :n],
                    rows.mu[i, :n], tau_total, tau_cap, row_work,
                )  # fmt: skip
                steps[i] = n_steps
                held_arms += held
                continue
        n_steps, held = _advance_arm(*args, scratch, row_or_none(basis, i), None)
        steps[i] = n_steps
        held_arms += held
    keep_alive(owned)
    return held_arms


@njit(cache=True)
def _new_piece_arrays(n_task, n_joints):
    """Zeroed :class:`PieceArrays` in two allocations: the modes, and one buffer that the
    float arrays are consecutive views of."""
    n, m = n_task, n_joints
    floats = np.zeros(2 * n * n + m * n + 4 * m + 9 * n)
    square = floats[: 2 * n * n].reshape((2, n, n))  # kmat, umat
    jtb = floats[2 * n * n : (2 * n + m) * n].reshape((m, n))
    per_joint = floats[(2 * n + m) * n : (2 * n + m) * n + 4 * m].reshape((4, m))
    per_mode = floats[(2 * n + m) * n + 4 * m :].reshape((9, n))
    w, wd, xd, colnorm = per_joint[0], per_joint[1], per_joint[2], per_joint[3]
    kappa, jcc, g, jx, lam_dot = per_mode[0], per_mode[1], per_mode[2], per_mode[3], per_mode[4]
    jcx_dot, modes, um, ell = per_mode[5], per_mode[6], per_mode[7], per_mode[8]
    return PieceArrays(
        np.zeros(m, dtype=np.int64), square[0], square[1], w, wd, xd, colnorm, jtb, kappa, jcc,
        g, jx, lam_dot, jcx_dot, modes, um, ell,
    )  # fmt: skip


SLACK_BOUND = 1e12
"""The slack joints' bounds in the least-squares form: never reached (``|s| = |u - J x| /
sigma`` at the equilibrium), finite so that every input stays finite."""


@njit(cache=True)
def advance_resolved(
    jac, u, lo, hi, x, lam, linear, slack, least_squares, sigma, tau_total, tau_cap, steps,
    rows=None,
):  # fmt: skip
    """Integrate the network for every arm with the objective ``|x|^2 / 2 + c^T x``
    (``linear`` (N, m) holds c) and, for the arms flagged in ``least_squares`` (N,), the
    least-squares form with the slack ``s`` (``slack`` (N, n), zeroed for the others).

    Both reduce to (16) itself, so :func:`_advance_arm` integrates them exactly:

    - the linear term is a shift, ``x~ = x + c``: ``eps x~' = -x~ + P_[lo+c, hi+c](J^T lam)``,
      ``eps lam' = (u + J c) - J x~``, which is (16) on the shifted QP and, in x, is
      ``eps x' = -x + P_[lo,hi](J^T lam - c)``;
    - the least-squares form is (16) on the augmented QP with ``J~ = [J, sigma I]`` and the
      slack unbounded: ``eps s' = -s + sigma lam``, ``eps lam' = u - J x - sigma s``.

    ``rows`` (:class:`Rows`, or None): arm i's inequality rows ``a x <= b`` (the first
    ``n_rows[i]``), with their multipliers ``mu`` (updated), integrated by
    :func:`advance_rows_arm` (shifted to ``a x~ <= b + a c``; zero in the slack columns).

    Returns the number of arms that hit the step cap (as :func:`advance_all`)."""
    n_arms, n_task, n_joints = jac.shape
    n_aug = n_joints + n_task
    plain, augmented = _new_piece_arrays(n_task, n_joints), _new_piece_arrays(n_task, n_aug)
    row_work = None
    if rows is not None:  # None: compiled without the rows (numba prunes it)
        row_work = _new_row_work(n_task, rows.b.shape[1], n_aug)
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
            for j in range(n_joints):  # loops, not slice copies: those compile their shape
                lo_a[j], hi_a[j], x_a[j] = lo_s[j], hi_s[j], x_s[j]  # error's message
            n_steps, held = _advance_piece(
                jac_a, u_s, lo_a, hi_a, x_a, lam[i], rows, i, linear[i], tau_total, tau_cap,
                row_work, augmented,
            )  # fmt: skip
            for j in range(n_joints):
                x_s[j] = x_a[j]
            for r in range(n_task):
                slack[i, r] = x_a[n_joints + r]
        else:
            for r in range(n_task):
                slack[i, r] = 0.0
                for j in range(n_joints):
                    jac_s[r, j] = jac[i, r, j]
            n_steps, held = _advance_piece(
                jac_s, u_s, lo_s, hi_s, x_s, lam[i], rows, i, linear[i], tau_total, tau_cap,
                row_work, plain,
            )  # fmt: skip
        for j in range(n_joints):
            x[i, j] = x_s[j] - linear[i, j]
        steps[i] = n_steps
        held_arms += held
    return held_arms


@njit(cache=True)
def _advance_piece(jac, u, lo, hi, x, lam, rows, i, linear, tau_total, tau_cap, row_work, pieces):
    """Arm i's piece of :func:`advance_resolved`: with its active rows by
    :func:`_shifted_rows`, else the box and the equality alone by :func:`_advance_arm`. The
    rows' test is on ``rows`` itself, so that numba prunes the rows' call where it compiles
    without them (None)."""
    if rows is not None:  # noqa: SIM102 (numba prunes a test of rows alone, not an "and")
        if rows.n_rows[i] > 0:
            return _shifted_rows(
                jac, u, lo, hi, x, lam, rows, i, linear, tau_total, tau_cap, row_work
            )
    return _advance_arm(
        jac, u, lo, hi, x, lam, tau_total, tau_cap, SWITCH_BAND_W, borrowed(pieces), None, None
    )


@njit(cache=True)
def _shifted_rows(jac, u, lo, hi, x, lam, rows, i, linear, tau_total, tau_cap, work):
    """Arm i's rows in the shifted (and perhaps augmented) variables of
    :func:`advance_resolved`, integrated by :func:`advance_rows_arm` in ``work``
    (:class:`RowWork`)."""
    n_rows, n_joints, n_cols = rows.n_rows[i], linear.size, jac.shape[1]
    a = work.a[: n_rows * n_cols].reshape((n_rows, n_cols))
    b, mu = work.b[:n_rows], work.mu[:n_rows]
    for k in range(n_rows):
        acc = rows.b[i, k]
        for j in range(n_joints):
            a[k, j] = rows.a[i, k, j]
            acc += rows.a[i, k, j] * linear[j]
        for j in range(n_joints, a.shape[1]):
            a[k, j] = 0.0
        b[k] = acc
        mu[k] = rows.mu[i, k]
    result = _advance_rows(jac, u, lo, hi, x, lam, a, b, mu, tau_total, tau_cap, work)
    for k in range(n_rows):
        rows.mu[i, k] = mu[k]
    return result


@borrowing(cache=True)
def row_fault(a, b, count):
    """What is wrong with the rows ``a`` (N, P, m), ``b`` (N, P), ``count`` (N,): 0 nothing,
    1 a non-finite entry, 2 a count outside 0..P (compiled: checked every period)."""
    for i in range(b.shape[0]):
        for k in range(b.shape[1]):
            if not math.isfinite(b[i, k]):
                return 1
            for j in range(a.shape[2]):
                if not math.isfinite(a[i, k, j]):
                    return 1
        if not 0 <= count[i] <= b.shape[1]:
            return 2
    return 0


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
    ``slack`` (N, n) (:func:`advance_resolved`, ``resolution.least_squares_leak``); with
    ``qps.rows`` the rows' multipliers ``mu`` (N, P) join the state
    (:func:`advance_rows_arm`).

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
        self.mu: np.ndarray = np.zeros((self.n_arms, 0))  # the inequality rows' multipliers (N, P)
        self.resolution = resolution
        self.sigma = math.sqrt(resolution.least_squares_leak)
        self.steps = np.zeros(self.n_arms, dtype=np.int64)
        # the warm start of each arm's eigenproblems (eigen.sym_eig_warm)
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
        resolved = qps.linear is not None
        if status:
            held_arms = 0
        elif not resolved and (least_squares is None or not least_squares.any()):
            held_arms = advance_all_warm(
                *args, tau_total, self.tau_cap, self.steps, self.basis, self.row_state(qps.rows)
            )
        else:
            linear = np.zeros_like(self.x) if qps.linear is None else qps.linear
            if not np.isfinite(linear).all():
                raise ConfigError("ArmQPs.linear", "non-finite", "finite entries")
            flags = np.zeros(self.n_arms, np.bool_) if least_squares is None else least_squares
            held_arms = advance_resolved(
                *args, linear, self.slack, flags, self.sigma, tau_total, self.tau_cap,
                self.steps, self.row_state(qps.rows),
            )  # fmt: skip
        self.finish(status, held_arms, qps.lo, qps.hi)
        return self.x

    def row_state(self, rows: Inequalities | None) -> Rows | None:
        """The inequality rows with the network's multipliers ``mu`` (N, P), kept slot by
        slot from call to call (zeros when the number of slots changes); None for none."""
        if rows is None:
            return None
        a = np.ascontiguousarray(rows.a, dtype=np.float64)
        b = np.ascontiguousarray(rows.b, dtype=np.float64)
        count = np.ascontiguousarray(rows.count, dtype=np.int64)
        if a.shape[:2] != b.shape or a.shape[0] != self.n_arms or a.shape[2] != self.n_joints:
            raise ConfigError("ArmQPs.rows", a.shape, f"shape ({self.n_arms}, P, {self.n_joints})")
        if count.shape != (self.n_arms,):
            raise ConfigError("ArmQPs.rows.count", count.shape, f"shape ({self.n_arms},)")
        fault = row_fault(a, b, count)
        if fault == 1:
            raise ConfigError("ArmQPs.rows", "non-finite", "finite entries")
        if fault == 2:
            raise ConfigError("ArmQPs.rows.count", count.tolist(), f"in 0..{b.shape[1]}")
        if self.mu.shape != b.shape:
            self.mu = np.zeros(b.shape)
        return Rows(a, b, self.mu, count)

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
        self.mu[:] = 0.0
        self.basis[:] = np.eye(self.n_task)
