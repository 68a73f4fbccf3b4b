"""The assembly step: a validated :class:`~iiwa_coop.config.Scenario` in, the objects a run
is made of out (scene, topology schedule, trajectory, fault plan, controller).

Nothing below this module reads a Scenario's loaders; :mod:`iiwa_coop.run.sim` runs what this
module builds.
"""

from __future__ import annotations

from iiwa_coop.arms.interface import ArmController, ArmLimits
from iiwa_coop.arms.plugins import arm_controllers, is_plugin
from iiwa_coop.arms.team import ArmTeam
from iiwa_coop.comms.faults import FaultPlan
from iiwa_coop.comms.network import Network
from iiwa_coop.comms.topology import Schedule
from iiwa_coop.config import Scenario
from iiwa_coop.control.avoidance import Avoidance, Damper
from iiwa_coop.control.controller import (
    Controller,
    CooperativeController,
    ExactQPSolver,
    Gains,
    HoldController,
    JointBounds,
    JointSolver,
    PinvSolver,
    RNNSolver,
)
from iiwa_coop.control.pose import POSE_DIM, PoseTask
from iiwa_coop.control.rnn import Resolution
from iiwa_coop.errors import ConfigError
from iiwa_coop.run.reach import start_joints_rad
from iiwa_coop.trajectory import Trajectory
from iiwa_coop.world.scene import Scene, SceneConfig, build_scene


def scene_config(s: Scenario) -> SceneConfig:
    return SceneConfig(
        arm_count=s.arms.count,
        initial_joints_rad=start_joints_rad(s),
        payload_mass_kg=s.payload.mass,
        grasp=s.payload.grasp,
        timestep_s=s.timestep,
        seed=s.seed,
        placement_jitter_m=s.arms.placement_jitter,
        actuator_kv=s.arms.actuator_kv,
        payload_shape=s.payload.shape,
        payload_size_m=s.payload.size_m(),
        ring_radius_m=s.arms.ring_radius,
        contacts=s.physics.contacts == "all",
    )


def build_scene_checked(s: Scenario) -> Scene:
    """The scenario's scene; a scene MuJoCo's compiler rejects is bad input (ConfigError)."""
    try:
        return build_scene(scene_config(s))
    except ValueError as err:
        raise ConfigError(
            "scenario", str(err).splitlines()[0], "expected a scene MuJoCo can compile"
        ) from None


def build_schedule(s: Scenario) -> Schedule:
    """The graph at t = 0 and each switch's, with the times they come into force."""
    entries = s.graph_entries()
    return Schedule(tuple(t for _, t, _ in entries), tuple(s.graph(e) for _, _, e in entries))


def build_trajectory(s: Scenario) -> Trajectory:
    return s.trajectory.build()


def build_fault_plan(s: Scenario, schedule: Schedule) -> FaultPlan | None:
    """The scenario's faults resolved to control steps; None without faults."""
    return FaultPlan.from_scenario(s, schedule) if s.faults else None


def build_controller(
    s: Scenario,
    schedule: Schedule,
    trajectory: Trajectory,
    faults: FaultPlan | None = None,
    scene: Scene | None = None,
) -> Controller:
    """The controller of ``controller.method``; ``faults`` feeds its network. With
    ``controller.avoidance``, its damper rows sense the geometry of ``scene`` (the
    scenario's own, built here if not given)."""
    method, n_arms = s.controller.method, s.arms.count
    if is_plugin(method):
        return build_team(s, schedule, trajectory, faults)
    if method == "hold":
        return HoldController(n_arms)
    c, o = s.controller, s.observer
    gains = Gains(c.k, c.alpha, c.eps, c.rnn_step, o.k1, o.k2, o.k3, o.hold)
    bounds = JointBounds(*s.arms.joint_limits, *s.arms.velocity_limits)
    solver: JointSolver
    resolution = Resolution(c.redundancy, c.centring_gain, c.infeasible, c.least_squares_leak)
    n_task = POSE_DIM if c.task == "pose" else 3
    if method == "qp":
        solver = ExactQPSolver(n_arms, resolution, n_task)
    elif method == "pinv":
        solver = PinvSolver(n_arms, n_task)
    else:
        solver = RNNSolver(n_arms, c.eps, c.rnn_step, resolution, n_task)
    network = Network(schedule, centralized=method == "centralized", faults=faults, dim=n_task)
    feedback = method != "no_feedback"
    pose = PoseTask(trajectory, c.k_r) if c.task == "pose" else None
    avoidance = build_avoidance(s, scene)
    return CooperativeController(
        gains, bounds, network, trajectory, solver, feedback, pose, avoidance
    )


def build_avoidance(s: Scenario, scene: Scene | None = None) -> Avoidance | None:
    """``controller.avoidance``'s damper rows on ``scene`` (built if None); None if off."""
    spec = s.controller.avoidance
    if spec is None:
        return None
    damper = Damper(spec.safety_m, spec.influence_m, spec.xi, spec.max_rows)
    return Avoidance(scene or build_scene_checked(s), damper)


def build_team(
    s: Scenario,
    schedule: Schedule,
    trajectory: Trajectory,
    faults: FaultPlan | None = None,
    arms: list[ArmController] | None = None,
) -> ArmTeam:
    """Per-arm controllers as the team the loop runs: ``arms``, or one instance per arm of the
    plug-in ``controller.method`` made with ``controller.params``; the scenario's network
    (graphs, switches, faults) carries their messages."""
    if arms is None:
        arms = arm_controllers(s.controller.method, s.controller.params, s.arms.count)
    limits = ArmLimits(*s.arms.joint_limits, *s.arms.velocity_limits)
    network = Network(schedule, faults=faults)
    return ArmTeam(arms, network, trajectory, limits, s.control_dt, s.controller.method)
