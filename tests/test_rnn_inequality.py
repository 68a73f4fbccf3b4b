"""The QP (12) with inequality rows ``A_i x_i <= b_i`` and the primal-dual network that
solves it (:func:`iiwa_coop.control.rnn.advance_rows_arm`).

Truths used: daqp's optimum of the same QP (:func:`iiwa_coop.control.qp.solve_exact_rows`),
the KKT conditions, an independent RK4 integration of the network, the paper's network
itself (bit for bit when there are no rows).
"""

from __future__ import annotations

import numpy as np
import pytest

from iiwa_coop.control.qp import ArmQPs, Inequalities, kkt_residuals, solve_exact_rows
from iiwa_coop.control.rnn import ProjectionRNN
from tests.qp_cases import dh_flange, feasible_qps
from tests.test_rnn import DT_S, EPS_S, closed_loop_sequence

MAX_ROWS = 3


class RowProblems:
    """500 QPs (12) of :func:`tests.qp_cases.feasible_qps` with 1 to 3 rows ``a x <= b`` each,
    rows shaped like the dampers (``a = n^T J_p``, a unit vector times a point Jacobian of
    the DH chain): each cuts the problem's own optimum off by up to 5 cm/s, one in five is
    moved 1 m/s away (inactive); a problem is kept where daqp finds the rows feasible and
    one of them active (``mu > 1e-6``)."""

    def __init__(self, n: int, seed: int) -> None:
        base = feasible_qps(2 * n, seed=12345)
        rng = np.random.default_rng(seed)
        q = base.qps
        picked, a, b, count, x_star, lam_star, mu_star = [], [], [], [], [], [], []
        for i in range(len(q.jac)):
            if len(picked) == n:
                break
            n_rows = int(rng.integers(1, MAX_ROWS + 1))
            jp = dh_flange(rng.uniform(-1.5, 1.5, (n_rows, 7)))[1]
            rows_a = np.einsum("kr,krj->kj", rng.standard_normal((n_rows, 3)), jp)
            cut = rng.uniform(0.0, 0.05, n_rows) * np.linalg.norm(rows_a, axis=1)
            rows_b = rows_a @ base.x_star[i] - cut + (rng.random(n_rows) < 0.2)
            x, lam, mu = solve_exact_rows(q.jac[i], q.task_vel[i], q.lo[i], q.hi[i], rows_a, rows_b)
            if x is None or mu is None or mu.max() <= 1e-6:
                continue
            picked.append(i)
            pad = MAX_ROWS - n_rows
            a.append(np.pad(rows_a, ((0, pad), (0, 0))))
            b.append(np.pad(rows_b, (0, pad)))
            count.append(n_rows)
            x_star.append(x)
            lam_star.append(lam)
            mu_star.append(np.pad(mu, (0, pad)))
        assert len(picked) == n
        rows = Inequalities(np.array(a), np.array(b), np.array(count, dtype=np.int64))
        sel = np.array(picked)
        self.qps = ArmQPs(q.jac[sel], q.task_vel[sel], q.lo[sel], q.hi[sel], rows=rows)
        self.x_star, self.lam_star, self.mu_star = (
            np.array(v) for v in (x_star, lam_star, mu_star)
        )
        self.unconstrained = base.x_star[sel]

    def kkt_max(self, x: np.ndarray, lam: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """(N,) the largest of the primal, dual and complementarity residuals."""
        q = self.qps
        assert q.rows is not None
        out = []
        for i in range(len(x)):
            a, b = q.rows.arm(i)
            rows = (a, b, mu[i, : len(b)])
            r = kkt_residuals(q.jac[i], q.task_vel[i], q.lo[i], q.hi[i], x[i], lam[i], None, rows)
            out.append(max(r["primal"], r["dual"], r["complementarity"]))
        return np.array(out)


@pytest.fixture(scope="module")
def problems() -> RowProblems:
    return RowProblems(500, seed=2020)


def test_rows_are_active_and_move_the_optimum(problems: RowProblems) -> None:
    # every problem has an active row (mu > 1e-6); the rows move the optimum by a median
    # of 0.05 rad/s (measured), and daqp's point is a KKT point of the QP with the rows
    assert (problems.mu_star.max(axis=1) > 1e-6).all()
    moved = np.abs(problems.x_star - problems.unconstrained).max(axis=1)
    assert np.median(moved) > 1e-2
    assert problems.kkt_max(problems.x_star, problems.lam_star, problems.mu_star).max() < 1e-11


def test_network_converges_to_daqp_with_rows(problems: RowProblems) -> None:
    """From rest, the primal-dual network reaches daqp's optimum on all 500 QPs with active
    rows: x, lam and mu. As for (16) alone (tests/test_rnn.py), the slowest modes
    (``eps / kappa_min``, an active set of rows and equality that is nearly singular) need
    long simulated times, which the exact integrator covers in a few steps: the time is
    doubled until the KKT residuals are below 1e-11."""
    qps = problems.qps
    net = ProjectionRNN(len(qps.jac), EPS_S)
    sim_time_s, chunk_s = 0.0, 0.01
    while sim_time_s < 1e9:
        net.advance(qps, chunk_s)
        sim_time_s += chunk_s
        if problems.kkt_max(net.x, net.lam, net.mu).max() < 1e-11:
            break
        chunk_s *= 2.0
    assert net.held_arms == 0
    # measured: half converge (KKT < 1e-11) by 0.31 s, all by 4.2e4 s (one problem whose
    # lam is 7e3 1/(m s)); then x is within 4.6e-11 rad/s of daqp's, mu within 5.4e-9
    assert np.abs(net.x - problems.x_star).max() < 1e-6
    assert np.abs(net.mu - problems.mu_star).max() < 1e-6
    assert np.abs(net.lam - problems.lam_star).max() < 1e-5  # measured 2.0e-7
    assert problems.kkt_max(net.x, net.lam, net.mu).max() < 1e-11
    assert (net.mu >= 0.0).all()


def _rhs(jac, u, lo, hi, a, b, x, lam, mu):
    """The network in tau = t / eps, vectorised over arms (mu's projection applied by the
    caller after each step)."""
    w = np.einsum("nij,ni->nj", jac, lam) - np.einsum("nkj,nk->nj", a, mu)
    g = np.einsum("nkj,nj->nk", a, x) - b
    dmu = np.where((mu > 0.0) | (g > 0.0), g, 0.0)
    return -x + np.clip(w, lo, hi), u - np.einsum("nij,nj->ni", jac, x), dmu


def test_exact_integration_matches_independent_rk4(problems: RowProblems) -> None:
    """One control period from rest, 50 QPs: the exact piecewise integration against RK4
    (``h = eps / 100``) of the same network, its multipliers clamped at 0 after each step."""
    n = 50
    q = problems.qps
    assert q.rows is not None
    mask = np.arange(MAX_ROWS) < q.rows.count[:n, None]  # unused slots: zero rows, b = 1
    a = np.where(mask[..., None], q.rows.a[:n], 0.0)
    b = np.where(mask, q.rows.b[:n], 1.0)
    args = (q.jac[:n], q.task_vel[:n], q.lo[:n], q.hi[:n], a, b)
    x, lam, mu = np.zeros((n, 7)), np.zeros((n, 3)), np.zeros((n, MAX_ROWS))
    h = 0.01
    for _ in range(round(DT_S / EPS_S / h)):
        k1 = _rhs(*args, x, lam, mu)
        k2 = _rhs(*args, *(v + h / 2 * d for v, d in zip((x, lam, mu), k1, strict=True)))
        k3 = _rhs(*args, *(v + h / 2 * d for v, d in zip((x, lam, mu), k2, strict=True)))
        k4 = _rhs(*args, *(v + h * d for v, d in zip((x, lam, mu), k3, strict=True)))
        x, lam, mu = (
            v + h / 6 * (d1 + 2 * d2 + 2 * d3 + d4)
            for v, d1, d2, d3, d4 in zip((x, lam, mu), k1, k2, k3, k4, strict=True)
        )
        mu = np.maximum(mu, 0.0)
    sub = ArmQPs(*args[:4], rows=Inequalities(q.rows.a[:n], q.rows.b[:n], q.rows.count[:n]))
    net = ProjectionRNN(n, EPS_S)
    net.advance(sub, DT_S)
    assert net.steps.max() > 10  # the projection and the rows did switch
    assert (mu.max(axis=1) > 0.0).mean() > 0.5  # rows active within the period
    # measured 3.0e-8 (x), 8.2e-8 (mu), 1.5e-7 (lam): RK4's own error, its order lost
    # at the switches (92 exact steps in the busiest arm, rows active in 80 % of the QPs)
    assert np.abs(net.x - x).max() < 1e-5
    assert np.abs(net.mu - mu[:, :MAX_ROWS]).max() < 1e-5
    assert np.abs(net.lam - lam).max() < 1e-4


def test_no_rows_is_the_paper_network_bit_for_bit() -> None:
    """Rows with count 0 take the rows' code path and give (16)'s commands to the bit,
    over 50 closed-loop periods on 10 arms (bounds binding and switching)."""
    seq = closed_loop_sequence(10, 50)
    plain, empty = ProjectionRNN(10, EPS_S), ProjectionRNN(10, EPS_S)
    none = Inequalities(np.zeros((10, 2, 7)), np.zeros((10, 2)), np.zeros(10, dtype=np.int64))
    for qps in seq:
        x_plain = plain.advance(qps, DT_S).copy()
        with_rows = ArmQPs.unchecked(qps.jac, qps.task_vel, qps.lo, qps.hi, None, none)
        assert np.array_equal(empty.advance(with_rows, DT_S), x_plain)
        assert np.array_equal(empty.lam, plain.lam)


def test_inactive_rows_leave_the_command_unchanged() -> None:
    """Rows that never bind (b far above a x) give the same command to round-off."""
    seq = closed_loop_sequence(10, 50)
    plain, loose = ProjectionRNN(10, EPS_S), ProjectionRNN(10, EPS_S)
    rng = np.random.default_rng(4)
    rows = Inequalities(
        rng.standard_normal((10, 2, 7)), np.full((10, 2), 100.0), np.full(10, 2, np.int64)
    )
    worst = 0.0
    for qps in seq:
        x_plain = plain.advance(qps, DT_S).copy()
        with_rows = ArmQPs.unchecked(qps.jac, qps.task_vel, qps.lo, qps.hi, None, rows)
        worst = max(worst, float(np.abs(loose.advance(with_rows, DT_S) - x_plain).max()))
    assert worst < 1e-12  # measured 0.0
    assert (loose.mu == 0.0).all()
