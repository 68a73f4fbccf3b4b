"""The distributed velocity observer, eq. (7) of the paper, for all arms at once.

Per arm i, with c_i = sum_j a_ij (vhat_i - vhat_j) + b_i (vhat_i - v_d) (sums from j = 0,
NOTES.md 4):

    z_i'    = k2 c_i + k3 sgn(c_i),        z_i(0) = 0
    vhat_i' = -(k1 + 1) vhat_i - z_i,      vhat_i(0) = 0

(7) writes z_i as the integral inside it; sgn acts per component. The caller computes c
with ``iiwa_coop.topology.local_disagreement`` from what the network delivered, so arm
i's row depends only on its own state and its neighbours' messages.
"""

from __future__ import annotations

import numpy as np

from iiwa_coop.errors import ConfigError

HOLDS = ("first_order", "zero_order")


class VelocityObserver:
    """Observer (7), stacked over arms: ``vhat`` and ``z`` are (N, n_task).

    Integration over one control period h. An arm samples c once per period (that is
    when its neighbours' messages arrive), so what it hears is held over the period. With
    z' = g held, g = k2 c + k3 sigma, and a = k1 + 1, (7) has the exact solution

        vhat(h) = e^{-a h} vhat0 - p1 z0 - p2 g,   z(h) = z0 + h g,
        p1 = (1 - e^{-a h}) / a,  p2 = (h - p1) / a,

    which ``advance`` uses: no integration error in the linear part, stable for any h,
    a few multiply-adds per element.

    The sign term, given ``own_weight``, is discretised implicitly (the chattering-free
    discretisation of sliding-mode terms, Acary and Brogliato 2010): sigma is in
    Sgn(c(h)), the set-valued sign of the disagreement predicted at the end of the
    period. Arm i predicts it from what it knows locally: its neighbours' values and v_d
    held, c_i(h) = c_i(0) + w_i (vhat_i(h) - vhat_i(0)), with w_i = sum_j a_ij + b_i the
    weight of its own value in c_i (``iiwa_coop.topology.own_weight``). Then
    c_i(h) = q_i - beta_i sigma_i with beta_i = w_i p2 k3, solved by
    sigma_i = clip(q_i / beta_i, -1, 1): once the sign term can zero the disagreement
    within a period it applies just that much. Without ``own_weight`` sigma = sgn(c(0))
    is held (explicit), and z chatters by about k3 h every period. On the paper's circle
    case (10 arms, k = 5, 20, 20, h = 1 ms) the explicit scheme leaves
    max |vhat_i - v_d| about 5.8e-3 m/s and the implicit one 4.3e-4 m/s, which is the
    sampling lag alone (tests/test_observer.py). Both converge to (7) as h -> 0.

    Hold of what arm i hears (``hold``). The lag above comes from holding the messages
    (``vhat_j``, and ``v_d`` for leaders) constant over the period: a zero-order hold,
    ``hold="zero_order"``. With ``hold="first_order"`` (the default) arm i extrapolates
    what it hears linearly from its last two samples, the standard first-order hold of
    sampled-data control. Write c_i = w_i vhat_i - m_i, with m_i = sum_j a_ij vhat_j
    + b_i v_d the heard part; arm i knows m_i = w_i vhat_i - c_i, keeps the previous one,
    and over the period takes m_i(s) = m_i + s m1_i, m1_i = (m_i - m_i^prev) / h. The
    linear part is then integrated exactly with this ramp (the extra term p3 k2 m1,
    p3 = (h^2/2 - p2) / a), and the implicit sign predicts c_i(h) with the ramp too. The
    lag drops from O(h |v_d'|) to O(h^2 |v_d''|): on the circle case the observer error
    falls from 4.3e-4 to about 1e-5 m/s. Where the heard set changes (a switch, a lost or
    late message, a lost leader: ``own_weight`` changes, or :meth:`forget_history` is
    called) the ramp restarts at zero for one period, so stale data is never extrapolated.

    Gains: the paper asks k1, k2, k3 > 0; k1 >= 0 and k3 >= 0 are accepted too (k3 = 0 is
    the linear observer, exact only for a constant v_d).
    """

    def __init__(
        self,
        n_arms: int,
        k1: float,
        k2: float,
        k3: float,
        n_task: int = 3,
        hold: str = "first_order",
    ) -> None:
        if hold not in HOLDS:
            raise ConfigError("observer.hold", hold, f"expected one of {', '.join(HOLDS)}")
        for key, value in (("k1", k1), ("k3", k3)):
            if not (np.isfinite(value) and value >= 0.0):
                raise ConfigError(f"observer.{key}", value, "a finite number >= 0")
        if not (np.isfinite(k2) and k2 > 0.0):
            raise ConfigError("observer.k2", k2, "a finite number > 0")
        if n_arms < 1 or n_task < 1:
            raise ConfigError("observer.n_arms", (n_arms, n_task), "n_arms >= 1 and n_task >= 1")
        self.k1 = float(k1)
        self.k2 = float(k2)
        self.k3 = float(k3)
        self.vhat = np.zeros((n_arms, n_task))
        self.z = np.zeros((n_arms, n_task))
        self.hold = hold
        self._heard_prev: np.ndarray | None = None  # m_i of the previous period
        self._weight_prev: np.ndarray | None = None
        self._dt_s = -1.0
        self._coeffs = (1.0, 0.0, 0.0)

    def _step_coeffs(self, dt_s: float) -> tuple[float, float, float, float]:
        if dt_s != self._dt_s:
            a = self.k1 + 1.0
            p1 = float(-np.expm1(-a * dt_s)) / a
            p2 = (dt_s - p1) / a
            self._coeffs = (float(np.exp(-a * dt_s)), p1, p2, (dt_s * dt_s / 2 - p2) / a)
            self._dt_s = dt_s
        return self._coeffs

    def forget_history(self) -> None:
        """Restart the first-order hold: the next period extrapolates nothing (a switch)."""
        self._heard_prev = None

    def _heard_rate(self, c: np.ndarray, w: np.ndarray, dt_s: float) -> np.ndarray:
        """m1_i: the rate of change of what arm i hears, from its last two samples."""
        heard = w * self.vhat - c
        prev, prev_w = self._heard_prev, self._weight_prev
        self._heard_prev, self._weight_prev = heard, w
        if self.hold == "zero_order" or prev is None:
            return np.zeros_like(c)
        return np.where(w == prev_w, (heard - prev) / dt_s, 0.0)

    def advance(
        self, c: np.ndarray, dt_s: float, own_weight: np.ndarray | None = None
    ) -> np.ndarray:
        """Integrate (7) over one period ``dt_s`` from the disagreement ``c`` (N, n_task).

        ``own_weight`` (N,): sum_j a_ij + b_i for the messages and leaders that made c
        (``iiwa_coop.topology.own_weight(dst, leaders)``); it selects the implicit sign
        and the first-order hold (both need it). Returns the new vhat (a fresh array;
        earlier returns are never modified).
        """
        c = np.asarray(c, dtype=float)
        if c.shape != self.vhat.shape:
            raise ValueError(f"c has shape {c.shape}, expected {self.vhat.shape}")
        if not dt_s > 0.0:
            raise ValueError(f"dt_s = {dt_s} must be > 0")
        decay, p1, p2, p3 = self._step_coeffs(dt_s)
        linear_rate = self.k2 * c
        if own_weight is None:
            free_vhat = decay * self.vhat - p1 * self.z - p2 * linear_rate
            sigma = np.sign(c)
            ramp = np.zeros_like(c)
        else:
            w = np.asarray(own_weight, dtype=float).reshape(-1, 1)
            ramp = self._heard_rate(c, w, dt_s)
            free_vhat = decay * self.vhat - p1 * self.z - p2 * linear_rate + p3 * self.k2 * ramp
            q = c + w * (free_vhat - self.vhat) - dt_s * ramp
            beta = w * (p2 * self.k3)
            sigma = np.where(np.abs(q) < beta, q / np.maximum(beta, 1e-300), np.sign(q))
        self.vhat = free_vhat - (p2 * self.k3) * sigma
        self.z = self.z + dt_s * (linear_rate + self.k3 * sigma) - (self.k2 * dt_s**2 / 2) * ramp
        return self.vhat
