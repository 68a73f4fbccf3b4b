"""The paper's scheme for one arm, through the public interface (:mod:`iiwa_coop.arms.interface`).

:class:`PaperArmController` is arm i's share of
:class:`iiwa_coop.control.controller.CooperativeController`
(the compiled reference, all arms at once), written from what arm i is handed: it sends
``(vhat_i, d_i, rate_i)`` and, from its inbox and (if a leader) the command,

1. forms the estimate disagreement ``c_i`` and the formation error ``e_i`` (9) over the
   messages delivered (:func:`iiwa_coop.control.disagreement.local_disagreement_pair`);
2. sets the task velocity ``u_i = vhat_i - k e_i`` (10) and the bounds (12c);
3. runs the recurrent network (16) over the period on its QP (12)
   (:class:`iiwa_coop.control.rnn.ProjectionRNN`, one arm);
4. advances its observer (7) (:class:`iiwa_coop.control.observer.VelocityObserver`, one arm).

Each step is the compiled period's row i, operation for operation, so a team of these
reproduces the reference's run to the bit (tests/test_arm_interface.py).
"""

from __future__ import annotations

import numpy as np

from iiwa_coop.arms.interface import ArmView, Inbox
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.disagreement import local_disagreement_pair
from iiwa_coop.control.observer import VelocityObserver
from iiwa_coop.control.qp import (
    FEASIBILITY_TOL,
    ArmQPs,
    centring_term,
    kkt_into,
    qp_checks,
    scalar_bounds_into,
)
from iiwa_coop.control.rnn import ProjectionRNN, Resolution

VHAT, DISP, RATE = slice(0, 3), slice(3, 6), slice(6, 9)
"""Where a message carries the sender's ``vhat_j``, ``d_j`` and ``rate_j``."""


class PaperArmController:
    """One arm of the paper's scheme: observer (7), feedback (9)-(10), QP (12) by RNN (16).

    Parameters (``controller.params``; the defaults are the paper's and the scenario
    schema's): ``k`` (10), ``alpha`` (12c), ``eps`` and ``rnn_step`` (16), ``k1``, ``k2``,
    ``k3`` and ``hold`` (7), ``redundancy``, ``centring_gain``, ``infeasible`` and
    ``least_squares_leak`` (docs/redundancy.md)."""

    message_size = 9

    def __init__(
        self,
        k: float = 10.0,
        alpha: float = 7.0,
        eps: float = 5.0e-5,
        k1: float = 5.0,
        k2: float = 20.0,
        k3: float = 20.0,
        hold: str = "shared_rate",
        rnn_step: float | None = None,
        redundancy: str = "min_norm",
        centring_gain: float = 2.0,
        infeasible: str = "paper",
        least_squares_leak: float = 1.0e-3,
    ) -> None:
        self.k, self.alpha, self.eps, self.rnn_step = float(k), float(alpha), eps, rnn_step
        self.gains = (k1, k2, k3, hold)
        self.resolution = Resolution(redundancy, centring_gain, infeasible, least_squares_leak)
        velocity_bounds(np.zeros((1, 7)), -1.0, 1.0, -1.0, 1.0, self.alpha)  # alpha checked
        self.observer = VelocityObserver(1, k1, k2, k3, hold=hold)
        self.rnn = ProjectionRNN(1, eps, step_s=rnn_step, resolution=self.resolution)
        self.flange_pos0_m = np.zeros(3)
        self.topology_index = 0
        self.age_prev: np.ndarray | None = None
        self.least_squares = np.zeros(1, dtype=np.bool_)
        self.no_restart = np.zeros(1, dtype=np.bool_)
        self.signals: dict[str, np.ndarray] = {}
        self.step_capped = False  # the network reached MAX_STEPS_PER_ARM this period

    def reset(self, view: ArmView) -> None:
        k1, k2, k3, hold = self.gains
        self.observer = VelocityObserver(1, k1, k2, k3, hold=hold)
        self.rnn.reset()
        self.flange_pos0_m = view.flange_pos_m.copy()
        self.topology_index = 0
        self.age_prev = None
        self.least_squares[:] = False
        self.signals = {}
        self.step_capped = False

    def send(self, view: ArmView) -> np.ndarray:
        """``(vhat_i, d_i, rate_i)``: the estimate, the displacement and the rate estimate."""
        disp = view.flange_pos_m - self.flange_pos0_m
        return np.concatenate([self.observer.vhat[0], disp, self.observer.rate[0]])

    def act(self, view: ArmView, inbox: Inbox) -> np.ndarray:
        if view.topology_index != self.topology_index:  # a switch: restart the hold
            self.topology_index = view.topology_index
            self.observer.forget_history()
        heard = inbox.heard
        vhat = self.observer.vhat
        disp = (view.flange_pos_m - self.flange_pos0_m).reshape(1, 3)
        cmd = view.command
        zeros = np.zeros(3)
        v_d, d_0 = (zeros, zeros) if cmd is None else (cmd.velocity_m_s, cmd.displacement_m)
        leaders = np.array([cmd is not None])
        dst = np.zeros(len(heard), dtype=np.int64)
        c, e, weight = local_disagreement_pair(
            vhat, _column(heard, VHAT), v_d, disp, _column(heard, DISP), d_0, dst, leaders
        )
        heard_rate = np.zeros((1, 3))  # sum_j a_ij rate_j + b_i a_d, in message order
        for row in heard:
            heard_rate[0] += row[RATE]
        if cmd is not None:
            heard_rate[0] += cmd.rate_m_s2
        x = self._solve(view, vhat - self.k * e, e)
        restart = self._restart(inbox)
        self.observer.advance(c, view.dt_s, weight, restart=restart, heard_rate=heard_rate)
        return x

    def _solve(self, view: ArmView, u: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The QP (12) of task velocity ``u`` (10) through the RNN (16) over the period,
        then its residual (12a), feasibility and KKT residuals (the telemetry)."""
        lim = view.limits
        q = view.q_rad.reshape(1, 7).copy()  # writable copies: daqp takes no read-only arrays
        limits = (lim.angle_min_rad, lim.angle_max_rad, lim.speed_min_rad_s, lim.speed_max_rad_s)
        lo, hi = np.empty_like(q), np.empty_like(q)
        scalar_bounds_into(q, *limits, self.alpha, lo, hi)  # (12c), limits checked by config
        linear = None
        if self.resolution.redundancy == "centring":
            gain = self.resolution.centring_gain
            linear = centring_term(q, lim.angle_min_rad, lim.angle_max_rad, gain)
        jac = view.jacobian.reshape(1, 3, 7).copy()
        qps = ArmQPs.unchecked(jac, u, lo, hi, linear)
        vhat = self.observer.vhat
        x = self.rnn.advance(qps, view.dt_s, self.least_squares)
        self.step_capped = self.rnn.held_arms > 0
        residual, infeasible = qp_checks(qps, x, FEASIBILITY_TOL)
        if self.resolution.infeasible == "least_squares":
            self.least_squares[:] = infeasible  # the next period's form
        kkt = np.zeros((3, 1))
        lin = np.zeros_like(x) if linear is None else linear
        kkt_into(qps.jac, u, lo, hi, x, self.rnn.lam, lin, kkt[0], kkt[1], kkt[2])
        self.signals = {
            "vhat": vhat[0],
            "lam": self.rnn.lam[0].copy(),
            "formation_error": e[0],
            "equality_residual": residual[0],
            "kkt_primal": kkt[0, 0],
            "kkt_dual": kkt[1, 0],
            "kkt_complementarity": kkt[2, 0],
            "infeasible": infeasible[0],
        }
        return x[0].copy()

    def _restart(self, inbox: Inbox) -> np.ndarray:
        """(1,) bool: a slot heard this and last period changed age (a loss or a delay
        began or ended): the first-order hold restarts (the network's ``irregular``; the
        other holds never read it)."""
        if self.observer.hold != "first_order":
            return self.no_restart
        age = np.where(inbox.delivered, inbox.age_steps, -1)
        prev = age if self.age_prev is None else self.age_prev
        self.age_prev = age
        return np.array([bool(np.any((prev >= 0) & (age >= 0) & (age != prev)))])

    def telemetry(self) -> dict[str, np.ndarray]:
        """The period's signals, named as the compiled controller names them."""
        return self.signals


def _column(heard: np.ndarray, part: slice) -> np.ndarray:
    return np.ascontiguousarray(heard[:, part])
