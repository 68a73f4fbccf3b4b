"""The simulation loop: sense, control, actuate, step, record.

Two modes (``mode``):

- ``physics``: MuJoCo steps the welded scene; the joint-velocity command goes to velocity
  actuators, and the arms are measured from MuJoCo every control period.
- ``kinematic``: as in the paper, the joint angles are integrated from the command,
  ``q <- q + x dt``, and MuJoCo only evaluates forward kinematics and Jacobians.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from iiwa_coop.config import Scenario, initial_joints_rad, topology_edges
from iiwa_coop.controller import (
    Controller,
    CooperativeController,
    ExactQPSolver,
    Gains,
    HoldController,
    JointBounds,
    PinvSolver,
    RNNSolver,
    Sensing,
)
from iiwa_coop.errors import SimulationError
from iiwa_coop.network import Network
from iiwa_coop.scene import Scene, SceneConfig, build_scene
from iiwa_coop.topology import Schedule, Topology
from iiwa_coop.trajectory import Trajectory, make_trajectory

# Beyond this joint speed the state is taken to have exploded.
MAX_JOINT_SPEED_RAD_S = 50.0


@dataclass
class Rollout:
    """What one run recorded. ``series`` maps names to arrays over recorded periods."""

    scenario: Scenario
    series: dict[str, np.ndarray]
    status: str = "completed"  # completed | diverged | interrupted
    message: str = ""
    wall_time_s: float = 0.0
    mujoco_warnings: int = 0
    control_steps: int = 0
    warnings: list[str] = field(default_factory=list)


def scene_config(s: Scenario) -> SceneConfig:
    return SceneConfig(
        arm_count=s.arms.count,
        initial_joints_rad=initial_joints_rad(s),
        payload_mass_kg=s.payload.mass,
        grasp=s.payload.grasp,
        timestep_s=s.timestep,
        seed=s.seed,
        placement_jitter_m=s.arms.placement_jitter,
        actuator_kv=s.arms.actuator_kv,
    )


def build_schedule(s: Scenario) -> Schedule:
    entries = [(0.0, s.topology)] + [(sw.at, sw) for sw in s.topology.switches]
    graphs = tuple(
        Topology.from_config(s.arms.count, topology_edges(s, entry), entry.leaders)
        for _, entry in entries
    )
    return Schedule(tuple(t for t, _ in entries), graphs)


def build_trajectory(s: Scenario) -> Trajectory:
    params = s.trajectory.model_dump()
    kind = params.pop("type")
    names = {"radius": "radius_m", "amplitude": "amplitude_m", "period": "period_s"}
    names["speed"] = "speed_m_s"
    return make_trajectory(kind, **{names.get(k, k): v for k, v in params.items()})


def build_controller(s: Scenario, schedule: Schedule, trajectory: Trajectory) -> Controller:
    method, n_arms = s.controller.method, s.arms.count
    if method == "hold":
        return HoldController(n_arms)
    c, o = s.controller, s.observer
    gains = Gains(c.k, c.alpha, c.eps, c.rnn_step, o.k1, o.k2, o.k3, o.hold)
    bounds = JointBounds(*s.arms.joint_limits, *s.arms.velocity_limits)
    solvers = {"qp": ExactQPSolver, "pinv": PinvSolver}
    solver = solvers[method](n_arms) if method in solvers else RNNSolver(n_arms, c.eps, c.rnn_step)
    network = Network(schedule, centralized=method == "centralized")
    feedback = method != "no_feedback"
    return CooperativeController(gains, bounds, network, trajectory, solver, feedback)


class _Recorder:
    """Preallocated arrays, one row per recorded control period."""

    def __init__(self, n_rows: int, every: int) -> None:
        self.n_rows, self.every, self.rows = n_rows, every, 0
        self.arrays: dict[str, np.ndarray] = {}

    def record(self, step: int, values: dict[str, np.ndarray | float]) -> None:
        if step % self.every:
            return
        if not self.arrays:
            self.arrays = {
                k: np.zeros((self.n_rows, *np.shape(v)), np.asarray(v).dtype)
                for k, v in values.items()
            }
        for k, v in values.items():
            self.arrays[k][self.rows] = v
        self.rows += 1

    def series(self) -> dict[str, np.ndarray]:
        return {k: v[: self.rows].copy() for k, v in self.arrays.items()}


def _warning_count(data: mujoco.MjData) -> int:
    return sum(int(data.warning[i].number) for i in range(int(mujoco.mjtWarning.mjNWARNING)))


def _warning_names(data: mujoco.MjData) -> str:
    return ", ".join(
        f"{mujoco.mjtWarning(i).name} x{data.warning[i].number}"
        for i in range(int(mujoco.mjtWarning.mjNWARNING))
        if data.warning[i].number
    )


def _sense(scene: Scene, data: mujoco.MjData, jac: np.ndarray) -> Sensing:
    scene.flange_jacobians(data, out=jac)
    q = data.qpos[scene.qpos_adr]
    return Sensing(q, scene.flange_positions(data), jac)


def simulate(
    s: Scenario,
    scene: Scene | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> Rollout:
    """Run scenario ``s``. Never raises for a divergence or an interruption: the Rollout
    then holds what was recorded up to that point, with its status and message."""
    scene = scene or build_scene(scene_config(s))
    trajectory = build_trajectory(s)
    controller = build_controller(s, build_schedule(s), trajectory)
    model, data = scene.model, scene.make_data()
    physics = s.mode == "physics"
    n_control = round(s.duration / s.control_dt)
    rec = _Recorder(n_control // s.output.record_every + 1, s.output.record_every)
    rollout = Rollout(s, {})
    jac = np.zeros((scene.n_arms, 3, 7))
    q_kin = initial_joints_rad(s)
    scene.set_arm_joints(data, q_kin)
    controller.reset(_sense(scene, data, jac))
    wall0 = time.perf_counter()
    step = 0
    try:
        for step in range(n_control):
            t_s = step * s.control_dt
            if physics:
                mujoco.mj_step1(model, data)
            sensing = _sense(scene, data, jac)
            cmd = controller.command(t_s, sensing, s.control_dt)
            rec.record(step, _row(t_s, sensing, cmd, trajectory, controller, scene, data, physics))
            _check_state(cmd, sensing, scene, data, t_s, physics)
            if physics:
                data.ctrl[scene.actuator_ids] = cmd
                mujoco.mj_step2(model, data)
                for _ in range(s.steps_per_control - 1):
                    mujoco.mj_step(model, data)
            else:
                q_kin = q_kin + cmd * s.control_dt
                scene.set_arm_joints(data, q_kin)
            if progress is not None and step % 200 == 0:
                progress(t_s, time.perf_counter() - wall0)
        rollout.control_steps = n_control
    except SimulationError as err:
        rollout.status, rollout.message, rollout.control_steps = "diverged", str(err), step
    except KeyboardInterrupt as err:
        rollout.status, rollout.control_steps = "interrupted", step
        rollout.message = f"interrupted by {type(err).__name__} at t = {step * s.control_dt:.3f} s"
    rollout.wall_time_s = time.perf_counter() - wall0
    rollout.mujoco_warnings = _warning_count(data)
    rollout.series = rec.series()
    return rollout


def _row(t_s, sensing, cmd, trajectory, controller, scene, data, physics) -> dict:
    row = {
        "t": t_s,
        "q": sensing.q,
        "joint_vel_cmd": cmd,
        "ee_pos": sensing.ee_pos,
        "r_d": trajectory.displacement(t_s),
        "v_d": trajectory.velocity(t_s),
        **controller.telemetry(),
    }
    if physics:
        row["qvel"] = data.qvel[scene.dof_adr]
        row["payload_pos"] = data.xpos[scene.payload_body_id]
        row["payload_quat"] = data.xquat[scene.payload_body_id]
        row["weld_violation"] = scene.weld_violation_m(data)
        row["weld_force"] = scene.weld_force_n(data)
    return row


def _check_state(cmd, sensing, scene, data, t_s, physics) -> None:
    if not (np.isfinite(cmd).all() and np.isfinite(sensing.q).all()):
        raise SimulationError("NaN in the joint angles or the command", t_s)
    if not physics:
        return
    if _warning_count(data):
        raise SimulationError(f"MuJoCo warning: {_warning_names(data)}", t_s)
    speed = np.abs(data.qvel[scene.dof_adr])
    if speed.max() > MAX_JOINT_SPEED_RAD_S:
        arm, joint = np.unravel_index(speed.argmax(), speed.shape)
        raise SimulationError(
            f"state exploded: arm {arm + 1} joint {joint + 1} at {speed.max():.1f} rad/s", t_s
        )
