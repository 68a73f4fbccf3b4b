"""Peer check: one arm's full-pose task through mink against this project's per-arm solve.

One iiwa 7 (``assets/iiwa7/iiwa7.xml`` alone) from tray6's start follows the flange pose
that tray6's command asks of a grasp 0.3 m from the payload's centre: the circle of radius
0.1 m while the payload tilts +-0.2 rad and turns 0.5 rad, 10 s, at 1 ms, kinematic
(``q += x dt``), with tray6's bounds (+-2 rad, +-0.7 rad/s, alpha = 10). Three solvers:

- this project's QP (12) with the 6 x 7 Jacobian, task velocity ``u = (v* + k e_p, w* + k_r
  e_r)`` (the feedforward twist and the pose error through the SO(3) log, k = k_r = 10),
  solved exactly (daqp, :func:`iiwa_coop.control.qp.solve_exact`) and by the RNN (16)
  (:class:`iiwa_coop.control.rnn.ProjectionRNN`, n = 6);
- mink (``pip install mink``, the ``bench`` extra): a ``FrameTask`` on the flange site with
  the period's target pose, ``ConfigurationLimit`` and ``VelocityLimit`` at the same
  bounds, ``solve_ik`` with daqp.

Printed per solver: the median time of one solve (the arm's Jacobian and pose included),
and the worst position and orientation error over t >= 1 s. mink's task with gain 1 is a
deadbeat step (it asks for the next period's pose in one step); the row with k = 1/dt is
this project's QP with the same deadbeat feedback, so that the accuracies compare like
with like. mink is a benchmark-only dependency.

Run: ``python benchmarks/bench_mink.py [--duration 10]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import mink
import mujoco
import numpy as np

from iiwa_coop import so3
from iiwa_coop.control.qp import ArmQPs, scalar_bounds_into, solve_exact
from iiwa_coop.control.rnn import ProjectionRNN
from iiwa_coop.trajectory import Circle, Oscillation, Product, Waypoints
from iiwa_coop.world.arm import ARM_XML_PATH, FLANGE_SITE

Q0 = np.array([0.0, 0.8, 0.0, 1.2, 0.0, -0.9, 0.0])  # tray6's start
ANGLE_RAD, SPEED_RAD_S, ALPHA, GAIN, DT_S = 2.0, 0.7, 10.0, 10.0, 1e-3
PATH = Circle(
    0.1,
    10.0,
    "xy",
    Product((Waypoints((10.0,), ((0.0, 0.0, 0.5),)), Oscillation((1.0, 0.0, 0.0), 0.2, 5.0))),
)


class Arm:
    """The arm alone, its joint range narrowed to the controller's bounds."""

    def __init__(self) -> None:
        self.model = mujoco.MjModel.from_xml_path(str(ARM_XML_PATH))
        self.model.jnt_range[:] = [-ANGLE_RAD, ANGLE_RAD]
        self.model.jnt_limited[:] = 1
        self.data = mujoco.MjData(self.model)
        self.site = self.model.site(FLANGE_SITE).id
        self.jacp, self.jacr = np.zeros((3, 7)), np.zeros((3, 7))

    def set(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.site_xpos[self.site].copy(), self.data.site_xmat[self.site].reshape(
            3, 3
        ).copy()

    def jacobian(self) -> np.ndarray:
        mujoco.mj_jacSite(self.model, self.data, self.jacp, self.jacr, self.site)
        return np.vstack([self.jacp, self.jacr])


def desired(t_s: float, r0: np.ndarray, f0: np.ndarray, lever: np.ndarray) -> tuple:
    """The flange's desired position, rotation and twist at t_s (the rigid-body map)."""
    rot = PATH.rotation(t_s)
    w = PATH.angular_velocity(t_s)
    arm = rot @ lever
    pos = r0 - lever + PATH.displacement(t_s) + arm
    return pos, rot @ f0, np.concatenate([PATH.velocity(t_s) + np.cross(w, arm), w])


def run(solver: str, duration_s: float, gain: float = GAIN) -> dict[str, float]:
    arm = Arm()
    arm.set(Q0)
    r0, f0 = arm.pose()
    lever = np.array([0.3, 0.0, 0.0])  # the payload's centre 0.3 m from the grasp, along x
    q = Q0.copy()
    rnn = ProjectionRNN(1, 5e-5, n_task=6)
    config = mink.Configuration(arm.model, q.copy())
    task = mink.FrameTask(FLANGE_SITE, "site", position_cost=1.0, orientation_cost=1.0)
    velocities = {arm.model.joint(k).name: SPEED_RAD_S for k in range(7)}
    limits = [mink.ConfigurationLimit(arm.model), mink.VelocityLimit(arm.model, velocities)]
    times, pos_err, rot_err = [], [], []
    for step in range(round(duration_s / DT_S)):
        t_s = step * DT_S
        clock = time.perf_counter()
        if solver == "mink":
            pos_d, rot_d, _ = desired(t_s + DT_S, r0, f0, lever)
            task.set_target(
                mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rot_d), pos_d)
            )
            x = mink.solve_ik(config, [task], DT_S, "daqp", damping=1e-12, limits=limits)
        else:
            arm.set(q)
            pos, rot = arm.pose()
            pos_d, rot_d, twist = desired(t_s, r0, f0, lever)
            u = twist + gain * np.concatenate([pos_d - pos, so3.log(rot_d @ rot.T)])
            jac = arm.jacobian()
            lo, hi = np.empty((1, 7)), np.empty((1, 7))
            scalar_bounds_into(
                q[None], -ANGLE_RAD, ANGLE_RAD, -SPEED_RAD_S, SPEED_RAD_S, ALPHA, lo, hi
            )
            if solver == "daqp":
                x, _ = solve_exact(jac, u, lo[0], hi[0])
                x = np.zeros(7) if x is None else x
            else:
                x = rnn.advance(ArmQPs.unchecked(jac[None], u[None], lo, hi), DT_S)[0].copy()
        times.append(time.perf_counter() - clock)
        if solver == "mink":
            config.integrate_inplace(x, DT_S)
            q = config.q.copy()
        else:
            q = q + x * DT_S
        arm.set(q)
        if t_s + DT_S >= 1.0:
            pos, rot = arm.pose()
            pos_d, rot_d, _ = desired(t_s + DT_S, r0, f0, lever)
            pos_err.append(np.linalg.norm(pos - pos_d))
            rot_err.append(np.linalg.norm(so3.log(rot @ rot_d.T)))
    return {
        "solve_us": 1e6 * statistics.median(times),
        "position_m": max(pos_err),
        "orientation_rad": max(rot_err),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    print(f"{'solver':<28} {'solve (us)':>10} {'position (m)':>13} {'orientation (rad)':>18}")
    rows = (
        ("rnn", "this project, RNN (16)", GAIN),
        ("daqp", "this project, daqp", GAIN),
        ("daqp", "this project, daqp, k = 1/dt", 1.0 / DT_S),
        ("mink", "mink FrameTask, daqp", GAIN),
    )
    for solver, label, gain in rows:
        r = run(solver, args.duration, gain)
        print(f"{label:<28} {r['solve_us']:>10.1f} {r['position_m']:>13.2e} "
              f"{r['orientation_rad']:>18.2e}")  # fmt: skip


if __name__ == "__main__":
    main()
