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
the messages delivered to arm i.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from iiwa_coop.network import Network
from iiwa_coop.observer import VelocityObserver
from iiwa_coop.rnn import (
    ArmQPs,
    ProjectionRNN,
    equality_residual,
    infeasible_arms,
    solve_exact,
    velocity_bounds,
)
from iiwa_coop.topology import local_disagreement, own_weight
from iiwa_coop.trajectory import Trajectory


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
        self._signals: dict[str, np.ndarray] = {}

    def reset(self, sensing: Sensing) -> None:
        n_arms = len(sensing.q)
        self.ee_pos0 = sensing.ee_pos.copy()
        self.observer = self._new_observer(n_arms)
        self._topology_index = 0
        self.solver.reset()

    def _new_observer(self, n_arms: int) -> VelocityObserver:
        g = self.gains
        return VelocityObserver(n_arms, g.k1, g.k2, g.k3, hold=g.observer_hold)

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        v_d = self.trajectory.velocity(t_s)
        d_0 = self.trajectory.displacement(t_s)
        vhat = self.observer.vhat.copy()
        disp = sensing.ee_pos - self.ee_pos0
        heard = self.network.exchange(t_s, vhat, disp)
        if heard.topology_index != self._topology_index:
            self._topology_index = heard.topology_index
            self.observer.forget_history()
        c = local_disagreement(vhat, heard.vhat, heard.dst, heard.leaders, v_d)
        e = local_disagreement(disp, heard.disp, heard.dst, heard.leaders, d_0)
        u = vhat - self.k_feedback * e  # (10); (8) when k = 0
        b = self.bounds
        lo, hi = velocity_bounds(
            sensing.q, b.angle_min, b.angle_max, b.speed_min, b.speed_max, self.gains.alpha
        )
        qps = ArmQPs(sensing.jac, u, lo, hi)
        x = self.solver.solve(qps, dt_s)
        self.observer.advance(c, dt_s, own_weight(heard.dst, heard.leaders))
        residual = equality_residual(qps, x)
        self._signals = {
            "vhat": vhat,
            "lam": self.solver.lam,
            "formation_error": e,
            "equality_residual": residual,
            "infeasible": infeasible_arms(qps, x),
            "leaders": heard.leaders,
            "topology_index": np.array(heard.topology_index),
        }
        return x

    def telemetry(self) -> dict[str, np.ndarray]:
        return self._signals
