"""The per-arm QP (12) as data: its bounds (12c), the exact solver, KKT residuals and the
feasibility certificate. The network (16) that solves it is :mod:`iiwa_coop.control.rnn`.

Per arm i, with task dimension n = 3 and m = 7 joints, the QP (12) is::

    minimize    |x|^2 / 2
    subject to  J_i x = u_i                 (12a)
                lo_i <= x <= hi_i           (12b)

with the task velocity (10) ``u_i = vhat_i - k e_i`` and the escape-velocity bounds (12c)::

    lo = max(alpha (theta_min - theta), dtheta_min)
    hi = min(alpha (theta_max - theta), dtheta_max)

Both are formed in one place, :func:`period_qps_into`, for the controller's compiled period
and for its Python side. :func:`solve_exact` solves (12) with daqp (the reference);
:func:`solve_least_squares` solves the always-feasible least-squares form used while an arm's
(12) is infeasible (``controller.infeasible: least_squares``, docs/redundancy.md);
:func:`kkt_residuals` and the compiled :func:`kkt_into` measure how far a point is from its
KKT conditions; :func:`certify` proves feasibility cheaply and leaves the unsure arms to
daqp (:func:`check_unsure`).
"""

from __future__ import annotations

import math
from ctypes import c_int
from dataclasses import dataclass

import daqp
import numpy as np

from iiwa_coop.control import bounds
from iiwa_coop.errors import UsageError
from iiwa_coop.jit import njit

FEASIBILITY_TOL = 1e-6
"""Residual tolerance of the feasibility certificate (:func:`infeasible_arms`)."""
EXACT_RESIDUAL_M_S = 1e-9
"""The residual of (12b) below which the certificate's pinned correction
(:func:`_pinned_in_box`) counts as exact (m/s): it solves ``J p = u`` but for round-off,
and more means its Gram matrix was singular to round-off. (With ``FEASIBILITY_TOL`` there,
three of seeds200's 400 runs each had one period certified that daqp finds infeasible.)"""

_DAQP_OPTIMAL = (1, 2)
_DAQP_INF = 1e30  # daqp's "no bound"

QP_PARAMS = np.dtype(
    [
        ("angle_min", np.float64),  # rad
        ("angle_max", np.float64),
        ("speed_min", np.float64),  # rad/s
        ("speed_max", np.float64),
        ("alpha", np.float64),  # escape gain (12c), 1/s
        ("k", np.float64),  # formation feedback gain (10), 1/s
        ("feasibility_tol", np.float64),  # of the certificate
    ]
)
"""The scalars that make a period's QPs (12) from the estimates and errors (one record)."""


def qp_params(limits: tuple[float, float, float, float], alpha: float, k: float) -> np.ndarray:
    """A (1,) :data:`QP_PARAMS` record of the angle and speed limits, alpha and k."""
    params = np.zeros(1, dtype=QP_PARAMS)
    values = (*limits, alpha, k, FEASIBILITY_TOL)
    for name, value in zip(QP_PARAMS.names or (), values, strict=True):
        params[name] = value
    return params


_escape_bounds = njit(cache=True, inline="always")(bounds.escape_bounds)  # (12c), written once


@njit(cache=True)
def scalar_bounds_into(q, joint_min, joint_max, vel_min, vel_max, alpha, lo, hi):
    """:func:`~iiwa_coop.control.bounds.velocity_bounds` (12c) into ``lo``, ``hi`` (N, m),
    for an (N, m) ``q`` and scalar limits already checked by it (compiled: the fast path
    every control period, inside a compiled kernel or from Python)."""
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            lo[i, j], hi[i, j] = _escape_bounds(
                q[i, j], joint_min, joint_max, vel_min, vel_max, alpha
            )


@njit(cache=True, inline="always")
def period_qps_into(vhat, e, q, p, u, lo, hi):
    """The period's QPs: the task velocities (10) ``u = vhat - k e`` and the bounds (12c),
    from the record ``p`` (:data:`QP_PARAMS`), into ``u``, ``lo``, ``hi`` (compiled)."""
    for i in range(u.shape[0]):
        for r in range(u.shape[1]):
            u[i, r] = vhat[i, r] - p.k * e[i, r]
    scalar_bounds_into(q, p.angle_min, p.angle_max, p.speed_min, p.speed_max, p.alpha, lo, hi)


@njit(cache=True)
def centring_into(q, angle_min, angle_max, gain, linear):
    """The joint-centring linear term ``c = gain (q - q_mid) / (range / 2)^2`` of the
    objective ``|x|^2 / 2 + c^T x`` (``controller.redundancy: centring``), into ``linear``
    (N, m), 1/s with ``gain`` in rad^2/s: it is the gradient of
    ``gain / 2 sum_j ((q_j - q_mid) / (range / 2))^2``, so the optimum moves the joints toward
    the middle of their range within the null space of J (compiled)."""
    mid = 0.5 * (angle_min + angle_max)
    scale = gain / (0.5 * (angle_max - angle_min)) ** 2
    for i in range(q.shape[0]):
        for j in range(q.shape[1]):
            linear[i, j] = scale * (q[i, j] - mid)


def centring_term(q: np.ndarray, angle_min: float, angle_max: float, gain: float) -> np.ndarray:
    """(N, m) :func:`centring_into` of the joint angles ``q`` (N, m), rad."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    linear = np.empty_like(q)
    centring_into(q, float(angle_min), float(angle_max), float(gain), linear)
    return linear


@dataclass(frozen=True)
class Inequalities:
    """Inequality rows ``A_i x_i <= b_i`` added to the QPs (12) of N arms, stacked in P
    slots per arm: ``a`` (N, P, m), rad^-1 times the row's unit; ``b`` (N, P); ``count``
    (N,) int64, arm i's rows being its first ``count[i]`` slots (collision avoidance's
    velocity dampers, :mod:`iiwa_coop.control.avoidance`)."""

    a: np.ndarray
    b: np.ndarray
    count: np.ndarray

    def arm(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Arm i's rows in use: ``(a (count, m), b (count,))``."""
        n = int(self.count[i])
        return self.a[i, :n], self.b[i, :n]


@dataclass(frozen=True)
class ArmQPs:
    """The QPs (12) of all N arms for one control period, stacked.

    ``jac`` (N, n, m) translational Jacobians, m/rad; ``task_vel`` (N, n) the task velocities
    ``u_i = vhat_i - k e_i`` (10), m/s; ``lo``, ``hi`` (N, m) the bounds (12c), rad/s;
    ``linear`` (N, m) the objective's linear term ``c`` (``|x|^2 / 2 + c^T x``), rad/s, or
    None for the paper's ``|x|^2 / 2``; ``rows`` inequality rows ``A_i x_i <= b_i``, or None.
    """

    jac: np.ndarray
    task_vel: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    linear: np.ndarray | None = None
    rows: Inequalities | None = None

    def __post_init__(self) -> None:
        names = ("jac", "task_vel", "lo", "hi") + (() if self.linear is None else ("linear",))
        for name in names:
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            object.__setattr__(self, name, arr)
        if self.jac.ndim != 3:
            raise UsageError("ArmQPs.jac", self.jac.shape, "shape (N, n, m)")
        n_arms, n_task, n_joints = self.jac.shape
        for name, shape in (
            ("task_vel", (n_arms, n_task)),
            ("lo", (n_arms, n_joints)),
            ("hi", (n_arms, n_joints)),
            ("linear", (n_arms, n_joints)),
        ):
            if getattr(self, name) is not None and getattr(self, name).shape != shape:
                raise UsageError(f"ArmQPs.{name}", getattr(self, name).shape, f"shape {shape}")

    @classmethod
    def unchecked(
        cls,
        jac: np.ndarray,
        task_vel: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        linear: np.ndarray | None = None,
        rows: Inequalities | None = None,
    ) -> ArmQPs:
        """The per-period constructor: takes C-contiguous float64 arrays of the shapes above
        as they are (no copies, no checks;
        :meth:`~iiwa_coop.control.rnn.ProjectionRNN.advance` still checks the shapes, the
        finiteness and lo <= hi)."""
        qps = object.__new__(cls)
        fields = (("jac", jac), ("task_vel", task_vel), ("lo", lo), ("hi", hi))
        for name, arr in (*fields, ("linear", linear), ("rows", rows)):
            object.__setattr__(qps, name, arr)
        return qps

    def arm_linear(self, i: int) -> np.ndarray | None:
        """Arm i's linear term, or None."""
        return None if self.linear is None else self.linear[i]

    def arm_rows(self, i: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Arm i's inequality rows ``(a, b)`` in use, or ``(None, None)``."""
        return (None, None) if self.rows is None else self.rows.arm(i)


# ---------------------------------------------------------------------------------------
# Residuals and the exact reference
# ---------------------------------------------------------------------------------------


def equality_residual(qps: ArmQPs, x: np.ndarray) -> np.ndarray:
    """(N,) ``|J_i x_i - u_i|`` (12a), m/s."""
    residual = np.empty(qps.jac.shape[0])
    _residuals(qps.jac, qps.task_vel, np.asarray(x, np.float64), residual)
    return residual


@njit(cache=True, inline="always")
def _residuals(jac, u, x, residual):
    """Fills ``residual`` with ``|J x - u|`` per arm."""
    n_arms, n_task, n_joints = jac.shape
    for i in range(n_arms):
        total = 0.0
        for r in range(n_task):
            acc = -u[i, r]
            for j in range(n_joints):
                acc += jac[i, r, j] * x[i, j]
            total += acc * acc
        residual[i] = math.sqrt(total)


def solve_exact(
    jac: np.ndarray,
    task_vel: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    linear: np.ndarray | None = None,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """One arm's QP (12) solved by daqp (dual active set, exact to round-off), with the
    objective ``|x|^2 / 2 + c^T x`` if a ``linear`` term c is given.

    Returns ``x*`` and ``lam*``, the equality multiplier in the RNN's convention
    (``x* = P_[lo,hi](J^T lam* - c)``, the equilibrium of (16)); ``(None, None)`` if the
    bounds make ``J x = u`` unreachable.
    """
    x, lam, _ = solve_exact_rows(jac, task_vel, lo, hi, None, None, linear)
    return x, lam


def solve_exact_rows(
    jac: np.ndarray,
    task_vel: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    a: np.ndarray | None,
    b: np.ndarray | None,
    linear: np.ndarray | None = None,
) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """:func:`solve_exact` with the inequality rows ``a x <= b`` (``a`` (p, m), ``b`` (p,);
    None for none). Returns ``x*``, ``lam*`` and the rows' multipliers ``mu* >= 0`` (the
    network's convention, ``x* = P_[lo,hi](J^T lam* - a^T mu* - c)``); ``(None, None,
    None)`` if the rows and the bounds make ``J x = u`` unreachable."""
    jac = np.asarray(jac, dtype=np.float64)
    n_task, n_joints = jac.shape
    if a is None or b is None:
        a, b = np.zeros((0, n_joints)), np.zeros(0)
    n_rows = len(b)
    upper = np.concatenate([hi, task_vel, b]).astype(np.float64)
    lower = np.concatenate([lo, task_vel, np.full(n_rows, -_DAQP_INF)]).astype(np.float64)
    sense = np.zeros(n_joints + n_task + n_rows, dtype=c_int)
    sense[n_joints : n_joints + n_task] = 5  # equality rows
    f = np.zeros(n_joints) if linear is None else np.asarray(linear, dtype=np.float64)
    constraints = np.vstack([jac, np.asarray(a, dtype=np.float64)])
    x, _, exitflag, info = daqp.solve(np.eye(n_joints), f, constraints, upper, lower, sense)
    if exitflag not in _DAQP_OPTIMAL:
        return None, None, None
    # daqp's Lagrangian adds +y^T (J x - u): the RNN's lam is -y; the rows' mu is +y.
    y = np.array(info["lam"])
    return np.array(x), -y[n_joints : n_joints + n_task], y[n_joints + n_task :]


def solve_least_squares(
    jac: np.ndarray,
    task_vel: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    leak: float,
    linear: np.ndarray | None = None,
    a: np.ndarray | None = None,
    b: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares form of (12) that ``controller.infeasible: least_squares`` solves
    while an arm's (12) is infeasible, exactly (daqp)::

        minimize    |x|^2 / 2 + c^T x + |s|^2 / 2
        subject to  J x + sigma s = u,   lo <= x <= hi,      sigma = sqrt(leak)

    which is always feasible and equals ``min |J x - u|^2 / (2 leak) + |x|^2 / 2 + c^T x``
    over the box: the bounded least-squares point, regularised by ``leak``. Returns ``x*``
    and ``lam* = s* / sigma = (u - J x*) / leak`` (the RNN's convention). Inequality rows
    ``a x <= b`` (None for none) are kept hard; with them the form is feasible where the
    rows and the box meet (``x = 0`` does while every damper's distance exceeds its
    safety distance); where they do not, x is None.
    """
    jac = np.asarray(jac, dtype=np.float64)
    n_task, n_joints = jac.shape
    if a is None or b is None:
        a, b = np.zeros((0, n_joints)), np.zeros(0)
    n_rows = len(b)
    sigma = math.sqrt(leak)
    n_vars = n_joints + n_task
    constraints = np.zeros((n_task + n_rows, n_vars))
    constraints[:n_task] = np.hstack([jac, sigma * np.eye(n_task)])
    constraints[n_task:, :n_joints] = a
    inf = np.full(n_task, _DAQP_INF)
    upper = np.concatenate([hi, inf, task_vel, b]).astype(np.float64)
    lower = np.concatenate([lo, -inf, task_vel, np.full(n_rows, -_DAQP_INF)]).astype(np.float64)
    sense = np.zeros(n_vars + n_task + n_rows, dtype=c_int)
    sense[n_vars : n_vars + n_task] = 5  # equality rows
    f = np.zeros(n_vars)
    if linear is not None:
        f[:n_joints] = linear
    y, _, exitflag, info = daqp.solve(np.eye(n_vars), f, constraints, upper, lower, sense)
    if exitflag not in _DAQP_OPTIMAL:
        if n_rows:  # the rows and the box do not meet
            return None, None  # type: ignore[return-value]
        raise RuntimeError(f"daqp exit flag {exitflag} on the least-squares form of (12)")
    return np.array(y[:n_joints]), -np.array(info["lam"][n_vars : n_vars + n_task])


def kkt_residuals(
    jac: np.ndarray,
    task_vel: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    lam: np.ndarray,
    linear: np.ndarray | None = None,
    rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> dict[str, float]:
    """KKT residuals of (12) at ``(x, lam)`` for one arm (infinity norms), with the
    objective's linear term c if given (zero otherwise) and the inequality rows
    ``rows = (a, b, mu)`` (``a x <= b``, multipliers ``mu``) if given.

    - ``equality``: ``|J x - u|``; ``bound``: how far x leaves [lo, hi]; ``row`` (with
      ``rows`` only): the largest ``a_k x - b_k`` (0 if none is violated); ``primal``: the
      largest of these.
    - ``dual``: ``|x - P_[lo,hi](J^T lam - a^T mu - c)|``, the fixed-point form of
      stationarity, and how far a ``mu_k`` is below 0.
    - ``complementarity``: with the bound multipliers ``z = J^T lam - a^T mu - c - x`` split
      into its upper (z > 0) and lower (z < 0) parts, ``max_j |z_j| * (distance of x_j to
      that bound)``, and ``max_k |mu_k| |b_k - a_k x|``.
    """
    jac, x, lam = np.asarray(jac), np.asarray(x), np.asarray(lam)
    lo, hi = np.asarray(lo), np.asarray(hi)
    equality = float(np.max(np.abs(jac @ x - task_vel)))
    bound = float(max(np.max(lo - x), np.max(x - hi), 0.0))
    w = jac.T @ lam
    if linear is not None:
        w = w - linear
    row, sign, slackness = 0.0, 0.0, 0.0
    if rows is not None and len(rows[1]):
        a, b, mu = (np.asarray(v) for v in rows)
        w = w - a.T @ mu
        row = float(max(np.max(a @ x - b), 0.0))
        sign = float(max(-np.min(mu), 0.0))
        slackness = float(np.max(np.abs(mu) * np.abs(b - a @ x)))
    z = w - x
    slack = np.where(z > 0.0, np.abs(hi - x), np.abs(x - lo))
    residuals = {
        "primal": max(equality, bound, row),
        "equality": equality,
        "bound": bound,
        "dual": max(float(np.max(np.abs(x - np.clip(w, lo, hi)))), sign),
        "complementarity": max(float(np.max(np.abs(z) * slack)), slackness),
    }
    if rows is not None:
        residuals["row"] = row
    return residuals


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
    """Decide the arms that :func:`certify` left unsure exactly (daqp, with the QPs'
    inequality rows if any), in place: ``flags`` (N,) bool becomes :func:`infeasible_arms`."""
    for i in np.flatnonzero(flags):
        arm = (qps.jac[i], qps.task_vel[i], qps.lo[i], qps.hi[i])
        if qps.rows is None:
            x_i, _ = solve_exact(*arm)
        else:
            x_i, _, _ = solve_exact_rows(*arm, *qps.arm_rows(int(i)))
        flags[i] = x_i is None


@njit(cache=True, inline="always")
def certify(jac, u, lo, hi, x, tol, residual, unsure):
    """Fills ``residual`` (12a) and ``unsure``: neither ``x`` nor its least-norm correction
    ``x + J^T (J J^T)^-1 (u - J x)`` nor its pinned correction (:func:`_pinned_in_box`) is
    a feasible point of (12) to ``tol``. Returns the number of unsure arms (compiled:
    :func:`qp_checks` and the controller's kernel)."""
    n_arms, n_task, n_joints = jac.shape
    _residuals(jac, u, x, residual)
    gram, step = np.empty((n_task, n_task)), np.empty(n_task)
    n_unsure = 0
    for i in range(n_arms):
        outside = 0.0
        for j in range(n_joints):
            outside = max(outside, lo[i, j] - x[i, j], x[i, j] - hi[i, j])
        unsure[i] = not (residual[i] <= tol and outside <= tol)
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
        unsure[i] = not (in_box or _pinned_in_box(jac[i], u[i], lo[i], hi[i], x[i], tol))
    for i in range(n_arms):
        n_unsure += unsure[i]
    return n_unsure


@njit(cache=True, inline="always")
def _pinned_in_box(jac, u, lo, hi, x, tol):
    """Whether one arm's (12) has a feasible point to ``tol`` near ``x`` (m,): from ``x``
    clipped into the box, the least-norm correction onto ``J p = u`` over the joints not
    pinned, each joint that a correction takes out of the box pinned at that bound, until a
    correction stays in the box to ``tol`` and meets ``J p = u`` to
    :data:`EXACT_RESIDUAL_M_S` (certain; the residual is checked, as the free joints' Gram
    matrix can be singular to round-off) or fewer joints than task rows are left. (Plain
    loops: they compile faster than array expressions.)"""
    n_task, n_joints = jac.shape
    point, corrected = np.empty(n_joints), np.empty(n_joints)
    free = np.ones(n_joints, np.bool_)
    for j in range(n_joints):
        point[j] = min(max(x[j], lo[j]), hi[j])
    gram, step = np.empty((n_task, n_task)), np.empty(n_task)
    for _ in range(n_joints - n_task + 1):
        for r in range(n_task):
            acc = u[r]
            for j in range(n_joints):
                acc -= jac[r, j] * point[j]
            step[r] = acc
            for c in range(n_task):
                acc = 0.0
                for j in range(n_joints):
                    if free[j]:
                        acc += jac[r, j] * jac[c, j]
                gram[r, c] = acc
        if not _solve_in_place(gram, step):
            return False
        in_box = True
        for j in range(n_joints):
            corrected[j] = point[j]
            if not free[j]:
                continue
            for r in range(n_task):
                corrected[j] += jac[r, j] * step[r]
            if corrected[j] < lo[j] - tol or corrected[j] > hi[j] + tol:
                point[j] = lo[j] if corrected[j] < lo[j] else hi[j]
                free[j] = in_box = False
        if in_box:
            for r in range(n_task):  # the residual of (12b) at the corrected point
                acc = -u[r]
                for j in range(n_joints):
                    acc += jac[r, j] * corrected[j]
                if abs(acc) > EXACT_RESIDUAL_M_S:
                    return False
            return True
    return False


@njit(cache=True)
def certify_rows(jac, u, lo, hi, x, tol, rows, unsure):
    """:func:`certify`'s verdict for the arms with inequality rows (``rows``: ``a``, ``b``,
    ``n_rows`` as :class:`iiwa_coop.control.rnn.Rows`). Such an arm is certain if ``x``
    meets (12a), the box and its rows to ``tol``, or else if its least-norm correction onto
    ``J x = u`` and the rows that ``x`` meets with equality or violates (``a_k x >= b_k -
    tol``), ``x + M^T (M M^T)^-1 (r)``, does. Returns the number of unsure arms
    (compiled)."""
    n_arms = jac.shape[0]
    n_unsure = 0
    for i in range(n_arms):
        n_rows = rows.n_rows[i]
        if n_rows > 0:
            unsure[i] = not _meets_rows(
                jac[i], u[i], lo[i], hi[i], x[i], rows.a[i], rows.b[i], n_rows, tol
            )
            if unsure[i]:
                unsure[i] = not _corrected_meets_rows(
                    jac[i], u[i], lo[i], hi[i], x[i], rows.a[i], rows.b[i], n_rows, tol
                )
        n_unsure += unsure[i]
    return n_unsure


@njit(cache=True)
def _meets_rows(jac, u, lo, hi, x, a, b, n_rows, tol):
    """``x`` (m,) meets ``J x = u``, the box and the first ``n_rows`` rows to ``tol``."""
    worst = 0.0
    for r in range(jac.shape[0]):
        acc = -u[r]
        for j in range(x.size):
            acc += jac[r, j] * x[j]
        worst = max(worst, abs(acc))
    for j in range(x.size):
        worst = max(worst, lo[j] - x[j], x[j] - hi[j])
    for k in range(n_rows):
        acc = -b[k]
        for j in range(x.size):
            acc += a[k, j] * x[j]
        worst = max(worst, acc)
    return worst <= tol


@njit(cache=True)
def _corrected_meets_rows(jac, u, lo, hi, x, a, b, n_rows, tol):
    """The least-norm correction of ``x`` onto ``J x = u`` and its binding rows meets
    everything to ``tol`` (False where those rows are dependent)."""
    n_task, n_joints = jac.shape
    m = np.empty((n_task + n_rows, n_joints))
    rhs = np.empty(n_task + n_rows)
    n = 0
    for r in range(n_task):
        acc = u[r]
        for j in range(n_joints):
            m[n, j] = jac[r, j]
            acc -= jac[r, j] * x[j]
        rhs[n] = acc
        n += 1
    for k in range(n_rows):
        acc = b[k]
        for j in range(n_joints):
            acc -= a[k, j] * x[j]
        if acc <= tol:
            for j in range(n_joints):
                m[n, j] = a[k, j]
            rhs[n] = acc
            n += 1
    gram = np.empty((n, n))
    for r in range(n):
        for c in range(n):
            acc = 0.0
            for j in range(n_joints):
                acc += m[r, j] * m[c, j]
            gram[r, c] = acc
    step = rhs[:n].copy()
    if not _solve_in_place(gram, step):
        return False
    corrected = x.copy()
    for j in range(n_joints):
        for r in range(n):
            corrected[j] += m[r, j] * step[r]
    return _meets_rows(jac, u, lo, hi, corrected, a, b, n_rows, tol)


@njit(cache=True)
def _solve_in_place(a, b):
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


@njit(cache=True)
def kkt_into(jac, u, lo, hi, x, lam, linear, primal, dual, complementarity, rows=None):
    """Per arm, the KKT residuals of (12) at ``(x, lam)`` with the linear term ``linear``
    (N, m) and the inequality rows ``rows`` (``a``, ``b``, ``mu``, ``n_rows`` as
    :class:`iiwa_coop.control.rnn.Rows`; None for none) as :func:`kkt_residuals` defines
    them (infinity norms), into (N,) ``primal``, ``dual``, ``complementarity`` (compiled:
    the controller's telemetry)."""
    n_arms, n_task, n_joints = jac.shape
    for i in range(n_arms):
        worst, sign, row_slack = 0.0, 0.0, 0.0
        n_rows = 0
        if rows is not None:  # None: compiled without the rows (numba prunes it)
            n_rows = rows.n_rows[i]
            for k in range(n_rows):
                g = -rows.b[i, k]
                for j in range(n_joints):
                    g += rows.a[i, k, j] * x[i, j]
                worst = max(worst, g)
                sign = max(sign, -rows.mu[i, k])
                row_slack = max(row_slack, abs(rows.mu[i, k] * g))
        for r in range(n_task):
            acc = -u[i, r]
            for j in range(n_joints):
                acc += jac[i, r, j] * x[i, j]
            worst = max(worst, abs(acc))
        stationarity, slackness = 0.0, 0.0
        for j in range(n_joints):
            xj = x[i, j]
            worst = max(worst, lo[i, j] - xj, xj - hi[i, j])
            w = -linear[i, j]
            for r in range(n_task):
                w += jac[i, r, j] * lam[i, r]
            if rows is not None:
                for k in range(n_rows):
                    w -= rows.a[i, k, j] * rows.mu[i, k]
            stationarity = max(stationarity, abs(xj - min(max(w, lo[i, j]), hi[i, j])))
            z = w - xj
            slack = abs(hi[i, j] - xj) if z > 0.0 else abs(xj - lo[i, j])
            slackness = max(slackness, abs(z) * slack)
        primal[i], dual[i] = worst, max(stationarity, sign)
        complementarity[i] = max(slackness, row_slack)
