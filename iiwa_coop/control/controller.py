"""Controllers: the paper's distributed scheme and its baselines, behind one interface.

Every control period, each arm i (docs/paper.md, "The scheme, per arm i"):

1. hears its neighbours' ``vhat_j`` and ``d_j`` (and, if a leader, ``v_d`` and ``d_0``);
2. forms the estimate disagreement ``c_i`` and advances the observer (7);
3. forms the formation error ``e_i`` (9) and the task velocity ``u_i = vhat_i - k e_i`` (10);
4. bounds its joint speeds by escape velocity (12c) and solves the QP (12) with the
   recurrent network (16), whose state is the joint-velocity command.

The baselines differ in one place each (``controller.method``):

- ``rnn``: the paper's scheme.
- ``no_feedback``: eq. (8), ``u_i = vhat_i`` (the method of the paper's reference [11]).
- ``qp``: the same QP (12) solved exactly every period (daqp).
- ``pinv``: resolved rate, ``x = J^+ u`` clipped to the bounds (12c).
- ``centralized``: every arm hears the command (B = I).
- ``hold``: zero joint velocity; the physics floor.

With ``controller.avoidance`` each arm's QP also carries its velocity-damper rows
(:mod:`iiwa_coop.control.avoidance`), which the solvers take as inequality rows.

The arrays are stacked over arms for speed, but row i uses only arm i's own sensing and
the messages delivered to arm i (tests/test_controller.py changes a non-neighbour's state
and checks that arm i's command does not move). Each period runs in compiled kernels
composed from the modules' own: the solver owns the period (:meth:`RNNSolver.period` is
one compiled call from Python, the other solvers call two kernels around their ``solve``),
and it gives the step-by-step composition of the modules' public functions to the bit
(tests/test_controller.py keeps that readable composition).

The kernels take named data: the scalars as record arrays (:data:`iiwa_coop.control.qp.QP_PARAMS`,
:data:`iiwa_coop.control.observer.OBSERVER_COEFFS`, :data:`RNN_PARAMS`) and the arrays flat, which
the compiled entries bundle into the NamedTuples :class:`Messages`, :class:`ObserverState`
and :class:`PeriodArrays` (a NamedTuple passed from Python costs microseconds per call; built
inside, nothing measurable).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple, Protocol

import numpy as np
from numba import types
from numba.extending import overload

from iiwa_coop.comms.network import CompiledNetwork, Delivery, Network
from iiwa_coop.control.avoidance import Avoidance
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.eigen import sym_eig
from iiwa_coop.control.observer import VelocityObserver, observer_step
from iiwa_coop.control.pose import (
    POSE_DIM,
    PoseTask,
    pose_qps_into,
    rotations_into,
    task_errors_into,
)
from iiwa_coop.control.qp import (
    ArmQPs,
    Inequalities,
    centring_into,
    centring_term,
    certify,
    certify_rows,
    check_unsure,
    kkt_into,
    period_qps_into,
    qp_params,
    solve_exact_rows,
    solve_least_squares,
)
from iiwa_coop.control.rnn import (
    PAPER,
    ProjectionRNN,
    Resolution,
    Rows,
    advance_all_warm,
    advance_resolved,
    check_inputs,
    rows_or_none,
)
from iiwa_coop.errors import ConfigError
from iiwa_coop.jit import borrowing, njit
from iiwa_coop.trajectory import Trajectory
from iiwa_coop.world.arm import ARM_DOF

RNN_PARAMS = np.dtype(
    [
        ("tau_period", np.float64),
        ("tau_cap", np.float64),
        ("centring", np.bool_),
        ("centring_gain", np.float64),
        ("least_squares", np.bool_),
        ("sigma", np.float64),
    ]
)
"""The RNN's call: the period and the step cap in units of eps, and its
:class:`iiwa_coop.control.rnn.Resolution` (centring and its gain, least squares and its sigma)."""

PERIOD_STATUS = np.dtype(
    [
        ("delivered", np.bool_), ("status", np.int64), ("held_arms", np.int64),
        ("n_unsure", np.int64), ("step_cap_periods", np.int64),
    ]
)  # fmt: skip
"""What the RNN's period kernel reports (one record; see :class:`PeriodStatus`)."""


@dataclass(frozen=True)
class Sensing:
    """What the arms measure at the start of a control period (world frame). With
    ``controller.task: pose`` also the flange rotations, the 6 x 7 Jacobians (translational
    rows over rotational rows) and, read at reset only, the payload's initial position.
    With ``controller.avoidance`` also the payload's pose, which its damper rows against the
    payload sense (:mod:`iiwa_coop.control.avoidance`)."""

    q: np.ndarray  # (N, 7) joint angles, rad
    ee_pos: np.ndarray  # (N, 3) flange positions, m
    jac: np.ndarray  # (N, 3, 7) flange translational Jacobians, m/rad; (N, 6, 7) for pose
    ee_rot: np.ndarray | None = None  # (N, 3, 3) flange rotations (task: pose)
    payload_pos: np.ndarray | None = None  # (3,) the payload's position, m (task: pose)
    payload_pose: np.ndarray | None = None  # (7,) its position (m) and quaternion (avoidance)

    def moved(self, ee_pos: np.ndarray) -> Sensing:
        """The same sensing with the flange positions ``ee_pos`` (a measurement's noise)."""
        return replace(self, ee_pos=ee_pos)


@dataclass(frozen=True)
class Gains:
    """``k`` (10), ``alpha`` (12c), ``eps`` and its integration step (16), ``k1..k3`` (7)."""

    k: float
    alpha: float
    eps: float
    rnn_step_s: float | None
    k1: float
    k2: float
    k3: float
    observer_hold: str = "shared_rate"


@dataclass(frozen=True)
class JointBounds:
    """The controller's joint-angle and joint-speed bounds (12c), rad and rad/s."""

    angle_min: float
    angle_max: float
    speed_min: float
    speed_max: float


class Controller(Protocol):
    """What the loop runs each control period: the whole team's joint-velocity targets from
    the sensing of one period."""

    def reset(self, sensing: Sensing) -> None: ...

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        """Joint-velocity targets (N, 7) for the period starting at ``t_s``."""
        ...

    def telemetry(self) -> dict[str, np.ndarray]:
        """Internal signals of the last command, to be recorded."""
        ...


class HoldController:
    """Zero joint velocity: the cost floor of the physics loop."""

    def __init__(self, n_arms: int) -> None:
        self._zeros = np.zeros((n_arms, ARM_DOF))

    def reset(self, sensing: Sensing) -> None:
        del sensing

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        return self._zeros

    def telemetry(self) -> dict[str, np.ndarray]:
        return {}


class Messages(NamedTuple):
    """What the arms heard this period (:class:`iiwa_coop.comms.network.Delivery`), as the
    compiled kernels read it: message p carries ``sent_vhat[src[p]]``, ``sent_disp[src[p]]``
    and ``sent_rate[src[p]]`` to arm ``dst[p]``. E messages, S rows sent, N arms, d the task
    dimension (3, or 6 with ``task: pose``)."""

    src: np.ndarray
    """(E,) int: the row of ``sent_*`` that each message carries."""
    dst: np.ndarray
    """(E,) int: the arm that receives each message."""
    sent_vhat: np.ndarray
    """(S, d) the velocity estimates sent (vhat_j), m/s."""
    sent_disp: np.ndarray
    """(S, d) the displacements sent (d_j), m."""
    sent_rate: np.ndarray
    """(S, d) the estimates of the command's rate sent (a_d), m/s^2."""
    leaders: np.ndarray
    """(N,) bool: the arms that hear the command node now (b_i = 1)."""


class ObserverState(NamedTuple):
    """The observer's state and step (:meth:`VelocityObserver.step_state`), which arms
    restart their first-order hold this period, and the command node's rate a_d (what
    leaders hear besides v_d under the shared-rate hold). N arms, d the task dimension."""

    vhat: np.ndarray
    """(N, d) the velocity estimates vhat_i of (7), m/s."""
    z: np.ndarray
    """(N, d) the observer's integral state z_i of (7)."""
    heard_prev: np.ndarray
    """(N, d) the heard part m_i of c_i in the previous period (the hold's last sample)."""
    weight_prev: np.ndarray
    """(N,) own_weight of the previous period (a changed heard set restarts the hold)."""
    restart: np.ndarray
    """(N,) bool: the arms whose first-order hold restarts this period."""
    ramp_on: bool
    """The first-order hold extrapolates the heard part (else a zero-order hold)."""
    shared: bool
    """The shared-rate hold: the ramp is the heard rates (``PeriodArrays.heard_rate``)."""
    command_rate: np.ndarray
    """(d,) the command node's rate a_d, m/s^2 (what leaders hear)."""
    coeffs: np.ndarray
    """(1,) the exact step's coefficients, an
    :data:`~iiwa_coop.control.observer.OBSERVER_COEFFS` record."""


class PeriodArrays(NamedTuple):
    """What one period computes, preallocated (valid until the next period). N arms,
    E messages, d the task dimension, m = 7 joints."""

    c: np.ndarray
    """(N, d) the velocity disagreement c_i of (7)."""
    e: np.ndarray
    """(N, d) the formation error e_i of (9), m."""
    u: np.ndarray
    """(N, d) the QPs' (12a) task velocities u_i = vhat_i - k e_i (10), m/s."""
    lo: np.ndarray
    """(N, m) the QPs' lower joint-speed bounds (12c), rad/s."""
    hi: np.ndarray
    """(N, m) the QPs' upper joint-speed bounds (12c), rad/s."""
    heard_rate: np.ndarray
    """(N, d) the heard rates sum_j a_ij rate_j + b_i a_d (the shared-rate hold's ramp)."""
    heard: np.ndarray
    """(N, d) the heard part m_i of c_i, the observer's new ``heard_prev``."""
    weight: np.ndarray
    """(N,) own_weight, sum_j a_ij + b_i over the messages heard."""
    vhat: np.ndarray
    """(N, d) the observer's new velocity estimates (7), m/s."""
    z: np.ndarray
    """(N, d) the observer's new integral state (7)."""
    rate: np.ndarray
    """(N, d) each arm's new estimate of the command's rate v_d', m/s^2."""
    residual: np.ndarray
    """(N,) ``|J_i x_i - u_i|`` of the solver's point, the residual of (12a), m/s."""
    infeasible: np.ndarray
    """(N,) bool: the certificate's verdict, the arms whose QP (12) is infeasible."""
    kkt_primal: np.ndarray
    """(N,) the KKT conditions' primal residual at the solver's point."""
    kkt_dual: np.ndarray
    """(N,) the KKT conditions' dual residual at the solver's point."""
    kkt_complementarity: np.ndarray
    """(N,) the KKT conditions' complementarity residual at the solver's point."""
    heard_vhat: np.ndarray
    """(E, d) each message's velocity estimate, gathered from ``Messages.sent_vhat``, m/s."""
    heard_disp: np.ndarray
    """(E, d) each message's displacement, gathered from ``Messages.sent_disp``, m."""

    @classmethod
    def empty(cls, n_arms: int, n_messages: int, dim: int = 3) -> PeriodArrays:
        """Zeros for ``n_arms`` arms, ``n_messages`` messages, task dimension ``dim``."""

        def rows(*shape: int) -> np.ndarray:
            return np.zeros((n_arms, *shape))

        return cls(
            c=rows(dim),
            e=rows(dim),
            u=rows(dim),
            lo=rows(ARM_DOF),
            hi=rows(ARM_DOF),
            heard_rate=rows(dim),
            heard=rows(dim),
            weight=np.zeros(n_arms),
            vhat=rows(dim),
            z=rows(dim),
            rate=rows(dim),
            residual=np.zeros(n_arms),
            infeasible=np.zeros(n_arms, dtype=np.bool_),
            kkt_primal=np.zeros(n_arms),
            kkt_dual=np.zeros(n_arms),
            kkt_complementarity=np.zeros(n_arms),
            heard_vhat=np.zeros((n_messages, dim)),
            heard_disp=np.zeros((n_messages, dim)),
        )


class PeriodInputs(NamedTuple):
    """Everything one period of the scheme reads (Python side). With ``task: pose`` the
    vectors are 6-D (:mod:`iiwa_coop.control.pose`): ``v_d`` the twist (v_d, w_d), ``d_0`` and
    ``disp`` the poses (dp, log dR), ``jac`` (N, 6, 7); ``lever`` the lever arms (N, 3), m,
    and ``k_r`` the orientation gain. ``lever`` None: the paper's position task."""

    messages: Messages
    observer: ObserverState
    v_d: np.ndarray  # (3,) m/s
    d_0: np.ndarray  # (3,) m
    disp: np.ndarray  # (N, 3) flange displacements d_i, m
    q: np.ndarray  # (N, 7) rad
    jac: np.ndarray  # (N, 3, 7) m/rad
    qp_params: np.ndarray  # (1,) QP_PARAMS
    work: PeriodArrays
    lever: np.ndarray | None = None  # (N, 3) m, task: pose
    k_r: float = 0.0  # 1/s, task: pose
    rows: Inequalities | None = None  # collision avoidance's rows A_i x_i <= b_i


class PeriodStatus(NamedTuple):
    """What a period's kernel reports: every message addressed to an arm; the RNN's
    input check (0 fine, see :func:`iiwa_coop.control.rnn.check_inputs`); arms that hit the RNN's
    step cap (:data:`~iiwa_coop.control.rnn.MAX_STEPS_PER_ARM`); arms that the certificate
    left unsure (to decide exactly); and, kept from period to period, the periods so far in
    which an arm hit the step cap."""

    delivered: bool
    status: int
    held_arms: int
    n_unsure: int
    step_cap_periods: int


class CompiledPeriods(NamedTuple):
    """What a compiled loop reads and writes to run :class:`CooperativeController`'s periods
    (:meth:`CooperativeController.compiled_periods`): the network as it delivers, the
    observer's constants, the controller's, the RNN's state, and the two work sets."""

    network: CompiledNetwork
    ramp_on: bool  # the first-order hold extrapolates (but not in a period that switches)
    shared: bool
    coeffs: np.ndarray
    ee_pos0: np.ndarray
    v_d_prev: np.ndarray  # (3,) the last period's v_d, updated as periods run
    qp_params: np.ndarray
    topology_index: np.ndarray  # (1,) int64: the topology in force, updated as periods run
    x: np.ndarray
    lam: np.ndarray
    steps: np.ndarray
    basis: np.ndarray | None
    linear: np.ndarray
    slack: np.ndarray | None  # None: the paper's resolution, (16) as printed
    least_squares: np.ndarray
    rnn_params: np.ndarray
    status: np.ndarray
    works: tuple[PeriodArrays, PeriodArrays]
    flip: int  # the work set the next period writes
    pose: PosePeriods | None  # the pose task's grasps; None: the position task
    pinv: np.ndarray | None  # (1,) the pinv foil's cutoff (PINV_RTOL); None: the RNN (16)


class PosePeriods(NamedTuple):
    """The pose task's part of :class:`CompiledPeriods` (:mod:`iiwa_coop.control.pose`):
    the lever arms ``o_i`` (N, 3), the rotational feedback gain ``k_r`` (0 without
    feedback), and the flanges' positions (N, 3) and rotations (N, 3, 3) at t = 0."""

    lever: np.ndarray
    k_r: float
    ee_pos0: np.ndarray
    ee_rot0: np.ndarray


class JointSolver(Protocol):
    """Maps the per-arm QPs (12) of one period to joint velocities."""

    @property
    def lam(self) -> np.ndarray:
        """(N, 3) equality multipliers (zeros where the solver has none)."""
        ...

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray: ...

    def period(self, inputs: PeriodInputs, dt_s: float) -> tuple[np.ndarray, PeriodStatus]:
        """The whole period around the solve: (7), (9), (10), (12c), the solve, the
        observer's step and the checks; returns the command and the status."""
        ...

    def row_multipliers(self, shape: tuple[int, int]) -> np.ndarray | None:
        """The inequality rows' multipliers that persist between periods, (N, P) (zeros
        when P changes), for the rows' owner to move slot by slot; None if none persist."""
        ...

    def reset(self) -> None: ...


_RowArrays = tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]
"""The rows' arrays a kernel takes flat (:class:`iiwa_coop.control.rnn.Rows`), None for none."""


class SplitPeriod:
    """The period as two kernels around ``self.solve`` (for solvers that are not compiled);
    with ``resolution.redundancy: centring`` the QPs carry the centring term."""

    lam: np.ndarray
    resolution: Resolution = PAPER

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray:
        raise NotImplementedError

    def period(self, inputs: PeriodInputs, dt_s: float) -> tuple[np.ndarray, PeriodStatus]:
        o, w = inputs.observer, inputs.work
        if not _task_stage(
            inputs.messages, o, inputs.v_d, inputs.d_0, inputs.disp, inputs.q,
            inputs.qp_params, w, inputs.lever, inputs.k_r,
        ):  # fmt: skip
            return inputs.work.u, PeriodStatus(False, 0, 0, 0, 0)
        linear = None
        if self.resolution.redundancy == "centring":
            p = inputs.qp_params[0]
            gain = self.resolution.centring_gain
            linear = centring_term(inputs.q, p["angle_min"], p["angle_max"], gain)
        rows = inputs.rows
        x = self.solve(ArmQPs.unchecked(inputs.jac, w.u, w.lo, w.hi, linear, rows), dt_s)
        lin = np.zeros_like(x) if linear is None else linear
        mu_rows = None if rows is None else Rows(rows.a, rows.b, self.mu, rows.count)
        n_unsure = _finish_stage(o, inputs.jac, inputs.qp_params, x, self.lam, lin, w, mu_rows)
        return x, PeriodStatus(True, 0, 0, n_unsure, 0)

    _mu: np.ndarray  # (N, P) the rows' multipliers of the last solve

    @property
    def mu(self) -> np.ndarray:
        """(N, P) the rows' multipliers of the last solve (zeros where the solver has none)."""
        return self._mu

    def row_multipliers(self, shape: tuple[int, int]) -> np.ndarray | None:
        if self._mu.shape != shape:
            self._mu = np.zeros(shape)
        return None


class RNNSolver:
    """The recurrent network (16), integrated over the control period; its period is one
    compiled call (:func:`rnn_period`).

    With ``resolution.infeasible: least_squares``, an arm runs the least-squares form in
    the period after the one whose QP (12) was certified infeasible (the certificate
    decides a period's QP after its solve, daqp deciding the unsure arms), and the paper's
    (16) in the period after a feasible one."""

    def __init__(
        self,
        n_arms: int,
        eps: float,
        step_s: float | None,
        resolution: Resolution = PAPER,
        n_task: int = 3,
    ) -> None:
        self.rnn = ProjectionRNN(n_arms, eps, step_s=step_s, n_task=n_task, resolution=resolution)
        self.resolution = resolution
        self._params = np.zeros(1, dtype=RNN_PARAMS)
        self._params["centring"] = resolution.redundancy == "centring"
        self._params["centring_gain"] = resolution.centring_gain
        self._params["least_squares"] = resolution.infeasible == "least_squares"
        self._params["sigma"] = self.rnn.sigma
        self._params_dt_s = -1.0
        self._status = np.zeros(1, dtype=PERIOD_STATUS)
        self._linear = np.zeros_like(self.rnn.x)
        self._least_squares = np.zeros(n_arms, dtype=np.bool_)
        self._last_infeasible: np.ndarray | None = None

    @property
    def lam(self) -> np.ndarray:
        return self.rnn.lam

    @property
    def step_cap_periods(self) -> int:
        """The periods so far in which an arm's network reached
        :data:`~iiwa_coop.control.rnn.MAX_STEPS_PER_ARM` (the rest of such a period ran
        without switching at a bound)."""
        return int(self._status[0]["step_cap_periods"])

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray:
        return self.rnn.advance(qps, dt_s)

    def period(self, inputs: PeriodInputs, dt_s: float) -> tuple[np.ndarray, PeriodStatus]:
        rnn = self.rnn
        tau_period = rnn.check_call(inputs.jac.shape, dt_s)
        if dt_s != self._params_dt_s:
            self._params["tau_period"], self._params["tau_cap"] = tau_period, rnn.tau_cap
            self._params_dt_s = dt_s
        if self.resolution.infeasible == "least_squares" and self._last_infeasible is not None:
            np.copyto(self._least_squares, self._last_infeasible)  # decided in full by now
        m, o, w = inputs.messages, inputs.observer, inputs.work
        self._last_infeasible = w.infeasible
        refs = (
            inputs.v_d, inputs.d_0, inputs.disp, inputs.q, inputs.jac, inputs.qp_params,
            inputs.lever, inputs.k_r,
        )  # fmt: skip
        rows = rnn.row_state(inputs.rows)
        # slack None: (16) as printed; rows None: no inequality rows (both pruned)
        slack = None if self.resolution.paper and rows is None else rnn.slack
        flat: _RowArrays = (None, None, None, None)
        if rows is not None:
            flat = (rows.a, rows.b, rows.mu, rows.n_rows)
        state = (
            rnn.x, rnn.lam, rnn.steps, rnn.basis, self._linear, slack,
            self._least_squares, self._params, self._status, *flat,
        )  # fmt: skip
        rnn_period(*m, *o, *refs, *state, *w, None)
        result = PeriodStatus(*self._status[0].item())
        if result.delivered:
            rnn.finish(result.status, result.held_arms, w.lo, w.hi)
        return rnn.x, result

    @property
    def mu(self) -> np.ndarray:
        """(N, P) the network's row multipliers."""
        return self.rnn.mu

    def row_multipliers(self, shape: tuple[int, int]) -> np.ndarray | None:
        if self.rnn.mu.shape != shape:
            self.rnn.mu = np.zeros(shape)
        return self.rnn.mu

    def reset(self) -> None:
        self.rnn.reset()
        self._least_squares[:] = False
        self._last_infeasible = None
        self._status[:] = 0


class ExactQPSolver(SplitPeriod):
    """The QP (12) solved to optimality each period, with the objective of
    ``resolution.redundancy``. Infeasible arms get, with ``infeasible: paper``, the nearest
    point of the box to the minimum-norm solution (the RNN's limit is not defined there),
    with ``least_squares`` the least-squares form's optimum (the RNN's limit there). With
    inequality rows, an infeasible arm gets the least-squares form's optimum with the rows
    kept hard, whatever the policy, and the box's point where rows and box do not meet."""

    def __init__(self, n_arms: int, resolution: Resolution = PAPER, n_task: int = 3) -> None:
        self.lam = np.zeros((n_arms, n_task))
        self._x = np.zeros((n_arms, ARM_DOF))
        self._mu = np.zeros((n_arms, 0))
        self.resolution = resolution

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray:
        if qps.rows is not None and self._mu.shape != qps.rows.b.shape:
            self._mu = np.zeros(qps.rows.b.shape)
        for i in range(len(qps.jac)):
            arm = (qps.jac[i], qps.task_vel[i], qps.lo[i], qps.hi[i])
            a, b = qps.arm_rows(i)
            x, lam, mu = solve_exact_rows(*arm, a, b, qps.arm_linear(i))
            if x is None and (self.resolution.infeasible == "least_squares" or b is not None):
                leak = self.resolution.least_squares_leak
                x, lam = solve_least_squares(*arm, leak, qps.arm_linear(i), a, b)
            if x is None:
                x = np.clip(np.linalg.pinv(qps.jac[i]) @ qps.task_vel[i], qps.lo[i], qps.hi[i])
                lam = np.zeros(len(qps.task_vel[i]))
            self._x[i], self.lam[i] = x, lam
            if b is not None:
                self._mu[i] = 0.0
                if mu is not None:
                    self._mu[i, : len(b)] = mu
        return self._x

    def reset(self) -> None:
        self.lam[:] = 0.0
        self._x[:] = 0.0


class PinvSolver(SplitPeriod):
    """Resolved rate: ``x = J^+ u``, then clipped to [lo, hi] (Sec. III-B's foil), by
    :func:`pinv_clipped_into` in both loops. The solver's state that the compiled loop
    reads (:meth:`CooperativeController.compiled_periods`) is inert but for ``x``: no
    multipliers (``lam`` stays zero), no steps, no linear term."""

    def __init__(self, n_arms: int, n_task: int = 3) -> None:
        self.lam = np.zeros((n_arms, n_task))
        self._mu = np.zeros((n_arms, 0))
        self.x = np.zeros((n_arms, ARM_DOF))
        self.steps = np.zeros(n_arms, dtype=np.int64)
        self.linear = np.zeros((n_arms, ARM_DOF))
        self.least_squares = np.zeros(n_arms, dtype=np.bool_)
        self.params = np.zeros(1, dtype=RNN_PARAMS)
        self.status = np.zeros(1, dtype=PERIOD_STATUS)
        self.cutoff = np.array([PINV_RTOL])

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray:
        pinv_clipped_into(qps.jac, qps.task_vel, qps.lo, qps.hi, PINV_RTOL, self.x)
        return self.x

    def reset(self) -> None:
        self.x[:] = 0.0


PINV_RTOL = 7 * 2.0**-52
"""The modes of ``J J^T`` whose eigenvalue is at most this times the largest are dropped
from ``J^+`` (``max(n, m) eps``, m = 7 joints): the eigenvalues carry an absolute error of
about ``eps`` times the largest, so a smaller one is round-off of a zero. That drops the
singular values below ``sqrt(7 eps) = 3.9e-8`` times the largest, where numpy's ``pinv``
(SVD) drops those below ``7 eps``; between the two J is singular to within round-off of
its square, and ``J^+ u`` is clipped to the bounds either way."""


@borrowing(cache=True)
def pinv_clipped_into(jac, u, lo, hi, rtol, x):
    """``x_i = clip(J_i^+ u_i, lo_i, hi_i)`` for each arm (``jac`` (N, n, m)): the
    minimum-norm solution of (12a), ``J^T U diag(1 / kappa) U^T u`` over ``J J^T = U
    diag(kappa) U^T`` (:func:`~iiwa_coop.control.eigen.sym_eig`), dropping the modes whose
    eigenvalue is at most ``rtol`` times the largest (:data:`PINV_RTOL`); then clipped to the
    bounds (12c). Agrees with ``np.clip(np.linalg.pinv(J) @ u, lo, hi)`` to about ``eps
    cond(J)^2`` relative (tests/test_controller.py), and is the same code in both loops."""
    n_arms, n_task, n_joints = jac.shape
    gram, basis = np.empty((n_task, n_task)), np.empty((n_task, n_task))
    coef, dual = np.empty(n_task), np.empty(n_task)
    for i in range(n_arms):
        for r in range(n_task):
            for c in range(n_task):
                acc = 0.0
                for j in range(n_joints):
                    acc += jac[i, r, j] * jac[i, c, j]
                gram[r, c] = acc
        sym_eig(gram, basis)
        kappa_max = 0.0
        for k in range(n_task):
            kappa_max = max(kappa_max, gram[k, k])
        cutoff = rtol * kappa_max
        for k in range(n_task):
            proj = 0.0
            for r in range(n_task):
                proj += basis[r, k] * u[i, r]
            coef[k] = proj / gram[k, k] if gram[k, k] > cutoff else 0.0
        for r in range(n_task):  # (J J^T)^+ u
            acc = 0.0
            for k in range(n_task):
                acc += basis[r, k] * coef[k]
            dual[r] = acc
        for j in range(n_joints):
            acc = 0.0
            for r in range(n_task):
                acc += jac[i, r, j] * dual[r]
            x[i, j] = min(max(acc, lo[i, j]), hi[i, j])


class CooperativeController:
    """The paper's scheme: observer (7), formation feedback (9)-(10), QP (12) solver; on
    the full pose (6-D, :mod:`iiwa_coop.control.pose`) with ``pose`` given (``task: pose``);
    with ``avoidance`` given, each arm's QP carries its velocity-damper rows
    (:mod:`iiwa_coop.control.avoidance`)."""

    def __init__(
        self,
        gains: Gains,
        bounds: JointBounds,
        network: Network,
        trajectory: Trajectory,
        solver: JointSolver,
        feedback: bool = True,
        pose: PoseTask | None = None,
        avoidance: Avoidance | None = None,
    ) -> None:
        n_arms = network.schedule.topologies[0].n_arms
        self.avoidance = avoidance
        self.gains, self.bounds, self.network = gains, bounds, network
        self.trajectory, self.solver = trajectory, solver
        self.k_feedback = gains.k if feedback else 0.0
        self.pose = pose
        self.dim = 3 if pose is None else POSE_DIM
        self._k_r = 0.0 if pose is None or not feedback else pose.k_r
        self.observer = self._new_observer(n_arms)
        self.ee_pos0 = np.zeros((n_arms, 3))
        self._topology_index = 0
        self._no_restart = np.zeros(n_arms, dtype=np.bool_)
        limits = (bounds.angle_min, bounds.angle_max, bounds.speed_min, bounds.speed_max)
        velocity_bounds(np.zeros((1, ARM_DOF)), *limits, gains.alpha)  # ConfigError if bad
        self.qp_params = qp_params(limits, gains.alpha, self.k_feedback)
        self._works = self._new_period_arrays(n_arms)
        self._flip = 0
        self._signals: dict[str, np.ndarray] = {}
        self._index_signal = np.array(0)
        self._v_d_prev: np.ndarray | None = None

    def reset(self, sensing: Sensing) -> None:
        n_arms = len(sensing.q)
        self.ee_pos0 = sensing.ee_pos.copy()
        if self.pose is not None:
            self.pose.reset(sensing.ee_pos, sensing.ee_rot, sensing.payload_pos)
        self.observer = self._new_observer(n_arms)
        self._topology_index = 0
        self._index_signal = np.array(0)
        self._works = self._new_period_arrays(n_arms)
        self._v_d_prev = None
        self.solver.reset()

    def _new_observer(self, n_arms: int) -> VelocityObserver:
        g = self.gains
        return VelocityObserver(n_arms, g.k1, g.k2, g.k3, n_task=self.dim, hold=g.observer_hold)

    def _new_period_arrays(self, n_arms: int) -> tuple[PeriodArrays, PeriodArrays]:
        """Two sets of outputs, used in turn: a period reads the observer's state from the
        set that the previous period wrote."""
        n_messages = max(1, int(self.network.schedule.message_pairs.shape[0]))
        return PeriodArrays.empty(n_arms, n_messages, self.dim), PeriodArrays.empty(
            n_arms, n_messages, self.dim
        )

    @property
    def work(self) -> PeriodArrays:
        """The last period's outputs (the QPs (12) included)."""
        return self._works[1 - self._flip]

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        """One period of the scheme: the network's messages, then the solver's period
        (:meth:`JointSolver.period`); arms that the certificate left unsure are decided
        exactly (daqp)."""
        pose = self.pose
        if pose is None:
            v_d = self.trajectory.velocity(t_s)
            d_0 = self.trajectory.displacement(t_s)
            disp = sensing.ee_pos - self.ee_pos0
        else:
            v_d, d_0 = pose.reference(t_s, dt_s)
            disp = pose.displacement(sensing.ee_pos, sensing.ee_rot)
        vhat = self.observer.vhat  # the observer replaces, never mutates, its vhat
        heard = self.network.exchange(t_s, vhat, disp, self.observer.rate)
        if heard.topology_index != self._topology_index:
            self._topology_index = heard.topology_index
            self._index_signal = np.array(heard.topology_index)
            self.observer.forget_history()
        n_arms = len(vhat)
        if sensing.q.shape != (n_arms, ARM_DOF):
            raise ConfigError("Sensing.q", sensing.q.shape, f"shape ({n_arms}, {ARM_DOF})")
        work = self._works[self._flip]
        rows = self._rows(sensing)
        inputs = PeriodInputs(
            _messages(heard),
            self._observer_state(dt_s, heard, v_d),
            v_d,
            d_0,
            disp,
            sensing.q,
            np.ascontiguousarray(sensing.jac, dtype=np.float64),
            self.qp_params,
            work,
            lever=None if pose is None else pose.lever,
            k_r=0.0 if pose is None else self._k_r,
            rows=rows,
        )
        x, result = self.solver.period(inputs, dt_s)
        if not result.delivered:
            raise ConfigError("Delivery.dst", heard.dst.tolist(), f"arm ids in 0..{n_arms - 1}")
        self.observer.step_commit(work.heard, work.weight, work.vhat, work.z, work.rate)
        self._v_d_prev = v_d
        self._flip = 1 - self._flip
        if result.n_unsure:  # arms the certificate left unsure: decide them exactly
            qps = ArmQPs.unchecked(inputs.jac, work.u, work.lo, work.hi, None, rows)
            check_unsure(qps, work.infeasible)
        self._signals = self._period_signals(vhat, work, heard.leaders)
        self._avoidance_signals(rows)
        return x

    def _avoidance_signals(self, rows: Inequalities | None) -> None:
        """The damper rows' telemetry, after the rest: each arm's rows in use and the
        smallest distance it sensed (m)."""
        if rows is not None and self.avoidance is not None:
            self._signals["avoidance_rows"] = rows.count.copy()
            self._signals["avoidance_dist"] = self.avoidance.min_dist_m.copy()

    def _period_signals(
        self, vhat: np.ndarray, work: PeriodArrays, leaders: np.ndarray
    ) -> dict[str, np.ndarray]:
        """The telemetry of a period that started from the estimates ``vhat`` and wrote
        ``work``; with the pose task, the rotational parts last."""
        signals = {
            "vhat": vhat[:, :3],
            "lam": self.solver.lam,
            "formation_error": work.e[:, :3],
            "equality_residual": work.residual,
            "kkt_primal": work.kkt_primal,
            "kkt_dual": work.kkt_dual,
            "kkt_complementarity": work.kkt_complementarity,
            "infeasible": work.infeasible,
            "leaders": leaders,
            "topology_index": self._index_signal,
        }
        if self.pose is not None:
            signals["omega_hat"] = vhat[:, 3:]
            signals["formation_error_rot"] = work.e[:, 3:]
        return signals

    def compiled_periods(self, dt_s: float, chunk_periods: int) -> CompiledPeriods | None:
        """The state through which a compiled loop (:mod:`iiwa_coop.run.compiled`) runs this
        controller's next periods of ``dt_s``, up to ``chunk_periods`` a call, itself, as
        :meth:`command` would, to the bit; :meth:`resume` takes it back (the damper rows of
        ``avoidance`` are the loop's to sense, :class:`~iiwa_coop.run.compiled.AvoidancePeriods`).
        None where it cannot: a solver other than the RNN (16) or ``pinv`` (``pinv`` without
        avoidance), avoidance whose rows are not sensed through MuJoCo's C API, a subclass
        or a method replaced on the instance, or before the first period (the observer's
        hold has no history yet)."""
        solver, avoidance = self.solver, self.avoidance
        rows_elsewhere = avoidance is not None and (
            avoidance.compiled is None or type(solver) is PinvSolver
        )
        if (
            type(self) is not CooperativeController
            or any(callable(getattr(CooperativeController, name, None)) for name in vars(self))
            or rows_elsewhere
            or type(solver) not in (RNNSolver, PinvSolver)
            or self.observer._heard_prev is None
            or self._v_d_prev is None
        ):
            return None
        _, _, _, _, ramp_on, shared, coeffs = self.observer.step_state(dt_s)
        pose = self.pose
        grasps = None
        if pose is not None:
            grasps = PosePeriods(pose.lever, self._k_r, pose.ee_pos0, pose.ee_rot0)
        if isinstance(solver, RNNSolver):
            rnn, pinv = solver.rnn, None
            x, lam, steps, basis, linear = rnn.x, rnn.lam, rnn.steps, rnn.basis, solver._linear
            slack = None if solver.resolution.paper and avoidance is None else rnn.slack
            flags, params, status = solver._least_squares, solver._params, solver._status
        else:
            assert isinstance(solver, PinvSolver)
            x, lam, steps, basis, linear = solver.x, solver.lam, solver.steps, None, solver.linear
            slack, pinv = None, solver.cutoff
            flags, params, status = solver.least_squares, solver.params, solver.status
        return CompiledPeriods(
            self.network.compiled(chunk_periods), ramp_on, shared, coeffs, self.ee_pos0,
            np.array(self._v_d_prev, dtype=np.float64), self.qp_params,
            np.array([self._topology_index], np.int64), x, lam, steps, basis, linear, slack,
            flags, params, status, self._works, self._flip, grasps, pinv,
        )  # fmt: skip

    def resume(self, periods: CompiledPeriods, flip: int, jac: np.ndarray) -> None:
        """Take back the state after the compiled loop ran periods from ``periods``
        (:meth:`compiled_periods`), the last of them leaving the work sets at ``flip``: the
        observer's estimates, the telemetry, and, where that period's certificate left arms
        unsure, their exact decision (daqp), as :meth:`command` ends a period; ConfigError
        where its solver failed, as there."""
        self._flip = flip
        done, before = self._works[1 - flip], self._works[flip]
        self.observer.step_commit(done.heard, done.weight, done.vhat, done.z, done.rate)
        self._v_d_prev = periods.v_d_prev.copy()
        solver = self.solver
        assert isinstance(solver, RNNSolver | PinvSolver)
        result = PeriodStatus(*periods.status[0].item())
        net, index = periods.network, int(periods.topology_index[0])
        if not result.delivered:
            n_arms, dst = len(done.vhat), net.dst[index, : net.n_messages[index]]
            raise ConfigError("Delivery.dst", dst.tolist(), f"arm ids in 0..{n_arms - 1}")
        if index != self._topology_index:
            self._topology_index, self._index_signal = index, np.array(index)
        self.network.take_counts(net)
        if isinstance(solver, RNNSolver):
            solver.rnn.finish(result.status, result.held_arms, done.lo, done.hi)
            solver._last_infeasible = done.infeasible
        rows = None if self.avoidance is None else self.avoidance.ineq
        if result.n_unsure:
            qps = ArmQPs.unchecked(jac, done.u, done.lo, done.hi, None, rows)
            check_unsure(qps, done.infeasible)
        leaders = net.heard_leaders if net.mailed else net.leaders[index]
        self._signals = self._period_signals(before.vhat, done, leaders.copy())
        self._avoidance_signals(rows)

    def _rows(self, sensing: Sensing) -> Inequalities | None:
        """The damper rows at the sensed state, the solver's multipliers moved to their
        slots."""
        if self.avoidance is None:
            return None
        if sensing.payload_pose is None:
            raise ConfigError("Sensing.payload_pose", None, "the payload's pose (avoidance)")
        rows = self.avoidance.rows(sensing.q, sensing.payload_pose)
        mu = self.solver.row_multipliers(rows.b.shape)
        if mu is not None:
            self.avoidance.carry(mu)
        return rows

    def _observer_state(self, dt_s: float, heard: Delivery, v_d: np.ndarray) -> ObserverState:
        vhat, z, heard_prev, weight_prev, ramp_on, shared, coeffs = self.observer.step_state(dt_s)
        restart = self._no_restart if heard.irregular is None else heard.irregular
        if restart.shape != (len(vhat),):
            restart = np.zeros(len(vhat), dtype=np.bool_)
        a_d = command_rate(v_d, self._v_d_prev, dt_s)
        return ObserverState(
            vhat, z, heard_prev, weight_prev, restart, ramp_on, shared, a_d, coeffs
        )

    def telemetry(self) -> dict[str, np.ndarray]:
        return self._signals


def command_rate(v_d: np.ndarray, v_d_prev: np.ndarray | None, dt_s: float) -> np.ndarray:
    """The command node's rate a_d = (v_d - v_d_prev) / dt_s (zero at the first period):
    what the leaders hear besides v_d under the shared-rate hold."""
    if v_d_prev is None:
        return np.zeros_like(v_d, dtype=np.float64)
    return np.asarray((v_d - v_d_prev) / dt_s, dtype=np.float64)


def _messages(heard: Delivery) -> Messages:
    return Messages(
        heard.src, heard.dst, heard.sent_vhat, heard.sent_disp, heard.sent_rate, heard.leaders
    )


# ---------------------------------------------------------------------------------------
# Compiled stages and entries
# ---------------------------------------------------------------------------------------


@borrowing(cache=True, inline="always")
def _task_stage(msgs, obs, target, target_disp, disp, q, qp_params, work, lever, k_r):
    """c_i (7), e_i (9) and own_weight from the messages addressed to arm i, then the QPs
    (12): u_i (10) and the bounds (12c). False if a message is addressed to no arm.
    ``target``, ``target_disp``: v_d and d_0, or with ``lever`` rows (``task: pose``) the
    twist xi_d and pose s_d, whose 6-D forms (:mod:`iiwa_coop.control.pose`) put c_i on the
    twist, e_i on the pose (:func:`iiwa_coop.control.pose.pose_errors_into`) and the
    rigid-body map of the feedback twist (10) into the QPs
    (:func:`iiwa_coop.control.pose.pose_qps_into`), each arm's rotation estimate turned into
    a matrix once for both."""
    dim = obs.vhat.shape[1]
    for k in range(msgs.src.size):
        for r in range(dim):
            work.heard_vhat[k, r] = msgs.sent_vhat[msgs.src[k], r]
            work.heard_disp[k, r] = msgs.sent_disp[msgs.src[k], r]
    n_msg = msgs.src.size
    shared = (obs.vhat, work.heard_vhat[:n_msg], target.reshape((1, dim)), disp)
    rest = (work.heard_disp[:n_msg], target_disp.reshape((1, dim)), msgs.dst, msgs.leaders,
            work.c, work.e, work.weight)  # fmt: skip
    turns = pose_turns(lever, disp)
    if not task_errors_into(shared, turns, rest):
        return False
    _heard_rates(msgs, obs.command_rate, work.heard_rate)
    qps_into(obs.vhat, work.e, turns, lever, k_r, q, qp_params[0], work.u, work.lo, work.hi)
    return True


def pose_turns(lever, disp):
    """Each arm's rotation estimate of ``disp`` (N, 6) as a matrix, (N, 3, 3), with the
    pose stage (``lever`` rows); None without it. In a kernel it, and :func:`qps_into`,
    are chosen by ``lever``'s type, so that each callee compiles once
    (:func:`iiwa_coop.jit.row_or_none`)."""
    return None if lever is None else _rotation_matrices(disp)


@overload(pose_turns)
def _pose_turns(lever, disp):
    if isinstance(lever, types.NoneType):
        return lambda lever, disp: None
    return lambda lever, disp: _rotation_matrices(disp)


@njit(cache=True)
def _rotation_matrices(disp):
    turns = np.empty((disp.shape[0], 3, 3))
    rotations_into(disp, turns)
    return turns


def qps_into(vhat, e, turns, lever, k_r, q, limits, u, lo, hi):
    """The QPs (12) into ``u``, ``lo``, ``hi``: :func:`iiwa_coop.control.qp.period_qps_into`,
    or with the pose stage (``lever`` rows) :func:`iiwa_coop.control.pose.pose_qps_into`."""
    if lever is None:
        period_qps_into(vhat, e, q, limits, u, lo, hi)
    else:
        pose_qps_into(vhat, e, turns, lever, k_r, q, limits, u, lo, hi)


@overload(qps_into)
def _qps_into(vhat, e, turns, lever, k_r, q, limits, u, lo, hi):
    if isinstance(lever, types.NoneType):
        return lambda vhat, e, turns, lever, k_r, q, limits, u, lo, hi: period_qps_into(
            vhat, e, q, limits, u, lo, hi
        )
    return lambda vhat, e, turns, lever, k_r, q, limits, u, lo, hi: pose_qps_into(
        vhat, e, turns, lever, k_r, q, limits, u, lo, hi
    )


@njit(cache=True, inline="always")
def _heard_rates(msgs, command_rate, out):
    """out[i] = sum_j a_ij rate_j + b_i a_d over the messages addressed to arm i, in
    message order (the shared-rate hold's ramp,
    :func:`iiwa_coop.control.observer.observer_step`)."""
    out[:] = 0.0
    for k in range(msgs.src.size):
        for r in range(out.shape[1]):
            out[msgs.dst[k], r] += msgs.sent_rate[msgs.src[k], r]
    for i in range(out.shape[0]):
        if msgs.leaders[i]:
            for r in range(out.shape[1]):
                out[i, r] += command_rate[r]


@borrowing(cache=True, inline="always")
def _finish_stage(obs, jac, qp_params, x, lam, linear, work, rows=None):
    """The observer's step (7) from c, then the residual (12a), the feasibility
    certificate and the KKT residuals of the solver's ``(x, lam)`` (objective's linear term
    ``linear``, inequality rows ``rows`` (:class:`iiwa_coop.control.rnn.Rows`) or None);
    returns the number of arms the certificate left unsure."""
    observer_step(
        obs.vhat,
        obs.z,
        obs.heard_prev,
        obs.weight_prev,
        work.c,
        work.weight,
        obs.restart,
        True,
        obs.ramp_on,
        obs.shared,
        work.heard_rate,
        obs.coeffs,
        work.heard,
        work.vhat,
        work.z,
        work.rate,
    )
    kkt_into(jac, work.u, work.lo, work.hi, x, lam, linear, work.kkt_primal, work.kkt_dual,
             work.kkt_complementarity, rows)  # fmt: skip
    tol = qp_params[0].feasibility_tol
    n_unsure = certify(jac, work.u, work.lo, work.hi, x, tol, work.residual, work.infeasible)
    return rows_verdict(jac, work.u, work.lo, work.hi, x, tol, rows, work.infeasible, n_unsure)


def rows_verdict(jac, u, lo, hi, x, tol, rows, unsure, n_unsure):
    """The number of unsure arms: with inequality ``rows``, :func:`certify_rows`' (it
    decides the arms with rows anew); without, ``n_unsure``. In a kernel it is chosen by
    ``rows``' type, so that :func:`_finish_stage` tests no argument for None and goes
    into :func:`rnn_period`'s code (``inline``)."""
    return n_unsure if rows is None else certify_rows(jac, u, lo, hi, x, tol, rows, unsure)


@overload(rows_verdict)
def _rows_verdict(jac, u, lo, hi, x, tol, rows, unsure, n_unsure):
    if isinstance(rows, types.NoneType):
        return lambda jac, u, lo, hi, x, tol, rows, unsure, n_unsure: n_unsure
    return lambda jac, u, lo, hi, x, tol, rows, unsure, n_unsure: certify_rows(
        jac, u, lo, hi, x, tol, rows, unsure
    )


@borrowing(cache=True)
def rnn_period(
    src, dst, sent_vhat, sent_disp, sent_rate, leaders,
    vhat, z, heard_prev, weight_prev, restart, ramp_on, shared, command_rate, coeffs,
    v_d, d_0, disp, q, jac, qp_params, lever, k_r,
    x, lam, steps, basis, linear, slack, least_squares, rnn_params, status_out,
    row_a, row_b, row_mu, row_n,
    c, e, u, lo, hi, heard_rate, heard, weight, vhat_out, z_out, rate_out, residual,
    infeasible, kkt_primal, kkt_dual, kkt_complementarity, heard_vhat, heard_disp, pinv,
):  # fmt: skip
    """The RNN's whole period in one call: :func:`_task_stage`, the RNN (16)
    (:func:`iiwa_coop.control.rnn.advance_all_warm`, or
    :func:`iiwa_coop.control.rnn.advance_resolved` with centring or arms in
    ``least_squares``, or inequality rows ``row_*`` (:class:`iiwa_coop.control.rnn.Rows`,
    None for none)) over ``rnn_params`` (:data:`RNN_PARAMS`), then :func:`_finish_stage`;
    the outcome into the :data:`PERIOD_STATUS` record ``status_out`` (whose
    ``step_cap_periods`` counts on from call to call). Past a failed stage
    the outputs are unset. ``pinv`` (1,): the cutoff of :func:`pinv_clipped_into`, the
    ``pinv`` foil in place of the RNN, as :class:`SplitPeriod` runs it (None: the RNN)."""
    msgs = Messages(src, dst, sent_vhat, sent_disp, sent_rate, leaders)
    obs = ObserverState(
        vhat, z, heard_prev, weight_prev, restart, ramp_on, shared, command_rate, coeffs
    )  # fmt: skip
    work = PeriodArrays(
        c, e, u, lo, hi, heard_rate, heard, weight, vhat_out, z_out, rate_out, residual,
        infeasible, kkt_primal, kkt_dual, kkt_complementarity, heard_vhat, heard_disp,
    )  # fmt: skip
    rows = rows_or_none(row_a, row_b, row_mu, row_n)
    out = status_out[0]
    out.delivered, out.status, out.held_arms, out.n_unsure = False, 0, 0, 0
    if not _task_stage(msgs, obs, v_d, d_0, disp, q, qp_params, work, lever, k_r):
        return
    out.delivered = True
    if pinv is not None:  # None: compiled without the foil (numba prunes it)
        pinv_clipped_into(jac, work.u, work.lo, work.hi, pinv[0], x)
        out.n_unsure = _finish_stage(obs, jac, qp_params, x, lam, linear, work, rows)
        return
    out.status = check_inputs(jac, work.u, work.lo, work.hi, x, lam)
    if out.status != 0:
        return
    r = rnn_params[0]
    n_least_squares = 0
    for i in range(least_squares.size):
        n_least_squares += least_squares[i]
    # slack None (the paper's resolution, never with rows): compiled without the resolved
    # form (pruned)
    if slack is not None and (r.centring or n_least_squares > 0):
        if r.centring:
            limits = qp_params[0]
            centring_into(q, limits.angle_min, limits.angle_max, r.centring_gain, linear)
        out.held_arms = advance_resolved(
            jac, work.u, work.lo, work.hi, x, lam, linear, slack, least_squares, r.sigma,
            r.tau_period, r.tau_cap, steps, rows,
        )  # fmt: skip
    else:  # the paper's objective: an arm without rows is (16) as without avoidance
        out.held_arms = advance_all_warm(
            jac, work.u, work.lo, work.hi, x, lam, r.tau_period, r.tau_cap, steps, basis, rows
        )
    if out.held_arms > 0:
        out.step_cap_periods += 1
    out.n_unsure = _finish_stage(obs, jac, qp_params, x, lam, linear, work, rows)
