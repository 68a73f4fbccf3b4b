"""Controllers: the paper's distributed scheme and its baselines, behind one interface.

Every control period, each arm i (NOTES.md, "The scheme"):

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

The arrays are stacked over arms for speed, but row i uses only arm i's own sensing and
the messages delivered to arm i (tests/test_controller.py changes a non-neighbour's state
and checks that arm i's command does not move). Each period runs in compiled kernels
composed from the modules' own (:func:`_rnn_period` with the RNN: one call from Python),
and gives the step-by-step composition of the modules' public functions to the bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numba import njit

from iiwa_coop.arm import ARM_DOF
from iiwa_coop.errors import ConfigError
from iiwa_coop.network import Network
from iiwa_coop.observer import VelocityObserver, observer_step
from iiwa_coop.rnn import (
    ArmQPs,
    ProjectionRNN,
    advance_all,
    certify,
    check_inputs,
    check_unsure,
    scalar_bounds_into,
    solve_exact,
    velocity_bounds,
)
from iiwa_coop.topology import disagreement_pair_into
from iiwa_coop.trajectory import Trajectory

FEASIBILITY_TOL = 1e-6
"""Residual tolerance of the feasibility certificate (:func:`iiwa_coop.rnn.infeasible_arms`)."""


@dataclass(frozen=True)
class Sensing:
    """What the arms measure at the start of a control period (world frame)."""

    q: np.ndarray  # (N, 7) joint angles, rad
    ee_pos: np.ndarray  # (N, 3) flange positions, m
    jac: np.ndarray  # (N, 3, 7) flange translational Jacobians, m/rad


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
    observer_hold: str = "first_order"


@dataclass(frozen=True)
class JointBounds:
    """The controller's joint-angle and joint-speed bounds (12c), rad and rad/s."""

    angle_min: float
    angle_max: float
    speed_min: float
    speed_max: float


class Controller(Protocol):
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
        self._zeros = np.zeros((n_arms, 7))

    def reset(self, sensing: Sensing) -> None:
        del sensing

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        return self._zeros

    def telemetry(self) -> dict[str, np.ndarray]:
        return {}


class JointSolver(Protocol):
    """Maps the per-arm QPs (12) of one period to joint velocities."""

    lam: np.ndarray  # (N, 3) equality multipliers (zeros where the solver has none)

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray: ...

    def reset(self) -> None: ...


class RNNSolver:
    """The recurrent network (16), integrated over the control period."""

    def __init__(self, n_arms: int, eps: float, step_s: float | None) -> None:
        self.rnn = ProjectionRNN(n_arms, eps, step_s=step_s)

    @property
    def lam(self) -> np.ndarray:
        return self.rnn.lam

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray:
        return self.rnn.advance(qps, dt_s)

    def reset(self) -> None:
        self.rnn.reset()


_RNN_SOLVE = RNNSolver.solve  # the fused period stands for exactly this solve


class ExactQPSolver:
    """The QP (12) solved to optimality each period; infeasible arms get the nearest
    point of the box to the minimum-norm solution (the RNN's limit is not defined there)."""

    def __init__(self, n_arms: int) -> None:
        self.lam = np.zeros((n_arms, 3))
        self._x = np.zeros((n_arms, 7))

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray:
        for i in range(len(qps.jac)):
            x, lam = solve_exact(qps.jac[i], qps.task_vel[i], qps.lo[i], qps.hi[i])
            if x is None:
                x = np.clip(np.linalg.pinv(qps.jac[i]) @ qps.task_vel[i], qps.lo[i], qps.hi[i])
                lam = np.zeros(3)
            self._x[i], self.lam[i] = x, lam
        return self._x

    def reset(self) -> None:
        self.lam[:] = 0.0
        self._x[:] = 0.0


class PinvSolver:
    """Resolved rate: ``x = J^+ u``, then clipped to [lo, hi] (Sec. III-B's foil)."""

    def __init__(self, n_arms: int) -> None:
        self.lam = np.zeros((n_arms, 3))

    def solve(self, qps: ArmQPs, dt_s: float) -> np.ndarray:
        x = np.einsum("nij,nj->ni", np.linalg.pinv(qps.jac), qps.task_vel)
        return np.clip(x, qps.lo, qps.hi)

    def reset(self) -> None:
        pass


class CooperativeController:
    """The paper's scheme: observer (7), formation feedback (9)-(10), QP (12) solver."""

    def __init__(
        self,
        gains: Gains,
        bounds: JointBounds,
        network: Network,
        trajectory: Trajectory,
        solver: JointSolver,
        feedback: bool = True,
    ) -> None:
        n_arms = network.schedule.topologies[0].n_arms
        self.gains, self.bounds, self.network = gains, bounds, network
        self.trajectory, self.solver = trajectory, solver
        self.k_feedback = gains.k if feedback else 0.0
        self.observer = self._new_observer(n_arms)
        self.ee_pos0 = np.zeros((n_arms, 3))
        self._topology_index = 0
        self._index_signal = np.array(0)
        self._signals: dict[str, np.ndarray] = {}
        self._params_key: tuple[float, float] | None = None
        self._params_array = np.zeros(0)
        self._no_restart = np.zeros(n_arms, dtype=np.bool_)
        limits = (bounds.angle_min, bounds.angle_max, bounds.speed_min, bounds.speed_max)
        velocity_bounds(np.zeros((1, ARM_DOF)), *limits, gains.alpha)  # ConfigError if bad
        self._limits = np.array((*limits, gains.alpha), dtype=np.float64)

    def reset(self, sensing: Sensing) -> None:
        n_arms = len(sensing.q)
        self.ee_pos0 = sensing.ee_pos.copy()
        self.observer = self._new_observer(n_arms)
        self._topology_index = 0
        self._index_signal = np.array(0)
        self.solver.reset()

    def _new_observer(self, n_arms: int) -> VelocityObserver:
        g = self.gains
        return VelocityObserver(n_arms, g.k1, g.k2, g.k3, hold=g.observer_hold)

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        """One period of the scheme, in compiled kernels: :func:`_task_and_bounds` (c_i,
        e_i, u_i, (12c)), the solver, :func:`_observe_and_certify` (observer (7), residual
        (12a), feasibility certificate); with the RNN all three in one (:func:`_rnn_period`)."""
        v_d = self.trajectory.velocity(t_s)
        d_0 = self.trajectory.displacement(t_s)
        vhat = self.observer.vhat  # the observer replaces, never mutates, its vhat
        disp = sensing.ee_pos - self.ee_pos0
        heard = self.network.exchange(t_s, vhat, disp)
        if heard.topology_index != self._topology_index:
            self._topology_index = heard.topology_index
            self._index_signal = np.array(heard.topology_index)
            self.observer.forget_history()
        n_arms = len(vhat)
        if sensing.q.shape != (n_arms, ARM_DOF):
            raise ConfigError("Sensing.q", sensing.q.shape, f"shape ({n_arms}, {ARM_DOF})")
        if len(self._no_restart) != n_arms:
            self._no_restart = np.zeros(n_arms, dtype=np.bool_)
        restart = self._no_restart if heard.irregular is None else heard.irregular
        # fresh, contiguous, writable: one compiled specialisation for every network
        dst, leaders = heard.dst.copy(), heard.leaders.copy()
        received = (heard.vhat, heard.disp, dst, leaders)
        jac = np.ascontiguousarray(sensing.jac, dtype=np.float64)
        # the RNN's own solve runs inside one kernel; any other solve (a subclass's, or a
        # wrapper that records or times it) is called as it is
        fused = isinstance(self.solver, RNNSolver) and type(self.solver).solve is _RNN_SOLVE
        step = self._rnn_step if fused else self._solver_step
        x, e, weight, observed, residual, infeasible, qps = step(
            dt_s, vhat, disp, v_d, d_0, received, sensing.q, jac, restart
        )
        self.observer.step_commit(observed[0], weight, observed[1], observed[2])
        if qps is not None:  # arms the certificate left unsure: decide them exactly
            check_unsure(qps, infeasible)
        self._signals = {
            "vhat": vhat,
            "lam": self.solver.lam,
            "formation_error": e,
            "equality_residual": residual,
            "infeasible": infeasible,
            "leaders": heard.leaders,
            "topology_index": self._index_signal,
        }
        return x

    def _rnn_step(self, dt_s, vhat, disp, v_d, d_0, received, q, jac, restart) -> tuple:
        """The RNN's period in one kernel; returns what :meth:`command` takes (the QPs only
        where the certificate left arms unsure, rebuilt: the same operations as inside)."""
        rnn = self.solver.rnn
        tau_total = rnn.check_call(jac.shape, dt_s)
        *state, ramp_on, coeffs = self.observer.step_state(dt_s)
        params = self._params(dt_s, tau_total, rnn.tau_cap, coeffs)
        delivered, status, held, n_unsure, e, weight, *observed, residual, infeasible = _rnn_period(
            *state,
            *received,
            disp,
            v_d,
            d_0,
            q,
            jac,
            restart,
            ramp_on,
            params,
            rnn.x,
            rnn.lam,
            rnn.steps,
        )
        if not delivered:
            raise _undelivered(received[2], len(vhat))
        if status or n_unsure:
            qps = self._qps(jac, vhat, e, q)
            rnn.finish(status, held, qps.lo, qps.hi)
            return rnn.x, e, weight, observed, residual, infeasible, qps
        rnn.held_arms = held
        return rnn.x, e, weight, observed, residual, infeasible, None

    def _solver_step(self, dt_s, vhat, disp, v_d, d_0, received, q, jac, restart) -> tuple:
        """Any other solver: the two kernels around ``solver.solve``."""
        n_arms = len(vhat)
        c, u, e = np.empty_like(vhat), np.empty_like(vhat), np.empty_like(vhat)
        lo, hi, weight = np.empty((n_arms, ARM_DOF)), np.empty((n_arms, ARM_DOF)), np.empty(n_arms)
        refs = (v_d.reshape(1, -1), d_0.reshape(1, -1))
        heard_vhat, heard_disp, dst, leaders = received
        if not _task_and_bounds(
            vhat,
            heard_vhat,
            refs[0],
            disp,
            heard_disp,
            refs[1],
            dst,
            leaders,
            self.k_feedback,
            q,
            self._limits,
            c,
            e,
            weight,
            u,
            lo,
            hi,
        ):
            raise _undelivered(dst, n_arms)
        qps = ArmQPs.unchecked(jac, u, lo, hi)
        x = self.solver.solve(qps, dt_s)
        *state, ramp_on, coeffs = self.observer.step_state(dt_s)
        observed = (np.empty_like(vhat), np.empty_like(vhat), np.empty_like(vhat))
        residual, infeasible = np.empty(n_arms), np.empty(n_arms, dtype=np.bool_)
        n_unsure = _observe_and_certify(
            *state,
            c,
            weight,
            restart,
            ramp_on,
            coeffs,
            *observed,
            jac,
            u,
            lo,
            hi,
            x,
            residual,
            infeasible,
        )
        return x, e, weight, observed, residual, infeasible, qps if n_unsure else None

    def _qps(self, jac: np.ndarray, vhat: np.ndarray, e: np.ndarray, q: np.ndarray) -> ArmQPs:
        """The period's QPs (12) from e and q, as :func:`_task_and_bounds` forms them."""
        lo, hi = velocity_bounds(q, *self._limits[:4], self._limits[4])
        return ArmQPs.unchecked(jac, vhat - self.k_feedback * e, lo, hi)

    def _params(
        self, dt_s: float, tau_total: float, tau_cap: float, coeffs: np.ndarray
    ) -> np.ndarray:
        """What :func:`_rnn_period` reads as ``params`` (see there)."""
        if self._params_key != (dt_s, tau_cap):
            head = (*self._limits, self.k_feedback, FEASIBILITY_TOL, tau_total, tau_cap)
            self._params_array = np.concatenate([head, coeffs])
            self._params_key = (dt_s, tau_cap)
        return self._params_array

    def telemetry(self) -> dict[str, np.ndarray]:
        return self._signals


def _undelivered(dst: np.ndarray, n_arms: int) -> ConfigError:
    return ConfigError("Delivery.dst", dst.tolist(), f"arm ids in 0..{n_arms - 1}")


@njit(cache=True)
def _task_and_bounds(
    vhat, heard_vhat, v_d, disp, heard_disp, d_0, dst, leaders, k, q, limits, c, e, w, u, lo, hi
) -> bool:
    """c_i (7), e_i (9) and own_weight from what arm i heard, u_i = vhat_i - k e_i (10), and
    the bounds (12c) from ``limits`` = (angle min, max, speed min, max, alpha). Row i uses
    arm i's own values and the messages addressed to it only. False if a message is
    addressed to no arm."""
    if not disagreement_pair_into(
        vhat, heard_vhat, v_d, disp, heard_disp, d_0, dst, leaders, c, e, w
    ):
        return False
    for i in range(u.shape[0]):
        for r in range(u.shape[1]):
            u[i, r] = vhat[i, r] - k * e[i, r]
    scalar_bounds_into(q, limits[0], limits[1], limits[2], limits[3], limits[4], lo, hi)
    return True


@njit(cache=True)
def _observe_and_certify(
    vhat,
    z,
    heard_prev,
    w_prev,
    c,
    w,
    restart,
    ramp_on,
    coeffs,
    heard,
    vhat_out,
    z_out,
    jac,
    u,
    lo,
    hi,
    x,
    residual,
    unsure,
) -> int:
    """The observer's step (7) from c, and the residual (12a) and feasibility certificate
    of the solver's x; returns the number of arms left unsure (:func:`certify`)."""
    observer_step(
        vhat, z, heard_prev, w_prev, c, w, restart, True, ramp_on, coeffs, heard, vhat_out, z_out
    )
    return certify(jac, u, lo, hi, x, FEASIBILITY_TOL, residual, unsure)


@njit(cache=True)
def _rnn_period(
    vhat,
    z,
    heard_prev,
    w_prev,
    heard_vhat,
    heard_disp,
    dst,
    leaders,
    disp,
    v_d,
    d_0,
    q,
    jac,
    restart,
    ramp_on,
    params,
    x,
    lam,
    steps,
):
    """:func:`_task_and_bounds`, the RNN (16) (:func:`iiwa_coop.rnn.advance_all`) and
    :func:`_observe_and_certify` in one call (each call from Python costs microseconds,
    and more for every array passed).

    ``params`` = (angle min, max, speed min, max, alpha, k, certificate tolerance, period /
    eps, step cap / eps, then the observer's coefficients, ``k`` of
    :func:`iiwa_coop.observer.observer_step`). Returns ``(delivered, status, held_arms,
    n_unsure, e, own_weight, heard, vhat, z, residual, unsure)``; past a failed stage (not
    delivered, status != 0) the arrays are unset."""
    n_arms, dim = vhat.shape
    n_joints = q.shape[1]
    c, u, e = np.empty_like(vhat), np.empty_like(vhat), np.empty_like(vhat)
    lo, hi = np.empty((n_arms, n_joints)), np.empty((n_arms, n_joints))
    w = np.empty(n_arms)
    heard, vhat_out, z_out = np.empty_like(vhat), np.empty_like(vhat), np.empty_like(vhat)
    residual, unsure = np.empty(n_arms), np.empty(n_arms, dtype=np.bool_)
    delivered = _task_and_bounds(
        vhat,
        heard_vhat,
        v_d.reshape((1, dim)),
        disp,
        heard_disp,
        d_0.reshape((1, dim)),
        dst,
        leaders,
        params[5],
        q,
        params[:5],
        c,
        e,
        w,
        u,
        lo,
        hi,
    )
    status, held, n_unsure = 0, 0, 0
    if delivered:
        status = check_inputs(jac, u, lo, hi, x, lam)
    if delivered and status == 0:
        held = advance_all(jac, u, lo, hi, x, lam, params[7], params[8], steps)
        n_unsure = _observe_and_certify(
            vhat,
            z,
            heard_prev,
            w_prev,
            c,
            w,
            restart,
            ramp_on,
            params[9:],
            heard,
            vhat_out,
            z_out,
            jac,
            u,
            lo,
            hi,
            x,
            residual,
            unsure,
        )
    return delivered, status, held, n_unsure, e, w, heard, vhat_out, z_out, residual, unsure
