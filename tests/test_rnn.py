"""The QP (12), its bounds (12c) and the recurrent network (16) that solves it.

Truths used: daqp's optimum of (12), scipy's matrix exponential, independent RK4
integrations of (16) (both signs), finite differences of the DH chain, hand computations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from numba import njit

import iiwa_coop.control.qp as qp_module
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.eigen import orthonormalized_into, sym_eig_warm
from iiwa_coop.control.qp import (
    ArmQPs,
    certify,
    equality_residual,
    infeasible_arms,
    kkt_residuals,
    qp_checks,
    solve_exact,
)
from iiwa_coop.control.rnn import ProjectionRNN, _mode_functions
from iiwa_coop.errors import ConfigError, UsageError
from tests.qp_cases import ALPHA, ANGLE_MAX_RAD, QPCases, dh_flange, feasible_qps

EPS_S = 5e-5  # the paper's eps (Sec. V-A)
DT_S = 1e-3
SPEED_MAX_RAD_S = 0.7


def test_dh_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.5, 1.5, (4, 7))
    jac = dh_flange(q)[1]
    step = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = step
        fd = (dh_flange(q + dq)[0] - dh_flange(q - dq)[0]) / (2 * step)
        np.testing.assert_allclose(jac[:, :, j], fd, atol=1e-9)
    # at q = 0 Table 1's alphas (all +pi/2) fold the chain: z = 0.34 - 0.4 + 0.4 - 0.126
    np.testing.assert_allclose(dh_flange(np.zeros((1, 7)))[0][0], [0, 0, 0.214], atol=1e-15)


# ---------------------------------------------------------------------------------------
# 500 random feasible QPs with bounds active at the optimum
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def problems() -> QPCases:
    return feasible_qps(500, seed=12345)


def test_random_qps_have_active_bounds(problems: QPCases) -> None:
    # measured: 56.8 % of the problems have a bound active at the optimum (0.85 on average)
    assert problems.active.any(axis=1).mean() > 0.4
    kkt = problems.kkt_max(problems.x_star, problems.lam_star)
    assert kkt.max() < 1e-12  # daqp's solution, with lam in the RNN's sign convention


def test_rnn_converges_to_the_exact_optimum(problems: QPCases) -> None:
    """From rest, (16) reaches x* on all 500 QPs. The slowest mode has time constant
    eps / kappa_min with kappa_min = sigma_min(J_F)^2 as small as 2.6e-6 m^2 here (near-
    singular configurations): those need minutes of simulated time, which the exact
    integrator covers in a few steps. The time is doubled until the KKT residuals vanish."""
    qps = problems.qps
    net = ProjectionRNN(len(qps.jac), EPS_S)
    sim_time_s, chunk_s = 0.0, 0.01
    converged_at = np.full(len(qps.jac), np.nan)
    while sim_time_s < 1e4:
        net.advance(qps, chunk_s)
        sim_time_s += chunk_s
        kkt = problems.kkt_max(net.x, net.lam)
        converged_at[np.isnan(converged_at) & (kkt < 1e-12)] = sim_time_s
        if not np.isnan(converged_at).any():
            break
        chunk_s *= 2.0
    assert net.held_arms == 0
    # measured: half converge within 0.08 s, all by 655 s (kappa_min = 2.6e-6 m^2)
    assert not np.isnan(converged_at).any()
    assert np.abs(net.x - problems.x_star).max() < 1e-6  # measured 3.2e-12
    assert problems.kkt_max(net.x, net.lam).max() < 1e-6  # measured 7.3e-14


def rk4_network(qps: ArmQPs, sign: float, tau: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Independent RK4 of ``x' = -x + P(sign J^T lam)``, ``lam' = u - J x`` (tau = t / eps),
    from rest, vectorised over the arms. sign = +1 is (16) corrected, -1 as printed."""
    jac, u, lo, hi = qps.jac, qps.task_vel, qps.lo, qps.hi

    def rhs(x: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = sign * np.einsum("nij,ni->nj", jac, lam)
        return -x + np.clip(w, lo, hi), u - np.einsum("nij,nj->ni", jac, x)

    x, lam = np.zeros(lo.shape), np.zeros(u.shape)
    for _ in range(round(tau / h)):
        a1, b1 = rhs(x, lam)
        a2, b2 = rhs(x + h / 2 * a1, lam + h / 2 * b1)
        a3, b3 = rhs(x + h / 2 * a2, lam + h / 2 * b2)
        a4, b4 = rhs(x + h * a3, lam + h * b3)
        x = x + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        lam = lam + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    return x, lam


def test_printed_sign_fails_on_the_same_problems(problems: QPCases) -> None:
    """NOTES.md erratum 1: ``P(-J^T lam)`` as printed in (16a) never reaches x*; its lam
    keeps growing (x sticks to a corner of the box), while the corrected sign converges."""
    qps = problems.qps
    lam_100 = rk4_network(qps, -1.0, 100.0, 0.1)[1]
    x_200, lam_200 = rk4_network(qps, -1.0, 200.0, 0.1)
    err = np.abs(x_200 - problems.x_star).max(axis=1)
    growth = np.linalg.norm(lam_200, axis=1) / np.linalg.norm(lam_100, axis=1)
    # measured after 10 ms: |x - x*| >= 0.089 rad/s on every problem, median 0.82
    assert err.min() > 0.05
    assert np.median(growth) > 1.5  # measured: |lam| about doubles from 5 ms to 10 ms
    assert np.median(equality_residual(qps, x_200)) > 0.1  # measured 0.44 m/s
    corrected = ProjectionRNN(len(qps.jac), EPS_S)
    corrected.advance(qps, 200 * EPS_S)
    ok = np.abs(corrected.x - problems.x_star).max(axis=1)
    assert np.median(ok) < 0.02  # measured 6.2e-3 rad/s, still converging (slow modes)


def test_exact_integration_matches_independent_rk4(problems: QPCases) -> None:
    """One control period from rest (where the projection switches most), 50 QPs."""
    qps = ArmQPs(*(getattr(problems.qps, f)[:50] for f in ("jac", "task_vel", "lo", "hi")))
    x_rk4, lam_rk4 = rk4_network(qps, 1.0, DT_S / EPS_S, 0.01)
    net = ProjectionRNN(50, EPS_S)
    net.advance(qps, DT_S)
    assert net.steps.max() > 10  # the projection did switch
    # measured 1.7e-9 and 8.0e-9: RK4's own error (its order is lost at the switches)
    assert np.abs(net.x - x_rk4).max() < 1e-6
    assert np.abs(net.lam - lam_rk4).max() < 1e-6


def test_mode_functions_match_the_matrix_exponential() -> None:
    """The closed forms behind each exact step, against expm of the mode's ODE
    ``m'' + m' + kappa m = f`` across all branches (tiny kappa, kappa near 1/4, oscillatory;
    tiny to long steps)."""
    for kappa in (0.0, 1e-12, 1e-3, 0.1999999, 0.2, 0.24, 0.25, 0.2500001, 0.7, 1.5, 3.0):
        for tau in (1e-9, 1e-3, 0.2, 0.3, 1.0, 5.0, 20.0, 100.0):
            mat = np.array([[0, 1, 0, 0], [-kappa, -1, 1, 0], [0, 0, -1, 0], [0, 0, 0, 0.0]])
            const = mat.copy()
            const[1, 2], const[1, 3] = 0.0, 1.0
            impulse = scipy.linalg.expm(mat[:2, :2] * tau) @ [0.0, 1.0]
            ref = [
                impulse[0],
                impulse[1],
                (scipy.linalg.expm(const * tau) @ [0, 0, 0, 1.0])[0],
                (scipy.linalg.expm(mat * tau) @ [0, 0, 1.0, 0])[0],
            ]
            got = _mode_functions(kappa, tau)
            for g, r in zip(got, ref, strict=True):
                assert abs(g - r) <= 1e-12 * abs(r) + 1e-24, (kappa, tau, got, ref)


# ---------------------------------------------------------------------------------------
# A realistic sequence of control periods
# ---------------------------------------------------------------------------------------


def closed_loop_sequence(n_arms: int, n_periods: int, seed: int = 7) -> list[ArmQPs]:
    """Kinematic closed loop (as in the paper's simulations): each arm tracks a 0.1 m circle
    of period 1.5 s with ``u = v_d - 10 (p - p_d)``, fast enough that the 0.7 rad/s bounds
    bind on some arms, some of the time."""
    rng = np.random.default_rng(seed)
    q = 0.1 * rng.standard_normal((n_arms, 7)) + 1.0
    pos0 = dh_flange(q)[0]
    omega = 2 * np.pi / 1.5
    net = ProjectionRNN(n_arms, EPS_S)
    seq = []
    for k in range(n_periods):
        t = k * DT_S
        disp = 0.1 * np.array([np.cos(omega * t) - 1.0, np.sin(omega * t), 0.0])
        vel = 0.1 * omega * np.array([-np.sin(omega * t), np.cos(omega * t), 0.0])
        pos, jac = dh_flange(q)
        lo, hi = velocity_bounds(
            q, -ANGLE_MAX_RAD, ANGLE_MAX_RAD, -SPEED_MAX_RAD_S, SPEED_MAX_RAD_S, ALPHA
        )
        seq.append(ArmQPs(jac, vel - 10.0 * (pos - pos0 - disp), lo, hi))
        q = q + DT_S * net.advance(seq[-1], DT_S)
    return seq


def replay(seq: list[ArmQPs], step_s: float | None) -> np.ndarray:
    net = ProjectionRNN(len(seq[0].jac), EPS_S, step_s=step_s)
    out = np.array([net.advance(qps, DT_S).copy() for qps in seq])
    assert net.held_arms == 0
    return out


@njit(cache=True)
def _rhs(jac, u, lo, hi, x, lam, dx, dlam):
    """(16) corrected, in tau = t / eps, into dx and dlam."""
    for j in range(len(x)):
        w = 0.0
        for r in range(len(lam)):
            w += jac[r, j] * lam[r]
        dx[j] = -x[j] + min(max(w, lo[j]), hi[j])
    for r in range(len(lam)):
        acc = u[r]
        for j in range(len(x)):
            acc -= jac[r, j] * x[j]
        dlam[r] = acc


@njit(cache=True)
def _rk4_replay(jac, u, lo, hi, tau_period, h):
    """RK4 of (16) over a sequence of held QPs, from rest; x at the end of every period."""
    n_periods, n_arms, n_task, n_joints = jac.shape
    out = np.zeros((n_periods, n_arms, n_joints))
    kx, kl = np.zeros((4, n_joints)), np.zeros((4, n_task))
    xs, ls = np.zeros(n_joints), np.zeros(n_task)
    for i in range(n_arms):
        x, lam = np.zeros(n_joints), np.zeros(n_task)
        for k in range(n_periods):
            args = (jac[k, i], u[k, i], lo[k, i], hi[k, i])
            for _ in range(round(tau_period / h)):
                _rhs(*args, x, lam, kx[0], kl[0])
                for stage, frac in ((1, 0.5), (2, 0.5), (3, 1.0)):
                    xs[:] = x + frac * h * kx[stage - 1]
                    ls[:] = lam + frac * h * kl[stage - 1]
                    _rhs(*args, xs, ls, kx[stage], kl[stage])
                x += h / 6 * (kx[0] + 2 * kx[1] + 2 * kx[2] + kx[3])
                lam += h / 6 * (kl[0] + 2 * kl[1] + 2 * kl[2] + kl[3])
            out[k, i] = x
    return out


@pytest.fixture(scope="module")
def sequence() -> list[ArmQPs]:
    return closed_loop_sequence(10, 50)


def test_step_halving_over_fifty_control_periods(sequence: list[ArmQPs]) -> None:
    x_cap = replay(sequence, DT_S / 4)
    x_half = replay(sequence, DT_S / 8)
    x_free = replay(sequence, None)
    at_bound = np.array(
        [
            np.isclose(x, s.lo, 0, 1e-12) | np.isclose(x, s.hi, 0, 1e-12)
            for x, s in zip(x_free, sequence, strict=True)
        ]
    )
    # measured: a bound holds in 38 % of the arm-periods; 6 changes of an arm's active set
    assert 0.1 < at_bound.any(axis=2).mean() < 0.9
    assert (at_bound[1:] != at_bound[:-1]).any(axis=2).sum() >= 3
    assert np.abs(x_cap - x_half).max() < 1e-6  # measured 1e-15: exact up to round-off
    assert np.abs(x_free - x_half).max() < 1e-6
    stack = [np.array([getattr(s, f) for s in sequence]) for f in ("jac", "task_vel", "lo", "hi")]
    x_rk4 = _rk4_replay(*stack, DT_S / EPS_S, 0.01)
    assert np.abs(x_free - x_rk4).max() < 1e-6  # independent integrator; measured 3.5e-9


def test_advance_is_deterministic(sequence: list[ArmQPs]) -> None:
    assert np.array_equal(replay(sequence, None), replay(sequence, None))


# ---------------------------------------------------------------------------------------
# Bounds (12c), residuals, feasibility
# ---------------------------------------------------------------------------------------


def test_velocity_bounds_by_hand() -> None:
    q = np.array([[0.0, 1.45, -1.45, 1.5, 1.6, 1.2, -1.2]])
    lo, hi = velocity_bounds(q, -1.5, 1.5, -0.7, 0.7, 7.0)
    # hi: speed branch, angle branch 7 * 0.05, ..., at the limit, beyond it (7 * -0.1)
    np.testing.assert_allclose(hi[0], [0.7, 0.35, 0.7, 0.0, -0.7, 0.7, 0.7], atol=1e-15)
    np.testing.assert_allclose(lo[0], [-0.7, -0.7, -0.35, -0.7, -0.7, -0.7, -0.7], atol=1e-15)
    # per-joint limits, and (N, 7) arrays broadcast the same way as scalars
    lo2, hi2 = velocity_bounds(np.zeros((2, 7)), -np.arange(1, 8) * 0.01, 0.05, -1.0, 1.0, 2.0)
    np.testing.assert_allclose(lo2, np.tile(-np.arange(1, 8) * 0.02, (2, 1)))
    np.testing.assert_allclose(hi2, 0.1)
    lo3, hi3 = velocity_bounds(q, np.full((1, 7), -1.5), 1.5, -0.7, np.full(7, 0.7), 7.0)
    np.testing.assert_array_equal(lo3, lo)
    np.testing.assert_array_equal(hi3, hi)


@pytest.mark.parametrize(
    ("args", "key"),
    [
        ((-1.5, 1.5, -0.7, 0.7, 0.0), "alpha"),
        ((1.5, -1.5, -0.7, 0.7, 7.0), "joint_min"),
        ((-1.5, 1.5, 0.7, -0.7, 7.0), "vel_min"),
        ((-1.5, np.full(7, 1.5), -0.7, 0.7, np.nan), "alpha"),
    ],
)
def test_velocity_bounds_rejects_bad_limits(args: tuple, key: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{key}: got"):
        velocity_bounds(np.zeros((1, 7)), *args)


@pytest.mark.parametrize("alpha_dt", [0.5, 1.0])
def test_escape_velocity_keeps_joints_in_range(alpha_dt: float) -> None:
    """Any x in [lo, hi] (extremes included), Euler-integrated with alpha dt <= 1."""
    rng = np.random.default_rng(5)
    q = rng.uniform(-ANGLE_MAX_RAD, ANGLE_MAX_RAD, (50, 7))
    dt_s = alpha_dt / ALPHA
    worst = 0.0
    for _ in range(300):
        lo, hi = velocity_bounds(q, -ANGLE_MAX_RAD, ANGLE_MAX_RAD, -5.0, 5.0, ALPHA)
        pick = rng.choice([0.0, 1.0, 0.5, rng.uniform()], size=q.shape)
        q = q + dt_s * (lo + pick * (hi - lo))
        worst = max(worst, np.abs(q).max())
    assert worst <= ANGLE_MAX_RAD + 1e-12
    assert worst > ANGLE_MAX_RAD - 1e-3  # the limits were reached, not avoided


def test_escape_velocity_overshoots_when_alpha_dt_exceeds_one() -> None:
    q = np.full((1, 7), 1.4)
    hi = velocity_bounds(q, -ANGLE_MAX_RAD, ANGLE_MAX_RAD, -5.0, 5.0, ALPHA)[1]
    assert (q + (2.0 / ALPHA) * hi).max() > ANGLE_MAX_RAD  # 1.6 rad: the bound needs dt


def test_equality_residual_by_hand() -> None:
    jac = np.zeros((2, 3, 7))
    jac[:, 0, 0], jac[:, 1, 1], jac[:, 2, 2] = 1.0, 2.0, 3.0
    x = np.ones((2, 7))
    u = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]])
    qps = ArmQPs(jac, u, -np.ones((2, 7)), np.ones((2, 7)))
    # J x = (1, 2, 3): residuals |(0, 0, 3)| = 3 and |(1, 2, 3)| = sqrt(14)
    np.testing.assert_allclose(equality_residual(qps, x), [3.0, math.sqrt(14.0)], rtol=1e-15)


def test_kkt_residuals_vanish_at_the_exact_solution(problems: QPCases) -> None:
    q = problems.qps
    i = int(np.flatnonzero(problems.active.any(axis=1))[0])
    args = (q.jac[i], q.task_vel[i], q.lo[i], q.hi[i])
    res = kkt_residuals(*args, problems.x_star[i], problems.lam_star[i])
    assert set(res) == {"primal", "equality", "bound", "dual", "complementarity"}
    assert max(res.values()) < 1e-12
    # a wrong multiplier shows up as a dual residual, a wrong x as a primal one
    assert kkt_residuals(*args, problems.x_star[i], -problems.lam_star[i])["dual"] > 1e-3
    off = problems.x_star[i] + 1e-3
    assert kkt_residuals(*args, off, problems.lam_star[i])["primal"] > 1e-4


def test_solve_exact_reports_infeasible() -> None:
    jac = np.hstack([np.eye(3), np.zeros((3, 4))])
    x, lam = solve_exact(jac, np.array([1.0, 0.0, 0.0]), -0.5 * np.ones(7), 0.5 * np.ones(7))
    assert x is None and lam is None


def test_infeasible_arms_checks_only_the_suspects(monkeypatch: pytest.MonkeyPatch) -> None:
    jac = np.tile(np.hstack([np.eye(3), 0.5 * np.eye(3), np.ones((3, 1))])[None], (3, 1, 1))
    u = np.array([[0.1, 0.0, -0.1], [5.0, 0.0, 0.0], [0.0, 0.2, 0.0]])
    lo, hi = -0.5 * np.ones((3, 7)), 0.5 * np.ones((3, 7))
    qps = ArmQPs(jac, u, lo, hi)
    x = np.zeros((3, 7))
    x[0] = solve_exact(jac[0], u[0], lo[0], hi[0])[0]  # arm 0 solved; arm 2 not yet, but
    # its least-norm correction from x = 0 lies in the box: a certificate without daqp
    calls = []

    def counting(*args):
        calls.append(1)
        return solve_exact(*args)

    monkeypatch.setattr(qp_module, "solve_exact", counting)
    np.testing.assert_array_equal(infeasible_arms(qps, x), [False, True, False])
    assert len(calls) == 1  # arm 1 only: arms 0 and 2 passed the cheap tests


@pytest.mark.parametrize(("scale", "n_feasible", "n_least_norm"), [(1.0, 500, 216), (1.5, 75, 0)])
def test_the_pinned_correction_certifies_without_daqp_and_never_wrongly(
    problems: QPCases, scale: float, n_feasible: int, n_least_norm: int
) -> None:
    """The 500 QPs with u scaled by ``scale`` (daqp: ``n_feasible`` have a solution), from
    the box-clipped pseudo-inverse point: certify never calls an arm certain that daqp
    finds infeasible, and certifies 498 and 73 of the feasible ones, where the least-norm
    correction alone (x + J^T (J J^T)^-1 (u - J x) in the box) certifies ``n_least_norm``:
    the correction over the joints left free once those it pushes out are pinned at their
    bounds."""
    q = problems.qps
    u = q.task_vel * scale
    x = np.clip(np.einsum("nij,nj->ni", np.linalg.pinv(q.jac), u), q.lo, q.hi)
    residual, unsure = np.empty(len(x)), np.empty(len(x), dtype=np.bool_)
    certify(q.jac, u, q.lo, q.hi, x, 1e-6, residual, unsure)
    feasible = [solve_exact(q.jac[i], u[i], q.lo[i], q.hi[i])[0] is not None for i in range(len(x))]
    gram = np.einsum("nij,nkj->nik", q.jac, q.jac)
    step = np.linalg.solve(gram, (u - np.einsum("nij,nj->ni", q.jac, x))[..., None])[..., 0]
    corrected = x + np.einsum("nij,ni->nj", q.jac, step)
    least_norm = np.all((corrected >= q.lo - 1e-6) & (corrected <= q.hi + 1e-6), axis=1)
    assert sum(feasible) == n_feasible and least_norm.sum() == n_least_norm
    assert not np.any(~unsure & ~np.array(feasible))
    assert (~unsure).sum() == {1.0: 498, 1.5: 73}[scale]


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ConfigError, match=r"^eps: got"):
        ProjectionRNN(2, 0.0)
    with pytest.raises(ConfigError, match=r"^n_arms: got"):
        ProjectionRNN(0, EPS_S)
    with pytest.raises(UsageError, match=r"^ArmQPs.task_vel: got .*; expected shape"):
        ArmQPs(np.zeros((2, 3, 7)), np.zeros((2, 2)), np.zeros((2, 7)), np.zeros((2, 7)))
    net = ProjectionRNN(2, EPS_S)
    lo = -np.ones((2, 7))
    lo[1, 3] = 2.0
    with pytest.raises(ConfigError, match=r"^ArmQPs.lo: got .*\(arm 1\)"):
        net.advance(ArmQPs(np.ones((2, 3, 7)), np.zeros((2, 3)), lo, np.ones((2, 7))), DT_S)
    with pytest.raises(ConfigError, match=r"^ArmQPs.jac: got"):
        net.advance(
            ArmQPs(np.ones((3, 3, 7)), np.zeros((3, 3)), -np.ones((3, 7)), np.ones((3, 7))), DT_S
        )


def test_qp_checks_are_the_residual_and_the_exact_verdict(problems: QPCases) -> None:
    """On the 500 QPs, at x* nudged (certificate by correction), at x = 0 with u scaled
    beyond reach (infeasible), and mixed: qp_checks gives equality_residual, and its
    infeasible flags are daqp's verdict on the QP itself."""
    q = problems.qps
    rng = np.random.default_rng(2)
    far = ArmQPs(q.jac, q.task_vel * rng.choice([1.0, 30.0], size=(len(q.jac), 1)), q.lo, q.hi)
    for qps, x in ((q, problems.x_star + 1e-5), (far, np.zeros_like(problems.x_star))):
        residual, infeasible = qp_checks(qps, x)
        np.testing.assert_array_equal(residual, equality_residual(qps, x))
        np.testing.assert_array_equal(infeasible, infeasible_arms(qps, x))
        exact = [
            solve_exact(qps.jac[i], qps.task_vel[i], qps.lo[i], qps.hi[i])[0] is None
            for i in range(len(x))
        ]
        np.testing.assert_array_equal(infeasible, exact)
    assert 50 < infeasible.sum() < 450  # both verdicts occur


def test_a_singular_jacobian_goes_to_the_exact_check(monkeypatch: pytest.MonkeyPatch) -> None:
    """J with two equal rows: J J^T is singular, the least-norm correction is undefined,
    so the arm is decided by daqp (feasible here: u lies in J's range)."""
    jac = np.zeros((1, 3, 7))
    jac[0, 0, 0] = jac[0, 1, 0] = 1.0
    jac[0, 2, 1] = 1.0
    qps = ArmQPs(jac, np.array([[0.1, 0.1, 0.2]]), -np.ones((1, 7)), np.ones((1, 7)))
    calls = []

    def counting(*args):
        calls.append(1)
        return solve_exact(*args)

    monkeypatch.setattr(qp_module, "solve_exact", counting)
    residual, infeasible = qp_checks(qps, np.zeros((1, 7)))
    np.testing.assert_allclose(residual, [math.sqrt(0.06)], rtol=1e-15)
    assert not infeasible[0] and len(calls) == 1


def test_unchecked_qps_keep_the_arrays_given(problems: QPCases) -> None:
    q = problems.qps
    fast = ArmQPs.unchecked(q.jac, q.task_vel, q.lo, q.hi)
    assert fast.jac is q.jac and fast.task_vel is q.task_vel and fast.lo is q.lo
    assert fast.hi is q.hi


def test_the_warm_basis_stays_orthonormal_to_round_off() -> None:
    """The warm-started 3 x 3 eigenproblem of a piece (eigen.sym_eig_warm) from a basis
    off by 1e-9 (|B^T B - I|) returns one orthonormal to a few eps, and keeps it so over
    20 000 pieces of a slowly turning Jacobian, a joint freed and clipped in turn: K = V
    diag V^T to round-off throughout. One Newton-Schulz step (orthonormalized_into) takes
    an error e to about e^2."""
    rng = np.random.default_rng(3)
    eps = float(np.finfo(np.float64).eps)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    drifted = q + 1e-9 * rng.standard_normal((3, 3))
    fixed, gram = np.empty((3, 3)), np.empty((3, 3))
    orthonormalized_into(drifted, gram, fixed)
    assert np.abs(drifted.T @ drifted - np.eye(3)).max() > 1e-10
    assert np.abs(fixed.T @ fixed - np.eye(3)).max() < 4 * eps
    jac0 = dh_flange(np.full((1, 7), 1.0))[1][0]
    turn = 1e-4 * rng.standard_normal((3, 7))
    basis, a, v, jtb = drifted.copy(), np.empty((3, 3)), np.empty((3, 3)), np.empty((7, 3))
    worst = 0.0
    for k in range(20_000):
        jac = jac0 + math.sin(1e-3 * k) * turn
        mode = np.zeros(7, np.int64)
        mode[k % 7] = (k // 7) % 3 - 1
        sym_eig_warm(jac, mode, basis, jtb, a, v)
        worst = max(worst, np.abs(basis.T @ basis - np.eye(3)).max())
        if k % 1000 == 0:
            free = jac[:, mode == 0]
            np.testing.assert_allclose(
                v @ np.diag(np.diag(a)) @ v.T, free @ free.T, rtol=0, atol=64 * eps * 10
            )
    assert worst < 8 * eps, worst  # measured 4 eps
