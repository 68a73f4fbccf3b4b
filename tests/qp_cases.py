"""Random feasible QPs (12) with daqp's exact optimum: the cases on which the tests hold
the recurrent network (16) to the exact solver, for the position task, the full pose and
the centring objective alike (``from tests.qp_cases import feasible_qps``).

The translational Jacobians come from the DH chain of NOTES.md's Table 1, written here
apart from the project's own chain, so that they are an independent truth."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.qp import ArmQPs, kkt_residuals, solve_exact

ANGLE_MAX_RAD = 1.5  # the joint range of the cases, +-rad
ALPHA = 7.0  # the bounds' (12c) gain
# NOTES.md, Table 1 (standard DH, a = 0 for every link)
DH_D_M = np.array([0.34, 0.0, 0.4, 0.0, 0.4, 0.0, 0.126])
DH_ALPHA_RAD = np.array([np.pi / 2] * 6 + [0.0])


def dh_flange(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) flange positions and (N, 3, 7) geometric translational Jacobians."""
    n_arms = len(q)
    rot = np.tile(np.eye(3), (n_arms, 1, 1))
    pos = np.zeros((n_arms, 3))
    cols = []
    for i in range(7):
        cols.append((rot[:, :, 2].copy(), pos.copy()))
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa = np.cos(DH_ALPHA_RAD[i]), np.sin(DH_ALPHA_RAD[i])
        local = np.zeros((n_arms, 3, 3))
        local[:, 0] = np.stack([ct, -st * ca, st * sa], axis=1)
        local[:, 1] = np.stack([st, ct * ca, -ct * sa], axis=1)
        local[:, 2, 1], local[:, 2, 2] = sa, ca
        pos = pos + rot[:, :, 2] * DH_D_M[i]
        rot = rot @ local
    jac = np.stack([np.cross(z, pos - o) for z, o in cols], axis=2)
    return pos, jac


def translational_jacobian(q: np.ndarray) -> np.ndarray:
    """(3, 7) the DH chain's translational Jacobian at the (1, 7) joints ``q``."""
    return dh_flange(q)[1][0]


@dataclass(frozen=True)
class QPCases:
    """Stacked QPs (12) and daqp's optimum ``(x_star, lam_star)`` of each, ``lam`` in the
    RNN's sign convention."""

    qps: ArmQPs
    x_star: np.ndarray
    lam_star: np.ndarray

    @property
    def active(self) -> np.ndarray:
        """(N, 7) the bounds that hold with equality at the optimum."""
        lo, hi = self.qps.lo, self.qps.hi
        return (np.abs(self.x_star - lo) < 1e-9) | (np.abs(self.x_star - hi) < 1e-9)

    def kkt_max(self, x: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """(N,) the largest of the primal, dual and complementarity residuals at
        ``(x, lam)``, with the objective's linear term where the cases have one."""
        q = self.qps
        out = np.empty(len(x))
        for i in range(len(x)):
            r = kkt_residuals(q.jac[i], q.task_vel[i], q.lo[i], q.hi[i], x[i], lam[i],
                              q.arm_linear(i))  # fmt: skip
            out[i] = max(r["primal"], r["dual"], r["complementarity"])
        return out


def feasible_qps(
    n: int,
    seed: int,
    jacobian: Callable[[np.ndarray], np.ndarray] = translational_jacobian,
    speed_spread: tuple[float, float] = (0.4, 1.5),
    linear: Callable[[np.ndarray], np.ndarray] | None = None,
) -> QPCases:
    """``n`` feasible QPs (12), drawn with ``seed``: joints uniform in +-ANGLE_MAX_RAD, the
    task's Jacobian ``jacobian(q)`` (its rows set the task's dimension), a task velocity of
    random direction and 0.02 to 0.3 in size, and speed limits of ``speed_spread`` times the
    minimum-norm solution's largest joint speed (at most 2 rad/s), so that some bind;
    ``linear(q)``, if given, is the objective's linear term (7,). Draws that daqp finds
    infeasible are skipped."""
    rng = np.random.default_rng(seed)
    rows = []
    while len(rows) < n:
        q = rng.uniform(-ANGLE_MAX_RAD, ANGLE_MAX_RAD, (1, 7))
        jac = jacobian(q)
        direction = rng.standard_normal(len(jac))
        u = direction / np.linalg.norm(direction) * rng.uniform(0.02, 0.3)
        scale = np.abs(np.linalg.pinv(jac) @ u).max()
        vel_max = np.minimum(scale * rng.uniform(*speed_spread, 7), 2.0)
        vel_min = -np.minimum(scale * rng.uniform(*speed_spread, 7), 2.0)
        lo, hi = velocity_bounds(q, -ANGLE_MAX_RAD, ANGLE_MAX_RAD, vel_min, vel_max, ALPHA)
        c = None if linear is None else linear(q)
        x_star, lam_star = solve_exact(jac, u, lo[0], hi[0], c)
        if x_star is not None:
            rows.append((jac, u, lo[0], hi[0], c, x_star, lam_star))
    jac, u, lo, hi, c, x_star, lam_star = zip(*rows, strict=True)
    qps = ArmQPs(np.array(jac), np.array(u), np.array(lo), np.array(hi),
                 None if linear is None else np.array(c))  # fmt: skip
    return QPCases(qps, np.array(x_star), np.array(lam_star))
