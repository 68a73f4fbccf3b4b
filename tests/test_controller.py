"""The controller: its compiled per-period path against the step-by-step composition of the
modules' public functions, and the distributed property (arm i's command and estimate use
only arm i's state and what its neighbours send)."""

from __future__ import annotations

import ast
import copy
import inspect
import textwrap

import numpy as np
import pytest

from iiwa_coop.comms.faults import FaultPlan
from iiwa_coop.comms.network import Network
from iiwa_coop.comms.topology import Schedule, Topology, own_weight
from iiwa_coop.config import initial_joints_rad, load_scenario
from iiwa_coop.control import controller as controller_module
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.controller import (
    PINV_RTOL,
    CooperativeController,
    Gains,
    JointBounds,
    Messages,
    ObserverState,
    PeriodArrays,
    PeriodInputs,
    PinvSolver,
    RNNSolver,
    Sensing,
    SplitPeriod,
    pinv_clipped_into,
)
from iiwa_coop.control.disagreement import local_disagreement
from iiwa_coop.control.observer import VelocityObserver
from iiwa_coop.control.qp import (
    ArmQPs,
    equality_residual,
    infeasible_arms,
    kkt_residuals,
)
from iiwa_coop.control.rnn import ProjectionRNN, Resolution
from iiwa_coop.errors import ConfigError
from iiwa_coop.run.assemble import build_schedule, build_trajectory, scene_config
from iiwa_coop.run.sim import Simulation, simulate
from iiwa_coop.world.scene import Scene, build_scene
from tests.conftest import SCENARIOS

DT_S = 1e-3
# circle10's graph (scenarios/circle10.yaml), 0-based: arm 0's neighbours are 1 and 9
ARM, NEIGHBOUR, NON_NEIGHBOUR = 0, 1, 4


@pytest.fixture(scope="module")
def circle10():
    s = load_scenario(SCENARIOS / "circle10.yaml", ["mode=kinematic"])[0]
    return s, build_scene(scene_config(s))


def _controller(s, solver, schedule: Schedule | None = None) -> CooperativeController:
    c, o = s.controller, s.observer
    gains = Gains(c.k, c.alpha, c.eps, c.rnn_step, o.k1, o.k2, o.k3, o.hold)
    bounds = JointBounds(*s.arms.joint_limits, *s.arms.velocity_limits)
    schedule = schedule or build_schedule(s)
    faults = FaultPlan.from_scenario(s, schedule) if s.faults else None
    network = Network(schedule, faults=faults)
    return CooperativeController(gains, bounds, network, build_trajectory(s), solver)


def _switching_schedule(s) -> Schedule:
    """circle10's graph, then at 0.02 s a ring led by arms 1 and 6 (exercises the switch)."""
    first = build_schedule(s).topologies[0]
    ring = Topology(10, tuple((i, (i + 1) % 10) for i in range(10)), np.isin(range(10), [0, 5]))
    return Schedule((0.0, 0.02), (first, ring))


class Kinematic:
    """The kinematic loop of sim.py: q += x dt, sensing from MuJoCo's kinematics."""

    def __init__(self, scene: Scene, q0: np.ndarray) -> None:
        self.scene, self.data, self.q = scene, scene.make_data(), q0.copy()
        self.jac = np.zeros((scene.n_arms, 3, 7))
        scene.set_arm_joints(self.data, self.q)

    def sense(self) -> Sensing:
        self.scene.flange_jacobians(self.data, out=self.jac)
        ee_pos = self.scene.flange_positions(self.data)
        return Sensing(self.data.qpos[self.scene.qpos_adr], ee_pos, self.jac.copy())

    def step(self, x: np.ndarray) -> None:
        self.q = self.q + DT_S * x
        self.scene.set_arm_joints(self.data, self.q)


class StepByStep:
    """The scheme composed from the modules' public functions, one call per equation."""

    def __init__(self, s, solver, schedule: Schedule | None = None) -> None:
        c, o = s.controller, s.observer
        self.s, self.solver = s, solver
        self.network = Network(schedule or build_schedule(s))
        self.trajectory = build_trajectory(s)
        self.observer = VelocityObserver(s.arms.count, o.k1, o.k2, o.k3, hold=o.hold)
        self.k, self.alpha = c.k, c.alpha
        self.ee_pos0 = np.zeros((s.arms.count, 3))
        self.topology_index = 0
        self.v_d_prev: np.ndarray | None = None

    def reset(self, sensing: Sensing) -> None:
        self.ee_pos0 = sensing.ee_pos.copy()

    def command(self, t_s: float, sensing: Sensing) -> tuple[np.ndarray, dict]:
        v_d, d_0 = self.trajectory.velocity(t_s), self.trajectory.displacement(t_s)
        vhat = self.observer.vhat.copy()
        disp = sensing.ee_pos - self.ee_pos0
        heard = self.network.exchange(t_s, vhat, disp, self.observer.rate.copy())
        if heard.topology_index != self.topology_index:
            self.topology_index = heard.topology_index
            self.observer.forget_history()
        # the shared-rate hold: the neighbours' rates, and the command's rate for leaders
        a_d = np.zeros(3) if self.v_d_prev is None else (v_d - self.v_d_prev) / DT_S
        self.v_d_prev = v_d
        heard_rate = np.zeros_like(vhat)
        np.add.at(heard_rate, heard.dst, heard.rate)
        heard_rate[heard.leaders] += a_d
        c = local_disagreement(vhat, heard.vhat, heard.dst, heard.leaders, v_d)
        e = local_disagreement(disp, heard.disp, heard.dst, heard.leaders, d_0)
        u = vhat - self.k * e  # (10)
        limits = (*self.s.arms.joint_limits, *self.s.arms.velocity_limits)
        lo, hi = velocity_bounds(sensing.q, *limits, self.alpha)  # (12c)
        qps = ArmQPs(sensing.jac, u, lo, hi)
        self.qps = qps
        x = self.solver.solve(qps, DT_S).copy()
        self.observer.advance(c, DT_S, own_weight(heard.dst, heard.leaders), heard_rate=heard_rate)
        signals = {
            "vhat": vhat,
            "formation_error": e,
            "equality_residual": equality_residual(qps, x),
            "infeasible": infeasible_arms(qps, x),
        }
        return x, signals

    def kkt_residuals(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The KKT residuals of the last period's QPs at (x, the solver's lam), per arm."""
        q, lam = self.qps, self.solver.lam
        rows = [
            kkt_residuals(q.jac[i], q.task_vel[i], q.lo[i], q.hi[i], x[i], lam[i])
            for i in range(len(x))
        ]
        return {name: np.array([r[name] for r in rows]) for name in rows[0]}


def _make_solver(kind: str, s):
    if kind == "pinv":
        return PinvSolver(s.arms.count)
    return RNNSolver(s.arms.count, s.controller.eps, s.controller.rnn_step)


@pytest.mark.parametrize(
    ("solver", "switching", "seed", "periods"),
    [
        ("rnn", False, 1, 60),
        ("rnn", True, 1, 60),
        ("pinv", False, 1, 60),
        pytest.param("rnn", False, 0, 2980, marks=pytest.mark.slow),  # 3 s, step by step
    ],
)
def test_command_is_the_step_by_step_scheme_to_the_bit(circle10, solver, switching, seed, periods):
    """The closed loop (a topology switch at 0.02 s where asked; with seed 0 arm 10's QP
    turns infeasible at 2.955 s): the compiled path gives the same command, signals and
    observer state as the step-by-step composition, bit for bit."""
    s, scene = circle10
    if seed != s.seed:
        s = load_scenario(SCENARIOS / "circle10.yaml", ["mode=kinematic", f"seed={seed}"])[0]
        scene = build_scene(scene_config(s))
    schedule = _switching_schedule(s) if switching else None
    fast = _controller(s, _make_solver(solver, s), schedule)
    slow = StepByStep(s, _make_solver(solver, s), schedule)
    loop = Kinematic(scene, initial_joints_rad(s))
    fast.reset(loop.sense())
    slow.reset(loop.sense())
    infeasible = 0
    for step in range(periods):
        t_s = step * DT_S
        sensing = loop.sense()
        x = fast.command(t_s, sensing, DT_S)
        x_ref, signals = slow.command(t_s, sensing)
        np.testing.assert_array_equal(x, x_ref)
        for name, value in signals.items():
            np.testing.assert_array_equal(fast.telemetry()[name], value, err_msg=name)
        kkt = slow.kkt_residuals(x_ref)
        for name in ("primal", "dual", "complementarity"):
            got = fast.telemetry()[f"kkt_{name}"]
            np.testing.assert_allclose(got, kkt[name], rtol=1e-9, atol=1e-15, err_msg=name)
        np.testing.assert_array_equal(fast.observer.vhat, slow.observer.vhat)
        np.testing.assert_array_equal(fast.observer.z, slow.observer.z)
        np.testing.assert_array_equal(fast.observer.rate, slow.observer.rate)
        np.testing.assert_array_equal(fast.solver.lam, slow.solver.lam)
        infeasible += int(signals["infeasible"].any())
        loop.step(x)
    assert np.abs(fast.observer.vhat).max() > 1e-3  # the estimates did move
    assert fast.telemetry()["topology_index"] == (1 if switching else 0)
    assert (infeasible > 0) == (seed == 0)


@pytest.fixture(scope="module", params=["rnn", "pinv"])
def running(circle10, request):
    """A controller 40 periods into the circle, and the sensing of period 40."""
    s, scene = circle10
    controller = _controller(s, _make_solver(request.param, s))
    loop = Kinematic(scene, initial_joints_rad(s))
    controller.reset(loop.sense())
    for step in range(40):
        loop.step(controller.command(step * DT_S, loop.sense(), DT_S).copy())
    return controller, loop.sense(), 40 * DT_S


def _period(controller, sensing, t_s, vhat_shift=None, ee_shift=None):
    """One period from a copy of ``controller``: (command, arm estimates after it)."""
    c = copy.deepcopy(controller)
    if vhat_shift is not None:
        arm, delta = vhat_shift
        c.observer.vhat = c.observer.vhat.copy()
        c.observer.vhat[arm] += delta
    ee_pos = sensing.ee_pos.copy()
    if ee_shift is not None:
        ee_pos[ee_shift[0]] += ee_shift[1]
    x = c.command(t_s, Sensing(sensing.q, ee_pos, sensing.jac), DT_S).copy()
    return x, c.observer.vhat.copy(), c


def test_non_neighbours_leave_an_arm_alone(running):
    """Moving arm 5's flange (or its estimate) changes nothing in arm 1's period: it is no
    neighbour of arm 1 in circle10's graph. Arm 5 itself does feel it."""
    controller, sensing, t_s = running
    x0, vhat0, _ = _period(controller, sensing, t_s)
    for shift in ({"ee_shift": (NON_NEIGHBOUR, 1e-3)}, {"vhat_shift": (NON_NEIGHBOUR, 1e-3)}):
        x, vhat, _ = _period(controller, sensing, t_s, **shift)
        np.testing.assert_array_equal(x[ARM], x0[ARM])
        np.testing.assert_array_equal(vhat[ARM], vhat0[ARM])
        assert not np.array_equal(x[NON_NEIGHBOUR], x0[NON_NEIGHBOUR]) or not np.array_equal(
            vhat[NON_NEIGHBOUR], vhat0[NON_NEIGHBOUR]
        )


@pytest.fixture(scope="module")
def running_with_faults(circle10):
    """As ``running``, through a faulty network: lost and late messages, a lost leader."""
    faults = (
        "faults=[{type: packet_loss, probability: 0.3}, {type: delay, steps: 2, from: 0.01},"
        " {type: leader_loss, arm: 5, at: 0.02}]"
    )
    s = load_scenario(SCENARIOS / "circle10.yaml", ["mode=kinematic", faults])[0]
    _, scene = circle10
    controller = _controller(s, _make_solver("rnn", s))
    loop = Kinematic(scene, initial_joints_rad(s))
    controller.reset(loop.sense())
    lost = 0
    for step in range(40):
        loop.step(controller.command(step * DT_S, loop.sense(), DT_S).copy())
        lost += int(controller.network.telemetry()["messages_lost"])
    assert lost > 50  # the faults are in force
    return controller, loop.sense(), 40 * DT_S


def test_non_neighbours_leave_an_arm_alone_through_faults(running_with_faults):
    """The mailboxes of the faulty network are per directed pair: still no leak."""
    test_non_neighbours_leave_an_arm_alone(running_with_faults)


def test_neighbours_reach_an_arm(running):
    """A neighbour's flange enters arm 1's formation error (9) and so its command in the
    same period; a neighbour's estimate enters c_1 (7), so arm 1's estimate now and its
    command in the next period."""
    controller, sensing, t_s = running
    x0, vhat0, c0 = _period(controller, sensing, t_s)
    x, _, _ = _period(controller, sensing, t_s, ee_shift=(NEIGHBOUR, 1e-3))
    assert np.abs(x[ARM] - x0[ARM]).max() > 1e-6
    x, vhat, c1 = _period(controller, sensing, t_s, vhat_shift=(NEIGHBOUR, 1e-3))
    np.testing.assert_array_equal(x[ARM], x0[ARM])
    assert np.abs(vhat[ARM] - vhat0[ARM]).max() > 1e-9
    t_next = t_s + DT_S
    next0 = c0.command(t_next, sensing, DT_S)[ARM].copy()
    next1 = c1.command(t_next, sensing, DT_S)[ARM].copy()
    assert not np.array_equal(next0, next1)


def test_bad_bounds_and_sensing_are_refused(circle10):
    s, _ = circle10
    c, o = s.controller, s.observer
    gains = Gains(c.k, c.alpha, c.eps, c.rnn_step, o.k1, o.k2, o.k3, o.hold)
    network = Network(build_schedule(s))
    with pytest.raises(ConfigError, match=r"^joint_min: got"):
        CooperativeController(
            gains, JointBounds(1.0, -1.0, -0.7, 0.7), network, build_trajectory(s), PinvSolver(10)
        )
    controller = _controller(s, _make_solver("rnn", s))
    sensing = Sensing(np.zeros((10, 6)), np.zeros((10, 3)), np.zeros((10, 3, 7)))
    with pytest.raises(ConfigError, match=r"^Sensing.q: got \(10, 6\)"):
        controller.command(0.0, sensing, DT_S)


def test_rnn_state_is_the_solvers(circle10):
    """The compiled path advances the solver's own network: its x is the command."""
    s, scene = circle10
    controller = _controller(s, _make_solver("rnn", s))
    loop = Kinematic(scene, initial_joints_rad(s))
    controller.reset(loop.sense())
    for step in range(5):  # at t = 0, vhat = e = 0: u = 0 and x stays 0
        x = controller.command(step * DT_S, loop.sense(), DT_S)
        loop.step(x)
    rnn: ProjectionRNN = controller.solver.rnn
    assert x is rnn.x and np.abs(x).max() > 0.0
    assert rnn.steps.min() >= 1 and rnn.held_arms == 0


class SplitRNN(RNNSolver):
    """The RNN through the split period: two kernels around ``RNNSolver.solve``."""

    period = SplitPeriod.period


def test_the_fused_rnn_period_is_the_split_one(circle10):
    """The RNN's one-call period (:meth:`RNNSolver.period`) and the split period of the
    other solvers around the same solve give the same commands, signals and state to the
    bit, over 60 periods with bounds active."""
    s, scene = circle10
    fused = _controller(s, _make_solver("rnn", s))
    split = _controller(s, SplitRNN(s.arms.count, s.controller.eps, s.controller.rnn_step))
    loop = Kinematic(scene, initial_joints_rad(s))
    fused.reset(loop.sense())
    split.reset(loop.sense())
    for step in range(60):
        sensing = loop.sense()
        x = fused.command(step * DT_S, sensing, DT_S).copy()
        np.testing.assert_array_equal(split.command(step * DT_S, sensing, DT_S), x)
        for name, value in fused.telemetry().items():
            np.testing.assert_array_equal(split.telemetry()[name], value, err_msg=name)
        loop.step(x)
    assert np.abs(x).max() > 0.0


def _replay_observer(s, v_d: np.ndarray) -> np.ndarray:
    """The readable :class:`VelocityObserver` through the scenario's network (faults
    included), fed only the command velocity ``v_d`` (K, 3) of each period: (K, N, 3)."""
    schedule = build_schedule(s)
    faults = FaultPlan.from_scenario(s, schedule) if s.faults else None
    network, dt_s = Network(schedule, faults=faults), s.control_dt
    o = s.observer
    obs = VelocityObserver(s.arms.count, o.k1, o.k2, o.k3, hold=o.hold)
    vhat, index, no_disp = np.zeros((len(v_d), s.arms.count, 3)), 0, np.zeros_like(obs.vhat)
    for k in range(len(v_d)):
        vhat[k] = obs.vhat
        heard = network.exchange(k * dt_s, obs.vhat, no_disp, obs.rate)
        if heard.topology_index != index:
            index = heard.topology_index
            obs.forget_history()
        a_d = (v_d[k] - v_d[k - 1]) / dt_s if k > 0 else np.zeros(3)
        heard_rate = np.zeros_like(obs.vhat)
        np.add.at(heard_rate, heard.dst, heard.rate)
        heard_rate[heard.leaders] += a_d
        c = local_disagreement(obs.vhat, heard.vhat, heard.dst, heard.leaders, v_d[k])
        weight = own_weight(heard.dst, heard.leaders)
        obs.advance(c, dt_s, weight, heard.irregular, heard_rate)
    return vhat


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rhodonea6", "circle10_faults"])
def test_the_readable_observer_replays_a_whole_run(name):
    """The estimates recorded over a whole 10 s kinematic run by the compiled period
    (rhodonea6 switches its graph at 5 s; circle10_faults loses packets, a link, a leader
    and delays messages) against the readable :class:`VelocityObserver` fed only the
    recorded command velocity through the same network: they agree to 1e-12 m/s at every
    period. (With the first-order hold the two drifted 1.7e-3 m/s apart: round-off grew
    into its chaotic error.)"""
    overrides = ["mode=kinematic", "output.video=false", "output.plots=false"]
    s = load_scenario(SCENARIOS / f"{name}.yaml", overrides)[0]
    assert s.observer.hold == "shared_rate"  # the default
    rollout = simulate(s)
    assert rollout.status == "completed", rollout.message
    series = rollout.series
    assert len(series["t"]) == round(s.duration / s.control_dt)
    replay = _replay_observer(s, series["v_d"])
    np.testing.assert_allclose(series["vhat"], replay, rtol=0.0, atol=1e-12)


# ---------------------------------------------------------------------------------------
# The compiled entries' flat arguments and the containers they are spread from
# ---------------------------------------------------------------------------------------

KERNELS = ("rnn_period",)
STAGES = ("_task_stage", "_finish_stage")  # the split period's, given the containers
CONTAINERS = {"Messages": Messages, "ObserverState": ObserverState, "PeriodArrays": PeriodArrays}


def _rebuilt(kernel) -> dict[str, tuple[str, ...]]:
    """The containers a compiled entry rebuilds from its flat arguments: the container's
    name, and the names of the arguments it is given, in order."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(kernel.py_func)))
    found = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) in CONTAINERS:
            assert not node.keywords and all(isinstance(a, ast.Name) for a in node.args)
            found[node.func.id] = tuple(a.id for a in node.args)
    return found


def test_the_entries_that_take_spread_containers_are_the_ones_checked():
    """Every compiled function that the controller calls with spread arguments is one of
    KERNELS, and each of those rebuilds the containers it is spread from."""
    tree = ast.parse(inspect.getsource(controller_module))
    spread = {
        node.func.id
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and any(isinstance(a, ast.Starred) for a in node.args)
        and hasattr(getattr(controller_module, node.func.id, None), "py_func")
    }
    assert spread == set(KERNELS)
    assert set(_rebuilt(controller_module.rnn_period)) == set(CONTAINERS)


@pytest.mark.parametrize("name", KERNELS)
def test_an_entrys_arguments_run_as_the_fields_of_its_containers(name):
    """The parameters of a compiled entry hold, in a run, the fields of each container it
    rebuilds, in the container's order (a name taken by an earlier container gets
    ``_out``: PeriodArrays's ``vhat``, ``z``, ``rate``), and it rebuilds the container from them
    in that order: a field added, dropped or moved in Messages, ObserverState or PeriodArrays but
    not in the entry fails here."""
    kernel = getattr(controller_module, name)
    params = list(inspect.signature(kernel.py_func).parameters)
    for container, args in _rebuilt(kernel).items():
        fields = CONTAINERS[container]._fields
        assert [a.removesuffix("_out") for a in args] == list(fields), container
        start = params.index(args[0])
        assert params[start : start + len(args)] == list(args), container


class _Recording:
    """A solver that keeps the period's inputs."""

    inputs: PeriodInputs

    def period(self, inputs, dt_s):
        self.inputs = inputs
        return super().period(inputs, dt_s)


class RecordingRNN(_Recording, RNNSolver):
    pass


class RecordingSplitRNN(_Recording, SplitRNN):
    pass


def _assert_named_right(kernel, args: tuple, solver) -> None:
    """Each of ``args`` handed to the compiled ``kernel`` is what its parameter's name
    says: a container's field, a :class:`PeriodInputs` field, or the solver's own state
    (by identity)."""
    bound = inspect.signature(kernel.py_func).bind(*args).arguments
    inputs, rnn = solver.inputs, solver.rnn
    containers = {"Messages": inputs.messages, "ObserverState": inputs.observer}
    containers["PeriodArrays"] = inputs.work
    named = {"x": rnn.x, "lam": rnn.lam, "steps": rnn.steps, "basis": rnn.basis}
    named |= {"slack": rnn.slack, "least_squares": solver._least_squares}
    named |= {"rnn_params": solver._params, "status_out": solver._status}
    named["linear"] = solver._linear
    # circle10 runs without controller.avoidance: the kernels get no inequality rows
    named |= dict.fromkeys(("row_a", "row_b", "row_mu", "row_n"))
    named["pinv"] = None  # the RNN, not the foil
    for container, names in _rebuilt(kernel).items():
        named |= dict(zip(names, containers[container], strict=True))
    for name, value in bound.items():
        if name in PeriodInputs._fields:
            assert value is getattr(inputs, name), name
        else:
            assert value is named[name], name


def _assert_stage_named_right(kernel, args: tuple, solver) -> None:
    """Each of ``args`` handed to a split period's stage is what its parameter's name
    says: the containers themselves, a :class:`PeriodInputs` field, the solver's own state
    (by identity), or the split's zero linear term."""
    bound = inspect.signature(kernel.py_func).bind(*args).arguments
    inputs, rnn = solver.inputs, solver.rnn
    named = {"msgs": inputs.messages, "obs": inputs.observer, "work": inputs.work}
    named |= {"target": inputs.v_d, "target_disp": inputs.d_0, "x": rnn.x, "lam": rnn.lam}
    named["rows"] = None  # circle10 runs without controller.avoidance
    for name, value in bound.items():
        if name in PeriodInputs._fields:
            assert value is getattr(inputs, name), name
        elif name == "linear":  # the split's zeros
            assert value.shape == rnn.x.shape and not value.any(), name
        else:
            assert value is named[name], name


@pytest.mark.parametrize("fused", [True, False])
def test_each_argument_the_kernels_get_is_the_one_their_signature_names(
    circle10, monkeypatch, fused
):
    """A few periods through the RNN's one-call period and the split one, each compiled
    entry checking what it is handed before it runs (:func:`_assert_named_right`,
    :func:`_assert_stage_named_right`), so that a call that spreads its arguments in
    another order fails here."""
    s, scene = circle10
    checked: list[str] = []
    kind = RecordingRNN if fused else RecordingSplitRNN
    resolution = Resolution(infeasible="least_squares")  # the RNN's slack is passed
    solver = kind(s.arms.count, s.controller.eps, s.controller.rnn_step, resolution)
    check = _assert_named_right if fused else _assert_stage_named_right
    for name in KERNELS if fused else STAGES:  # (rnn_period compiles a call of each stage)
        kernel = getattr(controller_module, name)

        def checking(*args, _kernel=kernel):
            check(_kernel, args, solver)
            checked.append(_kernel.__name__)
            return _kernel(*args)

        monkeypatch.setattr(controller_module, name, checking)
    controller = _controller(s, solver)
    loop = Kinematic(scene, initial_joints_rad(s))
    controller.reset(loop.sense())
    for step in range(3):
        loop.step(controller.command(step * DT_S, loop.sense(), DT_S).copy())
    assert checked == (["rnn_period"] if fused else ["_task_stage", "_finish_stage"]) * 3


@pytest.mark.parametrize("n_task", [3, 6])
def test_the_pinv_foil_is_numpys_clipped_pseudo_inverse(n_task):
    """``pinv_clipped_into`` against ``np.clip(np.linalg.pinv(J) @ u, lo, hi)`` (numpy's SVD)
    on 400 random J: full rank to within 30 eps cond(J)^2 relative (it goes through J J^T),
    of rank n - 1 (a row a multiple of another) to 1e-12 relative (the zero mode dropped,
    not inverted), and a zero J gives zero; the bounds clip it as np.clip does."""
    rng = np.random.default_rng(7)
    jac = 0.5 * rng.normal(size=(400, n_task, 7))
    u = rng.normal(size=(400, n_task))
    free = np.full((400, 7), np.inf)
    x = np.empty((400, 7))
    pinv_clipped_into(jac, u, -free, free, PINV_RTOL, x)
    exact = np.einsum("nij,nj->ni", np.linalg.pinv(jac), u)
    error = np.abs(x - exact).max(axis=1) / np.abs(exact).max(axis=1)
    assert np.all(error <= 30 * np.finfo(float).eps * np.linalg.cond(jac) ** 2)
    deficient = jac.copy()
    deficient[:, -1] = 0.7 * deficient[:, 0]
    pinv_clipped_into(deficient, u, -free, free, PINV_RTOL, x)
    exact = np.einsum("nij,nj->ni", np.linalg.pinv(deficient), u)
    assert np.abs(x - exact).max() <= 1e-12 * np.abs(exact).max()
    pinv_clipped_into(np.zeros_like(jac[:2]), u[:2], -free[:2], free[:2], PINV_RTOL, x[:2])
    assert not x[:2].any()
    lo, hi = -0.3 * np.ones((400, 7)), 0.2 * np.ones((400, 7))
    pinv_clipped_into(jac, u, lo, hi, PINV_RTOL, x)
    clipped = np.clip(np.einsum("nij,nj->ni", np.linalg.pinv(jac), u), lo, hi)
    assert 0 < np.mean(x == lo) + np.mean(x == hi) < 1
    np.testing.assert_allclose(x, clipped, rtol=0, atol=1e-12)


def test_a_wound_up_network_takes_as_few_pieces_as_a_fresh_basis_allows(monkeypatch):
    """circle10 kinematic, seed 114, k = 10: from about 1 s on its QPs turn infeasible and
    the multipliers wind up to 2.5e4 by 3 s. The network's exact steps per arm and period
    stay those of cold-started eigenproblems (measured 1.59 on average, 27 at most, over
    the 4 s, either way): the warm basis is made orthonormal again at each piece. Drifting
    by 1e-14 (a1fa096), its round-off times the multipliers crossed the switching band,
    and arms took 20 000 steps a period, the cap (134 on average)."""
    s = load_scenario(
        SCENARIOS / "circle10.yaml", ["mode=kinematic", "controller.k=10", "seed=114", "duration=4"]
    )[0]
    steps = []
    advance = Simulation.advance

    def counting(self, step, record):
        advance(self, step, record)
        steps.append(self.controller.solver.rnn.steps.copy())

    monkeypatch.setattr(Simulation, "advance", counting)
    rollout = simulate(s, loop="reference")
    steps = np.array(steps)
    assert len(steps) == 4000 and rollout.series["infeasible"].sum() > 1000
    assert np.abs(rollout.series["lam"]).max() > 2e4
    assert steps.mean() < 2.0 and steps.max() < 100, (steps.mean(), steps.max())
