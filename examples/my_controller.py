"""A controller written from scratch against iiwa-coop's per-arm interface (docs/controllers.md):
linear consensus on the velocity estimates, formation feedback, damped least squares.

Per arm i, every control period of length dt:

- it sends its velocity estimate ``vhat_i`` and its flange displacement ``d_i``;
- from the neighbours' messages (and the command, if it is a leader) it moves its estimate
  toward theirs, ``vhat_i += dt * gain * (sum_j (vhat_j - vhat_i) + b_i (v_d - vhat_i))``
  (the paper's observer (7) without its sign term), and forms the formation error
  ``e_i = sum_j (d_i - d_j) + b_i (d_i - d_0)``;
- it asks for ``u_i = vhat_i - k e_i`` with damped least squares,
  ``x = J^T (J J^T + damping^2 I)^-1 u_i``, clipped to the joint-speed bounds that keep the
  joints inside their range (the paper's (12c)).

Run it from the repository's root (a plug-in under the working directory is allowed), with
``--set controller.method=examples.my_controller:ConsensusArm`` after ``iiwa-coop run
scenarios/circle10.yaml``, or beside the paper's scheme and a baseline:

    iiwa-coop compare scenarios/circle10.yaml --methods rnn,pinv,examples.my_controller:ConsensusArm
"""

from __future__ import annotations

import numpy as np

from iiwa_coop.arm_interface import ArmView, Inbox


class ConsensusArm:
    message_size = 6  # vhat_i (3), d_i (3)

    def __init__(
        self, gain: float = 50.0, k: float = 10.0, damping: float = 0.01, alpha: float = 7.0
    ) -> None:
        if min(gain, k, damping, alpha) < 0:
            raise ValueError("gain, k, damping and alpha must be >= 0")
        self.gain, self.k, self.damping, self.alpha = gain, k, damping, alpha
        self.vhat = np.zeros(3)
        self.start = np.zeros(3)

    def reset(self, view: ArmView) -> None:
        self.vhat = np.zeros(3)
        self.start = view.flange_pos_m.copy()

    def send(self, view: ArmView) -> np.ndarray:
        return np.concatenate([self.vhat, view.flange_pos_m - self.start])

    def act(self, view: ArmView, inbox: Inbox) -> np.ndarray:
        heard = inbox.heard  # (E, 6): what the neighbours sent this period
        d = view.flange_pos_m - self.start
        pull = (heard[:, :3] - self.vhat).sum(axis=0)
        e = (d - heard[:, 3:]).sum(axis=0)
        if view.command is not None:  # a leader hears the command node
            pull += view.command.velocity_m_s - self.vhat
            e += d - view.command.displacement_m
        u = self.vhat - self.k * e
        self.vhat = self.vhat + view.dt_s * self.gain * pull
        jac = view.jacobian
        x = jac.T @ np.linalg.solve(jac @ jac.T + self.damping**2 * np.eye(3), u)
        lim = view.limits
        lo = np.maximum(self.alpha * (lim.angle_min_rad - view.q_rad), lim.speed_min_rad_s)
        hi = np.minimum(self.alpha * (lim.angle_max_rad - view.q_rad), lim.speed_max_rad_s)
        return np.clip(x, lo, hi)

    def telemetry(self) -> dict[str, np.ndarray]:
        return {"vhat": self.vhat}
