from __future__ import annotations

import numba
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from iiwa_coop.comms.topology import Schedule, Topology, named_graph_edges, own_weight
from iiwa_coop.config import load_scenario
from iiwa_coop.control.disagreement import local_disagreement
from iiwa_coop.control.observer import HOLDS, VelocityObserver
from iiwa_coop.errors import ConfigError
from iiwa_coop.run.assemble import build_schedule
from iiwa_coop.trajectory import Circle
from tests.conftest import SCENARIOS

# A connected 10-arm graph in the spirit of the paper's Fig. 1 (which gives only the
# leaders, 3, 5, 8 and 10; the edges are this project's choice, NOTES.md 6).
FIG1_EDGES = [[1, 2], [1, 3], [2, 4], [3, 4], [4, 5], [5, 6], [6, 7], [6, 8], [7, 9], [8, 10]]
FIG1_EDGES += [[9, 10]]
FIG1_LEADERS = [3, 5, 8, 10]
K1, K2, K3 = 5.0, 20.0, 20.0  # the paper's circle case (Sec. V-A)
DT_S = 1e-3
CIRCLE = Circle(radius_m=0.1, period_s=10.0)


def heard_rates(obs: VelocityObserver, topo: Topology, a_d: np.ndarray) -> np.ndarray:
    """sum_j a_ij rate_j + b_i a_d: the neighbours' rate estimates as sent, plus the
    command's rate for leaders (what the shared-rate hold extrapolates with)."""
    out = np.zeros_like(obs.vhat)
    np.add.at(out, topo.msg_dst, obs.rate[topo.msg_src])
    out[topo.leaders] += a_d
    return out


def run_observer(
    schedule: Schedule | Topology,
    v_d: np.ndarray,
    dt_s: float,
    hold: str,
    implicit: bool = True,
    vhat0: np.ndarray | None = None,
    gains: tuple[float, float, float] = (K1, K2, K3),
) -> np.ndarray:
    """The distributed observer alone, fed v_d[k] (K, 3) at period k: every arm's c from
    its own vhat and its neighbours' messages; (K, N, 3) the estimates at each period."""
    if isinstance(schedule, Topology):
        schedule = Schedule((0.0,), (schedule,))
    n_arms = schedule.topologies[0].n_arms
    obs = VelocityObserver(n_arms, *gains, hold=hold)
    if vhat0 is not None:
        obs.vhat = vhat0.copy()
    vhat = np.zeros((len(v_d), n_arms, 3))
    vhat[0], index = obs.vhat, 0
    for k in range(len(v_d) - 1):
        if schedule.index_at(k * dt_s) != index:
            index = schedule.index_at(k * dt_s)
            obs.forget_history()
        topo = schedule.topologies[index]
        a_d = (v_d[k] - v_d[k - 1]) / dt_s if k > 0 else np.zeros(3)
        rates = heard_rates(obs, topo, a_d)
        c = local_disagreement(obs.vhat, obs.vhat[topo.msg_src], topo.msg_dst, topo.leaders, v_d[k])
        weight = own_weight(topo.msg_dst, topo.leaders) if implicit else None
        vhat[k + 1] = obs.advance(c, dt_s, weight, heard_rate=rates)
    return vhat


def _run_circle(
    topo: Topology, dt_s: float, implicit: bool = True, hold: str = "zero_order"
) -> tuple[np.ndarray, np.ndarray]:
    """Observer fed the circle's v_d, c recomputed every period from the current vhat."""
    t = np.arange(round(10.0 / dt_s) + 1) * dt_s
    v_d = CIRCLE.velocity(t)
    vhat = run_observer(topo, v_d, dt_s, hold, implicit)
    return t, np.linalg.norm(vhat - v_d[:, None, :], axis=2).max(axis=1)


@pytest.fixture(scope="module")
def fig1() -> Topology:
    return Topology.from_config(10, FIG1_EDGES, FIG1_LEADERS)


@pytest.fixture(scope="module")
def circle_run(fig1: Topology) -> tuple[np.ndarray, np.ndarray]:
    return _run_circle(fig1, DT_S)


def test_circle_on_ten_arms_converges(
    fig1: Topology, circle_run: tuple[np.ndarray, np.ndarray]
) -> None:
    assert fig1.gain_condition(K1, K2)[0]
    t, err = circle_run
    # measured 4.26e-4 m/s (max over arms of |vhat_i - v_d|, over 5 s <= t <= 10 s)
    assert err[t >= 5.0].max() < 2e-3
    assert err[0] == pytest.approx(2.0 * np.pi * 0.1 / 10.0)


def test_circle_floor_is_the_sampling_lag(
    fig1: Topology, circle_run: tuple[np.ndarray, np.ndarray]
) -> None:
    # With messages sampled once per period, at steady state each arm's estimate lags
    # v_d by delta_i periods, H delta = diag(H) (a period per hop, averaged over the
    # neighbours); on the circle |dv_d/dt| = R w^2 is constant.
    delta = np.linalg.solve(fig1.h_matrix, fig1.h_diagonal)
    predicted = delta.max() * DT_S * 0.1 * (2.0 * np.pi / 10.0) ** 2
    t, err = circle_run
    assert err[t >= 5.0].max() == pytest.approx(predicted, rel=0.02)


@pytest.mark.xfail(
    tuple(int(part) for part in numba.__version__.split(".")[:2]) < (0, 60),
    reason="measured 2.58e-4 m/s with the lowest declared versions (numba 0.59, numpy 1.26) "
    "against the bound 0.6 x 4.26e-4 = 2.56e-4 (2.2e-4 with current versions): the sliding "
    "observer's round-off differs there; the second-order ratio is unaffected",
    strict=False,
)
def test_first_order_hold_cuts_the_sampling_lag(
    fig1: Topology, circle_run: tuple[np.ndarray, np.ndarray]
) -> None:
    # Extrapolating what is heard from the last two samples removes the O(h |v_d'|) lag;
    # what is left is the differencing of the neighbours' own sliding corrections.
    # Measured (max over 5 s <= t <= 10 s): 2.2e-4 m/s at h = 1 ms and 5.8e-5 at 0.5 ms,
    # against 4.26e-4 and 2.13e-4 for the zero-order hold: second order against first.
    t, err_zoh = circle_run
    t, err = _run_circle(fig1, DT_S, hold="first_order")
    t_half, err_half = _run_circle(fig1, DT_S / 2, hold="first_order")
    settled, settled_half = err[t >= 5.0].max(), err_half[t_half >= 5.0].max()
    assert settled < 0.6 * err_zoh[t >= 5.0].max()
    assert settled / settled_half > 3.0


def test_first_order_step_equals_ode_solution_with_a_ramp_heard() -> None:
    # Two periods: the first records what is heard, the second extrapolates it as a ramp.
    rng = np.random.default_rng(1)
    obs = VelocityObserver(4, K1, K2, K3, hold="first_order")
    obs.vhat, obs.z = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    w = np.full((4, 1), 2.0)  # (the shared-rate hold's step: the next test)
    # heard far below w vhat: c >> 0 and sgn(c) = +1 throughout the period
    heard0, slope = rng.normal(size=(4, 3)) - 10.0, 50.0 * rng.normal(size=(4, 3))
    obs.advance(w * obs.vhat - heard0, DT_S, w[:, 0])
    heard1 = heard0 + slope * DT_S
    c = w * obs.vhat - heard1
    vhat0, z0 = obs.vhat.copy(), obs.z.copy()
    got = obs.advance(c, DT_S, w[:, 0])

    def rhs(s: float, y: np.ndarray) -> np.ndarray:
        vhat, z = y.reshape(2, 4, 3)
        c_held_own = c - s * slope  # own value held, heard part ramping
        return np.concatenate([(-(K1 + 1.0) * vhat - z).ravel(), (K2 * c_held_own + K3).ravel()])

    sol = solve_ivp(
        rhs, (0.0, DT_S), np.concatenate([vhat0.ravel(), z0.ravel()]), rtol=1e-12, atol=1e-14
    )
    vhat_ode, z_ode = sol.y[:, -1].reshape(2, 4, 3)
    np.testing.assert_allclose(got, vhat_ode, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(obs.z, z_ode, rtol=1e-9, atol=1e-13)


def test_holding_the_sign_instead_chatters(fig1: Topology) -> None:
    # Why own_weight matters: with sgn(c) held over the period (explicit), z chatters
    # by k3 dt each period; measured 5.8e-3 m/s at dt = 1 ms, 2.7e-3 at 0.5 ms.
    t, err = _run_circle(fig1, DT_S, implicit=False)
    t_half, err_half = _run_circle(fig1, DT_S / 2, implicit=False)
    assert err[t >= 5.0].max() > 2e-3
    ratio = err[t >= 5.0].max() / err_half[t_half >= 5.0].max()
    assert ratio == pytest.approx(2.0, rel=0.2)  # first order in dt: it is the sampling


def test_one_leader_alone_follows_constant_vd_exponentially_then_exactly() -> None:
    v_d = np.array([0.05, -0.02, 0.03])
    obs = VelocityObserver(1, K1, K2, K3, hold="zero_order")
    t = np.arange(1, 3001) * DT_S
    err = np.array([np.abs(obs.advance(obs.vhat - v_d, DT_S, np.ones(1)) - v_d).max() for _ in t])
    # the linear part alone decays as e^{-3 t} (roots -3 +- i sqrt(11) of s^2 + 6 s + 20)
    envelope = np.abs(v_d).max() * np.sqrt(1.0 + 9.0 / 11.0) * np.exp(-3.0 * t)
    assert np.all(err <= envelope)
    assert err[t >= 1.0].max() < 1e-12  # the sign term reaches v_d in finite time


def _linear_error(dt_s: float) -> float:
    """k3 = 0, one leader: max deviation from the closed-form continuous solution."""
    v_d = np.array([0.05, -0.02, 0.03])
    obs = VelocityObserver(1, K1, K2, 0.0, hold="zero_order")
    n = round(3.0 / dt_s)
    t = np.arange(1, n + 1) * dt_s
    vhat = np.array([obs.advance(obs.vhat - v_d, dt_s, np.ones(1))[0] for _ in t])
    w = np.sqrt(11.0)
    exact = v_d * (1.0 - (np.exp(-3.0 * t) * (np.cos(w * t) + 3.0 / w * np.sin(w * t)))[:, None])
    return float(np.abs(vhat - exact).max())


def test_linear_observer_matches_closed_form_to_first_order_in_dt() -> None:
    coarse, fine = _linear_error(2e-3), _linear_error(1e-3)
    assert fine < 1e-3 * 0.05  # measured 3.95e-5 m/s against |v_d| = 0.05 m/s
    assert coarse / fine == pytest.approx(2.0, rel=0.05)


def test_one_step_equals_ode_solution_with_c_held() -> None:
    rng = np.random.default_rng(0)
    obs = VelocityObserver(4, K1, K2, K3, hold="zero_order")
    obs.vhat = rng.normal(size=(4, 3))
    obs.z = rng.normal(size=(4, 3))
    c = rng.normal(size=(4, 3))  # far from 0: the sign term saturates, sgn(c) throughout
    vhat0, z0 = obs.vhat.copy(), obs.z.copy()
    got = obs.advance(c, DT_S, np.full(4, 2.0))
    g = K2 * c + K3 * np.sign(c)

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        vhat, z = y.reshape(2, 4, 3)
        return np.concatenate([(-(K1 + 1.0) * vhat - z).ravel(), g.ravel()])

    sol = solve_ivp(
        rhs, (0.0, DT_S), np.concatenate([vhat0.ravel(), z0.ravel()]), rtol=1e-12, atol=1e-14
    )
    vhat_ode, z_ode = sol.y[:, -1].reshape(2, 4, 3)
    np.testing.assert_allclose(got, vhat_ode, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(obs.z, z_ode, rtol=1e-10, atol=1e-14)


def test_equilibrium_is_held_exactly() -> None:
    # vhat = v_d, z = -(k1 + 1) v_d is the rest point of (7) for constant v_d; the implicit
    # sign keeps it there instead of chattering around it.
    v_d = np.array([0.1, -0.05, 0.02])
    obs = VelocityObserver(1, K1, K2, K3)  # shared-rate hold, a constant command: rate 0
    obs.vhat = v_d[None].copy()
    obs.z = -(K1 + 1.0) * v_d[None]
    for _ in range(100):
        obs.advance(obs.vhat - v_d, DT_S, np.ones(1), heard_rate=np.zeros((1, 3)))
    np.testing.assert_allclose(obs.vhat[0], v_d, atol=1e-15)


def test_each_row_uses_only_its_own_inputs() -> None:
    rng = np.random.default_rng(1)
    a, b = VelocityObserver(5, K1, K2, K3), VelocityObserver(5, K1, K2, K3)
    c = rng.normal(size=(5, 3)) * 1e-4
    rates = rng.normal(size=(5, 3)) * 1e-2
    weight = np.array([1.0, 2.0, 3.0, 2.0, 1.0])
    first = a.advance(c, DT_S, weight, heard_rate=rates)
    c[3] += 1.0
    rates[3] += 1.0
    weight[3] = 5.0
    second = b.advance(c, DT_S, weight, heard_rate=rates)
    for got, want in ((second, first), (b.rate, a.rate), (b.z, a.z)):
        np.testing.assert_array_equal(np.delete(got, 3, axis=0), np.delete(want, 3, axis=0))
    assert not np.allclose(first[3], second[3])
    assert not np.allclose(a.rate[3], b.rate[3])


def test_gain_condition_is_flagged_when_k1_is_too_large() -> None:
    # a 10-arm path led from one end has lambda_min(H) = 4 sin^2(pi / 42) ~ 0.0224
    topo = Topology.from_config(10, named_graph_edges("path", 10), [1])
    assert topo.lambda_min_h == pytest.approx(4.0 * np.sin(np.pi / 42.0) ** 2, rel=1e-12)
    ok, message = topo.gain_condition(K1, K2)
    assert not ok
    assert "k1 = 5" in message
    assert topo.gain_condition(1.0, K2)[0]


@pytest.mark.parametrize(("k1", "k2", "k3"), [(-1.0, 20.0, 20.0), (5.0, 0.0, 20.0), (5, 20, -1)])
def test_bad_gains_raise(k1: float, k2: float, k3: float) -> None:
    with pytest.raises(ConfigError, match=r"observer\.k"):
        VelocityObserver(3, k1, k2, k3)


def test_advance_rejects_wrong_shape() -> None:
    with pytest.raises(ValueError, match="shape"):
        VelocityObserver(3, K1, K2, K3).advance(np.zeros((2, 3)), DT_S, np.ones(3))


def _array_step(obs_state, c, dt_s, k1, k2, k3, w=None, ramp=None):
    """One step of (7) in array form (the class docstring's formulas): (vhat, z)."""
    vhat, z = obs_state
    a = k1 + 1.0
    p1 = float(-np.expm1(-a * dt_s)) / a
    p2 = (dt_s - p1) / a
    p3 = (dt_s * dt_s / 2 - p2) / a
    decay = float(np.exp(-a * dt_s))
    linear_rate = k2 * c
    if w is None:
        free_vhat = decay * vhat - p1 * z - p2 * linear_rate
        sigma, ramp = np.sign(c), np.zeros_like(c)
    else:
        free_vhat = decay * vhat - p1 * z - p2 * linear_rate + p3 * k2 * ramp
        q = c + w * (free_vhat - vhat) - dt_s * ramp
        beta = w * (p2 * k3)
        sigma = np.where(np.abs(q) < beta, q / np.maximum(beta, 1e-300), np.sign(q))
    new_z = z + dt_s * (linear_rate + k3 * sigma) - (k2 * dt_s**2 / 2) * ramp
    return free_vhat - (p2 * k3) * sigma, new_z


@pytest.mark.parametrize("hold", ["shared_rate", "first_order", "zero_order"])
@pytest.mark.parametrize("implicit", [True, False])
def test_compiled_step_equals_the_array_formulas_to_the_bit(hold: str, implicit: bool) -> None:
    """Random c (zeros included), weights that change now and then, a forgotten history:
    the compiled step gives the array formulas' vhat and z exactly."""
    rng = np.random.default_rng(4)
    n_arms, k1, k2, k3 = 7, 3.0, 15.0, 0.0 if hold == "zero_order" and implicit else 12.0
    obs = VelocityObserver(n_arms, k1, k2, k3, hold=hold)
    state, heard_prev, w_prev = (obs.vhat.copy(), obs.z.copy()), None, None
    for step in range(60):
        c = rng.normal(size=(n_arms, 3)) * 10.0 ** rng.integers(-8, 1)
        c[step % n_arms] = 0.0
        w = rng.integers(1, 4, size=n_arms).astype(float) if step % 9 == 4 else np.full(n_arms, 2.0)
        dt_s = DT_S if step < 50 else 2 * DT_S
        if step == 30:
            obs.forget_history()
            heard_prev = None
        rates = rng.normal(size=(n_arms, 3)) * 10.0 ** rng.integers(-6, 0)
        if implicit:
            heard = w[:, None] * state[0] - c
            ramp = rates if hold == "shared_rate" else np.zeros_like(c)
            if hold == "first_order" and heard_prev is not None:
                ramp = np.where(w[:, None] == w_prev, (heard - heard_prev) / dt_s, 0.0)
            heard_prev, w_prev = heard, w[:, None]
            state = _array_step(state, c, dt_s, k1, k2, k3, w[:, None], ramp)
        else:
            state = _array_step(state, c, dt_s, k1, k2, k3)
        got = obs.advance(c, dt_s, w if implicit else None, heard_rate=rates)
        np.testing.assert_array_equal(got, state[0])
        np.testing.assert_array_equal(obs.z, state[1])
        if implicit and hold == "shared_rate":
            np.testing.assert_array_equal(obs.rate, rates / w[:, None])


def test_restart_drops_the_ramp_of_the_flagged_arms_only() -> None:
    """``restart`` (a message's age changed) restarts the first-order hold per arm: the
    flagged arm steps as after forget_history, the others extrapolate as usual."""
    rng = np.random.default_rng(8)
    weight = np.full(4, 2.0)
    history = [rng.normal(size=(4, 3)) * 1e-3 for _ in range(3)]
    usual, forgot, flagged = (VelocityObserver(4, K1, K2, K3, hold="first_order") for _ in range(3))
    for obs in (usual, forgot, flagged):
        for c in history[:2]:
            obs.advance(c, DT_S, weight)
    forgot.forget_history()
    usual.advance(history[2], DT_S, weight)
    forgot.advance(history[2], DT_S, weight)
    flagged.advance(history[2], DT_S, weight, restart=np.array([True, False, False, False]))
    np.testing.assert_array_equal(flagged.vhat[0], forgot.vhat[0])
    np.testing.assert_array_equal(flagged.z[0], forgot.z[0])
    np.testing.assert_array_equal(flagged.vhat[1:], usual.vhat[1:])
    assert not np.array_equal(usual.vhat[0], forgot.vhat[0])  # the ramp did matter


# --- The holds' stability (docs/redundancy.md) ---------------------------------------------------

V_LINE = np.array([0.03, -0.01, 0.02])  # a constant command velocity along a line, m/s
STAR_T_S = 6.0


def _star() -> Topology:
    """8 arms, hub arm 1, the only leader arm 5 (a leaf)."""
    return Topology.from_config(8, [[1, j] for j in range(2, 9)], [5])


def _named(kind: str) -> Topology:
    return Topology.from_config(8, named_graph_edges(kind, 8), [1])


def _scenario_graphs() -> list[tuple[str, Topology, tuple[float, float, float]]]:
    """Every graph of every shipped scenario, with the scenario's observer gains."""
    graphs = []
    for path in sorted(SCENARIOS.glob("*.yaml")):
        s = load_scenario(path)[0]
        gains = (s.observer.k1, s.observer.k2, s.observer.k3)
        for k, topo in enumerate(build_schedule(s).topologies):
            graphs.append((f"{path.stem}[{k}]", topo, gains))
    return graphs


GRAPHS = [("star", _star(), (K1, K2, K3))]
GRAPHS += [(kind, _named(kind), (K1, K2, K3)) for kind in ("path", "complete")]
GRAPHS += _scenario_graphs()


def _constant_command(topo: Topology, hold: str, gains, vhat0=None) -> np.ndarray:
    v_d = np.tile(V_LINE, (round(STAR_T_S / DT_S) + 1, 1))
    return run_observer(topo, v_d, DT_S, hold, vhat0=vhat0, gains=gains)


@pytest.mark.parametrize("hold", ["shared_rate", "zero_order"])
def test_constant_command_on_a_star_converges_to_round_off(hold: str) -> None:
    # measured 1.25e-16 m/s (both holds) over t >= 5 s
    vhat = _constant_command(_star(), hold, (K1, K2, K3))
    assert np.abs(vhat[round(5.0 / DT_S) :] - V_LINE).max() < 1e-12


def test_first_order_hold_turns_round_off_into_chaos_on_a_star() -> None:
    """Why first_order is no longer the default: on the star its sliding regime maps a
    deviation x to M (2 x - x_prev), which has a root outside the unit circle for M's
    eigenvalue -0.96; the saturated sign term bounds it (measured 1.5e-3 m/s over
    t >= 5 s, and 2.4e-3 m/s from a 1e-12 change of one initial estimate)."""
    topo = _star()
    vhat = _constant_command(topo, "first_order", (K1, K2, K3))
    assert np.abs(vhat[round(5.0 / DT_S) :] - V_LINE).max() > 1e-4
    m = np.diag(1.0 / topo.h_diagonal) @ (np.diag(topo.h_diagonal) - topo.h_matrix)
    assert np.linalg.eigvals(m).real.min() < -1.0 / 3.0


@pytest.mark.parametrize(("name", "topo", "gains"), GRAPHS, ids=[g[0] for g in GRAPHS])
@pytest.mark.parametrize("hold", ["shared_rate", "zero_order"])
def test_constant_command_converges_and_round_off_stays_round_off(name, topo, gains, hold):
    """On star, path, complete and every shipped scenario's graphs: the error decays to
    round-off (below 1e-12 m/s over t >= 5 s; measured 1.4e-17 to 5.1e-16), and a 1e-12
    m/s change of one initial estimate changes the estimates by at most 1e-9 m/s once the
    sign term slides (t >= 1 s; measured 0 to 2e-17 on every graph, first-order 2.4e-3).
    While the estimates are still reaching v_d (t < 0.4 s) the change peaks at 7e-7 m/s on
    circle10 and 6e-5 on rhodonea6, the same for both holds (under a constant command
    their steps coincide): entering the sliding regime a period earlier or later moves z by
    up to k3 h, and the implicit sign's z estimates the equivalent control with gain
    ~ 2 / (w h) (a discretisation property of (7)'s sign term, not of the hold)."""
    del name
    vhat = _constant_command(topo, hold, gains)
    vhat0 = np.zeros((topo.n_arms, 3))
    vhat0[0, 0] = 1e-12
    perturbed = _constant_command(topo, hold, gains, vhat0)
    assert np.abs(vhat[round(5.0 / DT_S) :] - V_LINE).max() < 1e-12
    assert np.abs(perturbed - vhat)[round(1.0 / DT_S) :].max() <= 1e-9


def test_shared_rate_hold_cuts_the_sampling_lag_further(fig1: Topology) -> None:
    # The rates converge to v_d' by their own consensus, so the heard part is extrapolated
    # with the command's rate, not with the differenced sliding corrections. Measured (max
    # over 5 s <= t <= 10 s): 2.46e-6 m/s, against 2.07e-4 (first-order) and 4.26e-4
    # (zero-order).
    t, err_first = _run_circle(fig1, DT_S, hold="first_order")
    t, err = _run_circle(fig1, DT_S, hold="shared_rate")
    assert err[t >= 5.0].max() < 1e-5
    assert err[t >= 5.0].max() < 0.05 * err_first[t >= 5.0].max()


def test_shared_rate_step_equals_ode_solution_with_the_rate_heard() -> None:
    rng = np.random.default_rng(3)
    obs = VelocityObserver(4, K1, K2, K3)
    assert obs.hold == HOLDS[0] == "shared_rate"  # the default
    obs.vhat, obs.z = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    w = np.full((4, 1), 3.0)
    heard, rates = rng.normal(size=(4, 3)) - 10.0, 50.0 * rng.normal(size=(4, 3))
    c = w * obs.vhat - heard  # c >> 0: sgn(c) = +1 throughout the period
    vhat0, z0 = obs.vhat.copy(), obs.z.copy()
    got = obs.advance(c, DT_S, w[:, 0], heard_rate=rates)

    def rhs(s: float, y: np.ndarray) -> np.ndarray:
        vhat, z = y.reshape(2, 4, 3)
        return np.concatenate(
            [(-(K1 + 1.0) * vhat - z).ravel(), (K2 * (c - s * rates) + K3).ravel()]
        )

    sol = solve_ivp(
        rhs, (0.0, DT_S), np.concatenate([vhat0.ravel(), z0.ravel()]), rtol=1e-12, atol=1e-14
    )
    vhat_ode, z_ode = sol.y[:, -1].reshape(2, 4, 3)
    np.testing.assert_allclose(got, vhat_ode, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(obs.z, z_ode, rtol=1e-9, atol=1e-13)
    np.testing.assert_array_equal(obs.rate, rates / w)  # the estimate it sends next


def test_shared_rate_hold_needs_the_heard_rates() -> None:
    with pytest.raises(ValueError, match="heard_rate"):
        VelocityObserver(3, K1, K2, K3).advance(np.zeros((3, 3)), DT_S, np.ones(3))
