"""The distributed velocity observer, eq. (7) of the paper, for all arms at once.

Per arm i, with c_i = sum_j a_ij (vhat_i - vhat_j) + b_i (vhat_i - v_d) (sums from j = 0,
docs/paper.md, erratum 4):

    z_i'    = k2 c_i + k3 sgn(c_i),        z_i(0) = 0
    vhat_i' = -(k1 + 1) vhat_i - z_i,      vhat_i(0) = 0

(7) writes z_i as the integral inside it; sgn acts per component. The caller computes c
with ``iiwa_coop.control.disagreement.local_disagreement`` from what the network delivered, so arm
i's row depends only on its own state and its neighbours' messages.
"""

from __future__ import annotations

import numpy as np

from iiwa_coop.errors import ConfigError
from iiwa_coop.jit import njit

HOLDS = ("shared_rate", "first_order", "zero_order")

OBSERVER_COEFFS = np.dtype(
    [
        ("decay", np.float64),  # e^{-a h}
        ("p1", np.float64),  # (1 - e^{-a h}) / a
        ("p2", np.float64),  # (h - p1) / a
        ("p3_k2", np.float64),  # p3 k2, p3 = (h^2 / 2 - p2) / a
        ("p2_k3", np.float64),  # p2 k3
        ("z_ramp", np.float64),  # k2 h^2 / 2
        ("dt", np.float64),  # h, s
        ("k2", np.float64),
        ("k3", np.float64),
    ]
)
"""One period's coefficients of the exact step of (7) (:class:`VelocityObserver`), a record."""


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
    weight of its own value in c_i (``iiwa_coop.comms.topology.own_weight``). Then
    c_i(h) = q_i - beta_i sigma_i with beta_i = w_i p2 k3, solved by
    sigma_i = clip(q_i / beta_i, -1, 1): once the sign term can zero the disagreement
    within a period it applies just that much. Without ``own_weight`` sigma = sgn(c(0))
    is held (explicit), and z chatters by about k3 h every period. On the paper's circle
    case (10 arms, k = 5, 20, 20, h = 1 ms) the explicit scheme leaves
    ``max |vhat_i - v_d|`` about 5.8e-3 m/s and the implicit one 4.3e-4 m/s, which is the
    sampling lag alone (tests/test_observer.py). Both converge to (7) as h -> 0.

    Hold of what arm i hears (``hold``). The lag above comes from holding the messages
    (``vhat_j``, and ``v_d`` for leaders) constant over the period: a zero-order hold,
    ``hold="zero_order"``. Write c_i = w_i vhat_i - m_i, with m_i = sum_j a_ij vhat_j
    + b_i v_d the heard part; the other holds take m_i(s) = m_i + s m1_i over the period,
    integrate the linear part exactly with this ramp (the extra term p3 k2 m1,
    p3 = (h^2/2 - p2) / a) and let the implicit sign predict c_i(h) with the ramp too.
    They differ in where the ramp m1_i comes from:

    - ``hold="first_order"``: a finite difference of what arm i heard,
      m1_i = (m_i - m_i^prev) / h, the standard first-order hold of sampled-data control.
      Where the heard set changes (a switch, a lost or late message, a lost leader:
      ``own_weight`` changes, or :meth:`forget_history` is called) the ramp restarts at
      zero for one period. It is unstable on many graphs: once the implicit sign can zero
      the disagreement within a period (sliding), it sets vhat_i(h) = m_i(h) / w_i, so a
      deviation x of the estimates obeys x+ = M (2 x - x-), M = W^-1 A over the non-command
      part (W = diag(w)). Per eigenvalue mu of M that is z^2 - 2 mu z + mu = 0, with a root
      outside the unit circle whenever mu < -1/3 (star: -0.96, paths and even rings: near
      -1): the finite difference doubles each switch of the sign term, the saturation
      ``|sigma| <= 1`` bounds the growth, and round-off becomes a bounded chaotic error
      (3e-3 m/s on an 8-arm star under a constant command).
    - ``hold="shared_rate"`` (the default): every arm keeps an estimate ``rate`` of the
      command's rate of change v_d' and sends it with vhat_j; m1_i = sum_j a_ij rate_j
      + b_i a_d (``heard_rate``; a_d, the command node's finite difference of v_d, for
      leaders), and the new estimate is rate_i = m1_i / w_i. The rates are a zero-order
      consensus of their own, fed by nothing the sign term does, so the ramp cannot
      amplify a switch: the deviation map is x+ = M x (+ a rate error that itself decays
      as M^n), stable as the zero-order hold's (``|mu| < 1`` whenever every component has a
      leader). Under a constant command rate_i = 0 exactly and the hold is the zero-order
      one; on the circle case the observer error falls to 2.5e-6 m/s (first-order
      2.1e-4, zero-order 4.3e-4, tests/test_observer.py).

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
        hold: str = "shared_rate",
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
        self.rate = np.zeros((n_arms, n_task))  #: estimate of v_d', m/s^2 (shared_rate)
        self.hold = hold
        self._heard_prev: np.ndarray | None = None  # m_i of the previous period
        self._weight_prev: np.ndarray | None = None
        self._dt_s = -1.0
        self._coeffs = np.zeros(1, dtype=OBSERVER_COEFFS)
        self._zero_weight: np.ndarray | None = None
        self._restart_none: np.ndarray | None = None

    def _step_coeffs(self, dt_s: float) -> np.ndarray:
        """The (1,) :data:`OBSERVER_COEFFS` record that :func:`observer_step` reads."""
        if dt_s != self._dt_s:
            a = self.k1 + 1.0
            p1 = float(-np.expm1(-a * dt_s)) / a
            p2 = (dt_s - p1) / a
            p3 = (dt_s * dt_s / 2 - p2) / a
            values = {
                "decay": float(np.exp(-a * dt_s)),
                "p1": p1,
                "p2": p2,
                "p3_k2": p3 * self.k2,
                "p2_k3": p2 * self.k3,
                "z_ramp": self.k2 * dt_s**2 / 2,
                "dt": dt_s,
                "k2": self.k2,
                "k3": self.k3,
            }
            coeffs = np.zeros(1, dtype=OBSERVER_COEFFS)
            for name, value in values.items():
                coeffs[name] = value
            self._coeffs, self._dt_s = coeffs, dt_s
        return self._coeffs

    def forget_history(self) -> None:
        """Restart the first-order hold: the next period extrapolates nothing (a switch)."""
        self._heard_prev = None

    def advance(
        self,
        c: np.ndarray,
        dt_s: float,
        own_weight: np.ndarray | None = None,
        restart: np.ndarray | None = None,
        heard_rate: np.ndarray | None = None,
    ) -> np.ndarray:
        """Integrate (7) over one period ``dt_s`` from the disagreement ``c`` (N, n_task).

        ``own_weight`` (N,): sum_j a_ij + b_i for the messages and leaders that made c
        (``iiwa_coop.comms.topology.own_weight(dst, leaders)``); it selects the implicit sign
        and the holds that extrapolate (all need it). ``restart`` (N,) bool, optional: arms
        whose first-order hold restarts this period (what they heard changed age: a loss, a
        delay). ``heard_rate`` (N, n_task), required by the shared-rate hold with
        ``own_weight``: sum_j a_ij rate_j + b_i a_d over the same messages (the neighbours'
        :attr:`rate`, the command's rate a_d for leaders). Returns the new vhat (a fresh
        array; earlier returns are never modified); :attr:`rate` is the arm's new estimate.
        """
        c = np.asarray(c, dtype=np.float64)
        if c.shape != self.vhat.shape:
            raise ValueError(f"c has shape {c.shape}, expected {self.vhat.shape}")
        if not dt_s > 0.0:
            raise ValueError(f"dt_s = {dt_s} must be > 0")
        implicit = own_weight is not None
        if implicit:
            w = np.asarray(own_weight, dtype=np.float64).reshape(-1)
            if w.shape != (len(c),):
                raise ValueError(f"own_weight has shape {w.shape}, expected ({len(c)},)")
        else:
            w = self._no_weight(len(c))
        vhat, z, prev, w_prev, ramp_on, shared, coeffs = self.step_state(dt_s, implicit)
        if shared:
            if heard_rate is None:
                raise ValueError("the shared_rate hold needs heard_rate")
            rates = np.asarray(heard_rate, dtype=np.float64)
            if rates.shape != c.shape:
                raise ValueError(f"heard_rate has shape {rates.shape}, expected {c.shape}")
        else:
            rates = c  # never read
        heard, new_vhat, new_z = np.empty_like(c), np.empty_like(c), np.empty_like(c)
        new_rate = np.empty_like(c)
        restart = self._no_restart(len(c)) if restart is None else np.asarray(restart, np.bool_)
        observer_step(
            vhat, z, prev, w_prev, c, w, restart, implicit, ramp_on, shared, rates, coeffs,
            heard, new_vhat, new_z, new_rate,
        )  # fmt: skip
        self.step_commit(heard if implicit else None, w, new_vhat, new_z, new_rate)
        return new_vhat

    def step_state(self, dt_s: float, implicit: bool = True) -> tuple:
        """What :func:`observer_step` reads besides c, the weight, ``restart`` and the heard
        rates: ``(vhat, z, heard_prev, weight_prev, ramp_on, shared, coeffs)``, for a caller
        that runs the step in its own compiled kernel (the controller); :meth:`step_commit`
        takes the results. ``shared``: the ramp is the heard rates (shared-rate hold)."""
        vhat = np.asarray(self.vhat, dtype=np.float64)
        z = np.asarray(self.z, dtype=np.float64)
        prev = self._heard_prev if implicit else None
        w_prev = self._weight_prev
        ramp_on = prev is not None and self.hold == "first_order"
        shared = implicit and self.hold == "shared_rate"
        if prev is None or w_prev is None:  # never read (ramp_on is False)
            prev, w_prev = vhat, self._no_weight(len(vhat))
        return vhat, z, prev, w_prev, ramp_on, shared, self._step_coeffs(dt_s)

    def step_commit(
        self,
        heard: np.ndarray | None,
        weight: np.ndarray,
        vhat: np.ndarray,
        z: np.ndarray,
        rate: np.ndarray,
    ) -> None:
        """Take the results of a step run from :meth:`step_state`; ``heard`` None for the
        explicit step (which keeps no history)."""
        if heard is not None:
            self._heard_prev, self._weight_prev = heard, weight
        self.vhat, self.z, self.rate = vhat, z, rate

    def _no_weight(self, n_arms: int) -> np.ndarray:
        if self._zero_weight is None or self._zero_weight.size != n_arms:
            self._zero_weight = np.zeros(n_arms)
        return self._zero_weight

    def _no_restart(self, n_arms: int) -> np.ndarray:
        if self._restart_none is None or self._restart_none.size != n_arms:
            self._restart_none = np.zeros(n_arms, dtype=np.bool_)
        return self._restart_none


@njit(cache=True)
def _sign(v: float) -> float:
    """np.sign: -1, 0 or 1 (NaN stays NaN)."""
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0 if v == 0.0 else v


@njit(cache=True, inline="always")
def observer_step(
    vhat, z, heard_prev, w_prev, c, w, restart, implicit, ramp_on, shared, heard_rate, coeffs,
    heard, vhat_out, z_out, rate_out,
):  # fmt: skip
    """One exact step of (7) per element (see :class:`VelocityObserver`).

    ``coeffs`` is a (1,) :data:`OBSERVER_COEFFS` record. The ramp m1 is ``heard_rate``
    where ``shared``, the finite difference of the heard part where ``ramp_on`` (and the
    arm's heard set is unchanged), else 0. Writes ``heard`` (m_i, the heard part of c),
    ``vhat_out``, ``z_out`` and ``rate_out`` (m1_i / w_i, the arm's estimate of v_d');
    the operations and their order are those of the array expressions in the class
    docstring, element by element."""
    k = coeffs[0]
    decay, p1, p2, p3k2, p2k3, z_ramp = k.decay, k.p1, k.p2, k.p3_k2, k.p2_k3, k.z_ramp
    dt, k2, k3 = k.dt, k.k2, k.k3
    n_arms, dim = c.shape
    for i in range(n_arms):
        w_i = w[i]
        extrapolate = ramp_on and w_i == w_prev[i] and not restart[i]
        beta = w_i * p2k3
        for d in range(dim):
            heard[i, d] = w_i * vhat[i, d] - c[i, d]
            if shared:
                ramp = heard_rate[i, d]
            elif extrapolate:
                ramp = (heard[i, d] - heard_prev[i, d]) / dt
            else:
                ramp = 0.0
            rate = k2 * c[i, d]
            free = decay * vhat[i, d] - p1 * z[i, d] - p2 * rate + p3k2 * ramp
            if implicit:
                q = c[i, d] + w_i * (free - vhat[i, d]) - dt * ramp
                sigma = q / max(beta, 1e-300) if abs(q) < beta else _sign(q)
            else:
                sigma = _sign(c[i, d])
            vhat_out[i, d] = free - p2k3 * sigma
            z_out[i, d] = z[i, d] + dt * (rate + k3 * sigma) - z_ramp * ramp
            rate_out[i, d] = ramp / w_i if w_i > 0.0 else 0.0
