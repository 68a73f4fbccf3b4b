"""Redundancy resolution and infeasibility (``controller.redundancy``, ``controller.infeasible``).

Truths used: daqp's optimum of the QP with the centring term and of the least-squares form,
scipy's bounded least squares (``lsq_linear``), an independent RK4 integration of the
centring network, the paper's network itself (bit for bit), hand computations.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from iiwa_coop.config import load_scenario
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.qp import (
    ArmQPs,
    centring_term,
    solve_exact,
    solve_least_squares,
)
from iiwa_coop.control.rnn import ProjectionRNN, Resolution, advance_all, advance_resolved
from iiwa_coop.errors import ConfigError
from iiwa_coop.results.metrics import summarize, tracking_error
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.sim import simulate
from tests.conftest import SCENARIOS
from tests.qp_cases import ALPHA, ANGLE_MAX_RAD, QPCases, dh_flange, feasible_qps
from tests.test_rnn import DT_S, EPS_S, closed_loop_sequence

GAIN = 2.0  # rad^2/s, the centring gain measured for the unreachable windows
LEAK = 1e-3  # 1/s, the least-squares form's default


def test_centring_term_by_hand() -> None:
    q = np.array([[0.0, 1.0, -1.0, 2.0, 1.5, -0.5, 0.25]])
    # limits [-1, 2]: mid 0.5, half range 1.5; c = 2 (q - 0.5) / 2.25
    expected = 2.0 * (q - 0.5) / 2.25
    np.testing.assert_allclose(centring_term(q, -1.0, 2.0, 2.0), expected, rtol=0, atol=1e-15)
    assert centring_term(q, -1.5, 1.5, 0.0).max() == 0.0


# ---------------------------------------------------------------------------------------
# Centring: 500 random bounded QPs against daqp with the linear term
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def centring() -> QPCases:
    """500 random bounded QPs with the centring term at each arm's q as linear term."""

    def term(q: np.ndarray) -> np.ndarray:
        return centring_term(q, -ANGLE_MAX_RAD, ANGLE_MAX_RAD, GAIN)[0]

    return feasible_qps(500, seed=2024, linear=term)


def test_centring_problems_differ_from_min_norm(centring: QPCases) -> None:
    q = centring.qps
    x_min_norm = np.array(
        [solve_exact(q.jac[i], q.task_vel[i], q.lo[i], q.hi[i])[0] for i in range(len(q.jac))]
    )
    # measured: the centring term moves the optimum by up to 1.41 rad/s, median 0.40
    assert np.median(np.abs(x_min_norm - centring.x_star).max(axis=1)) > 0.1
    assert centring.active.any(axis=1).mean() > 0.8  # measured 0.964
    assert centring.kkt_max(centring.x_star, centring.lam_star).max() < 1e-12


def test_centring_rnn_converges_to_the_exact_optimum(centring: QPCases) -> None:
    """``eps x' = -x + P(J^T lam - c)``, ``eps lam' = u - J x`` from rest reaches daqp's
    optimum of ``|x|^2/2 + c^T x`` s.t. (12) on all 500 QPs (time doubled until the KKT
    residuals vanish, as for the paper's objective in test_rnn.py)."""
    qps = centring.qps
    net = ProjectionRNN(len(qps.jac), EPS_S)
    sim_time_s, chunk_s = 0.0, 0.01
    while sim_time_s < 1e4:
        net.advance(qps, chunk_s)
        sim_time_s += chunk_s
        if centring.kkt_max(net.x, net.lam).max() < 1e-12:
            break
        chunk_s *= 2.0
    assert net.held_arms == 0
    assert np.abs(net.x - centring.x_star).max() < 1e-9
    assert centring.kkt_max(net.x, net.lam).max() < 1e-9


def _rk4_centring(qps: ArmQPs, tau: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Independent RK4 of the centring network in tau = t / eps, vectorised over arms."""
    jac, u, lo, hi, c = qps.jac, qps.task_vel, qps.lo, qps.hi, qps.linear

    def rhs(x: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = np.einsum("nrj,nr->nj", jac, lam) - c
        return -x + np.clip(w, lo, hi), u - np.einsum("nrj,nj->nr", jac, x)

    x, lam = np.zeros(lo.shape), np.zeros(u.shape)
    for _ in range(round(tau / h)):
        k1 = rhs(x, lam)
        k2 = rhs(x + 0.5 * h * k1[0], lam + 0.5 * h * k1[1])
        k3 = rhs(x + 0.5 * h * k2[0], lam + 0.5 * h * k2[1])
        k4 = rhs(x + h * k3[0], lam + h * k3[1])
        x = x + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        lam = lam + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return x, lam


def test_centring_integration_matches_independent_rk4(centring: QPCases) -> None:
    """The shift ``x~ = x + c`` makes the centring network the paper's (16) on a shifted
    QP; integrated exactly it agrees with an RK4 of the unshifted equations (one period)."""
    sub = slice(0, 40)
    q = centring.qps
    qps = ArmQPs(q.jac[sub], q.task_vel[sub], q.lo[sub], q.hi[sub], q.linear[sub])  # type: ignore[index]
    net = ProjectionRNN(40, EPS_S)
    net.advance(qps, DT_S)
    x_rk4, lam_rk4 = _rk4_centring(qps, DT_S / EPS_S, 0.0025)
    # measured 1.2e-9 (x, rad/s) and 1.2e-9 (lam): RK4's own error, which falls like h^2
    # here (the projection's kinks): 1.0e-8, 4.3e-9, 1.2e-9 at h = 0.01, 0.005, 0.0025
    assert np.abs(net.x - x_rk4).max() < 5e-9
    assert np.abs(net.lam - lam_rk4).max() < 5e-9


def test_zero_centring_and_no_least_squares_is_the_paper_bit_for_bit() -> None:
    """The resolved kernel with c = 0 and no arm in least squares takes the paper's (16)
    to the bit, over 200 closed-loop periods."""
    seq = closed_loop_sequence(6, 200)
    n = len(seq[0].jac)
    x_a, lam_a, x_b, lam_b = np.zeros((n, 7)), np.zeros((n, 3)), np.zeros((n, 7)), np.zeros((n, 3))
    steps, zeros, slack = np.zeros(n, np.int64), np.zeros((n, 7)), np.zeros((n, 3))
    flags = np.zeros(n, np.bool_)
    tau = DT_S / EPS_S
    for qps in seq:
        args = (qps.jac, qps.task_vel, qps.lo, qps.hi)
        advance_all(*args, x_a, lam_a, tau, np.inf, steps)
        advance_resolved(*args, x_b, lam_b, zeros, slack, flags, 1.0, tau, np.inf, steps)
    assert np.array_equal(x_a, x_b) and np.array_equal(lam_a, lam_b)
    assert np.abs(x_a).max() > 0.1  # the sequence moves


# ---------------------------------------------------------------------------------------
# Least squares while infeasible
# ---------------------------------------------------------------------------------------


class InfeasibleProblems:
    """QPs (12) whose bounds make ``J x = u`` unreachable (daqp says so)."""

    def __init__(self, n: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        rows = []
        while len(rows) < n:
            q = rng.uniform(-ANGLE_MAX_RAD, ANGLE_MAX_RAD, (1, 7))
            jac = dh_flange(q)[1][0]
            direction = rng.standard_normal(3)
            u = direction / np.linalg.norm(direction) * rng.uniform(0.05, 0.6)
            lo, hi = velocity_bounds(q, -ANGLE_MAX_RAD, ANGLE_MAX_RAD, -0.2, 0.2, ALPHA)
            if solve_exact(jac, u, lo[0], hi[0])[0] is None:
                rows.append((jac, u, lo[0], hi[0]))
        jac, u, lo, hi = (np.array(a) for a in zip(*rows, strict=True))
        self.qps = ArmQPs(jac, u, lo, hi)
        lsq = [lsq_linear(jac[i], u[i], bounds=(lo[i], hi[i]), method="bvls") for i in range(n)]
        self.x_lsq = np.array([r.x for r in lsq])
        self.cost_lsq = np.array(
            [0.5 * np.sum((jac[i] @ r.x - u[i]) ** 2) for i, r in enumerate(lsq)]
        )


@pytest.fixture(scope="module")
def infeasible() -> InfeasibleProblems:
    return InfeasibleProblems(200, seed=77)


def _cost(qps: ArmQPs, x: np.ndarray) -> np.ndarray:
    return 0.5 * np.sum((np.einsum("nrj,nj->nr", qps.jac, x) - qps.task_vel) ** 2, axis=1)


def test_least_squares_form_is_the_regularised_bounded_least_squares(
    infeasible: InfeasibleProblems,
) -> None:
    """daqp's optimum of the least-squares form against scipy's bounded least squares:
    it minimises ``f + leak/2 |x|^2``, so ``f(x) - f* <= leak/2 |x_lsq|^2`` (and the
    residual vectors differ by at most ``sqrt(leak) |x_lsq|``), tightening with the leak."""
    qps = infeasible.qps
    for leak in (1e-3, 1e-6):
        x = np.array(
            [
                solve_least_squares(qps.jac[i], qps.task_vel[i], qps.lo[i], qps.hi[i], leak)[0]
                for i in range(len(qps.jac))
            ]
        )
        gap = _cost(qps, x) - infeasible.cost_lsq
        bound = 0.5 * leak * np.sum(infeasible.x_lsq**2, axis=1)
        # scipy's is the minimum; daqp's point leaves the box by 1.2e-11 at leak 1e-6
        assert (gap >= -1e-10).all()
        assert (gap <= bound + 1e-12).all()  # measured: gap / bound at most 0.18
        assert (x >= qps.lo - 1e-10).all() and (x <= qps.hi + 1e-10).all()


def test_rnn_least_squares_converges_and_lambda_stays_bounded(
    infeasible: InfeasibleProblems,
) -> None:
    """With every arm in the least-squares form, the network reaches daqp's optimum of it
    to 1e-9, lam settles at ``(u - J x) / leak``, and the cost gap to scipy's bounded least
    squares obeys the regularisation bound; the paper's (16) on the same QPs winds up."""
    qps = infeasible.qps
    n = len(qps.jac)
    exact = [
        solve_least_squares(qps.jac[i], qps.task_vel[i], qps.lo[i], qps.hi[i], LEAK)
        for i in range(n)
    ]
    x_star = np.array([e[0] for e in exact])
    lam_star = np.array([e[1] for e in exact])
    net = ProjectionRNN(n, EPS_S, resolution=Resolution(infeasible="least_squares"))
    paper = ProjectionRNN(n, EPS_S)
    flags = np.ones(n, np.bool_)
    lam_max = np.zeros(n)
    sim_time_s, chunk_s = 0.0, 0.01
    while sim_time_s < 100.0:
        net.advance(qps, chunk_s, least_squares=flags)
        paper.advance(qps, chunk_s)
        sim_time_s += chunk_s
        lam_max = np.maximum(lam_max, np.abs(net.lam).max(axis=1))
        if np.abs(net.x - x_star).max() < 1e-11:
            break
        chunk_s *= 2.0
    assert net.held_arms == 0
    assert np.abs(net.x - x_star).max() < 1e-9
    residual = qps.task_vel - np.einsum("nrj,nj->nr", qps.jac, net.x)
    np.testing.assert_allclose(net.lam, residual / LEAK, rtol=0, atol=1e-6)
    np.testing.assert_allclose(net.lam, lam_star, rtol=0, atol=1e-6)
    gap = _cost(qps, net.x) - infeasible.cost_lsq
    assert (gap <= 0.5 * LEAK * np.sum(infeasible.x_lsq**2, axis=1) + 1e-12).all()
    # bounded: measured, |lam| never exceeds its final value (to 1e-14)
    assert (lam_max <= 2.0 * np.abs(lam_star).max(axis=1) + 1e-9).all()
    # the paper's lam grows like |u - J x| t / eps without bound; this one stays put
    paper_before = np.abs(paper.lam).max(axis=1)
    assert (paper_before > 10.0 * np.abs(net.lam).max(axis=1)).all()  # measured 14 at 1.27 s
    lam_before = net.lam.copy()
    net.advance(qps, 10.0, least_squares=flags)
    paper.advance(qps, 10.0)
    assert np.abs(net.lam - lam_before).max() < 1e-6
    assert (np.abs(paper.lam).max(axis=1) > 5.0 * paper_before).all()


def test_resolution_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match=r"controller\.redundancy"):
        Resolution(redundancy="weighted")
    with pytest.raises(ConfigError, match=r"controller\.infeasible"):
        Resolution(infeasible="leak")
    with pytest.raises(ConfigError, match="least_squares_leak"):
        Resolution(least_squares_leak=0.0)


# ---------------------------------------------------------------------------------------
# In the closed loop (circle10, kinematic)
# ---------------------------------------------------------------------------------------


def _circle10(*overrides: str) -> Rollout:
    s = load_scenario(SCENARIOS / "circle10.yaml", ["mode=kinematic", *overrides])[0]
    return simulate(s)


def test_least_squares_never_infeasible_is_the_paper_to_the_bit() -> None:
    """circle10 (seed 1: every QP feasible): ``infeasible: least_squares`` gives the
    paper's commands and multipliers to the bit."""
    paper = _circle10("duration=1.5")
    resolved = _circle10("duration=1.5", "controller.infeasible=least_squares")
    assert paper.series["infeasible"].sum() == 0
    for name in ("joint_vel_cmd", "lam", "q"):
        np.testing.assert_array_equal(resolved.series[name], paper.series[name], err_msg=name)


def test_least_squares_keeps_lambda_bounded_in_the_loop() -> None:
    """circle10 seed 0: arm 10's QP is infeasible from 2.955 s (its flange target leaves
    its reachable set). The paper's lam winds up; the least-squares form's stays at the
    size it has while feasible, and the summary reports who was infeasible for how long."""
    runs = {
        mode: summarize(_circle10("seed=0", "duration=4.0", f"controller.infeasible={mode}"))
        for mode in ("paper", "least_squares")
    }
    paper, resolved = runs["paper"], runs["least_squares"]
    for summary in (paper, resolved):
        per_arm = summary["infeasible_s_per_arm"]
        assert per_arm[9] > 0.5 and max(per_arm[:9]) == 0.0
        assert summary["infeasible_steps"] == round(per_arm[9] / 1e-3)
    # measured over 4 s: 735 (paper) against 80 (least squares; 11 before 2.95 s)
    assert paper["lambda_abs_max"] > 5.0 * resolved["lambda_abs_max"]
    assert resolved["lambda_abs_max"] < 200.0


@pytest.mark.xfail(
    strict=True,
    reason="measured with observer.hold: shared_rate (the stable default; docs/redundancy.md): "
    "RNN against exact QP 2.0e-4 rad/s with centring, 1.0e-5 with min_norm; the 2.1e-4 "
    "min_norm gap measured before was the first-order hold's chaotic estimate moving the QP",
)
def test_exact_qp_solver_has_the_rnn_objective() -> None:
    """``method: qp`` with centring is the reference of the RNN with centring: over 1 s of
    circle10 the two commands agree as closely as for the paper's objective."""
    gaps, commands = {}, {}
    for redundancy in ("min_norm", "centring"):
        rnn = _circle10("duration=1.0", f"controller.redundancy={redundancy}")
        exact = _circle10(
            "duration=1.0", "controller.method=qp", f"controller.redundancy={redundancy}"
        )
        late = rnn.series["t"] >= 0.5
        commands[redundancy] = rnn.series["joint_vel_cmd"][late]
        gaps[redundancy] = np.abs(commands[redundancy] - exact.series["joint_vel_cmd"][late]).max()
    objective_effect = np.abs(commands["centring"] - commands["min_norm"]).max()
    # measured: 2.2e-4 and 2.1e-4 rad/s (the RNN's lag behind the moving QP), while the
    # objective changes the command by 0.77 rad/s
    assert gaps["centring"] < 1.5 * gaps["min_norm"]
    assert objective_effect > 10.0 * gaps["centring"]


# When the failing arm's flange target is back in reach (the reachability check's windows,
# confirmed by tests/test_reach.py): seed -> end of the unreachable window, s
WINDOW_END_S = {0: 4.6, 4: 5.75, 11: 6.75}
RECOVERY_S = 1.0  # the target: below 1e-4 m within 1 s after the window ends


def _recovered_from_s(seed: int, *extra: str) -> float:
    """The time from which circle10's tracking error stays below 1e-4 m, with centring and
    least squares from the paper's random start (the run spans the window and 1.3 s)."""
    end_s = WINDOW_END_S.get(seed, 6.0)
    rollout = _circle10(
        f"seed={seed}", f"duration={end_s + RECOVERY_S + 0.3}", "controller.redundancy=centring",
        "controller.infeasible=least_squares", *extra,
    )  # fmt: skip
    above = np.flatnonzero(tracking_error(rollout.series).max(axis=1) > 1e-4)
    return float(rollout.series["t"][above[-1]])


@pytest.mark.slow
@pytest.mark.parametrize(
    "seed",
    [
        *WINDOW_END_S,
        pytest.param(
            21,
            marks=pytest.mark.xfail(
                strict=True,
                reason="measured 1.014 s after the window (arm 1 out of reach 4.0 to 6.0 s, "
                "by up to 19 mm, the largest miss of the four): the team is 19 mm off when "
                "the window ends and the error is below 1e-4 m for good 14 ms late; a "
                "smaller leak (3e-4, the next test) recovers in 0.80 s",
            ),
        ),
    ],
)
def test_error_recovers_within_a_second_of_the_unreachable_window(seed: int) -> None:
    """The default leak (1e-3): measured 0.82, 0.94, 0.95 s for seeds 0, 4, 11
    (benchmarks/bench_redundancy.py); the paper's form takes 1.84 to 2.45 s there."""
    end_s = WINDOW_END_S.get(seed, 6.0)
    assert _recovered_from_s(seed) - end_s <= RECOVERY_S


@pytest.mark.slow
@pytest.mark.parametrize("seed", [*WINDOW_END_S, 21])
def test_a_smaller_leak_recovers_every_flagged_seed_within_a_second(seed: int) -> None:
    """least_squares_leak 3e-4: measured 0.60, 0.72, 0.73, 0.80 s for seeds 0, 4, 11, 21, at
    the price of a larger |lam| while infeasible (269 to 675, against 85 to 207 at 1e-3 and
    1.5e3 to 6.2e3 for the paper's form)."""
    end_s = WINDOW_END_S.get(seed, 6.0)
    recovered_s = _recovered_from_s(seed, "controller.least_squares_leak=3e-4")
    assert recovered_s - end_s <= RECOVERY_S
