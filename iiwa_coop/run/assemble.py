"""The assembly step: a validated :class:`~iiwa_coop.config.Scenario` in, a :class:`RunPlan`
out: everything a run is made of (the scene, the start, the sampled trajectory, the topology
schedule, the fault plan, the network, the controller or plug-in team), each made once.

:func:`assemble` makes the plan; :mod:`iiwa_coop.run.sim` runs it and builds nothing from the
scenario, so a run's data flows one way: ``cli -> runner -> assemble -> sim -> results``. The
``build_*`` functions are the plan's parts, for the tests and benchmarks that need one alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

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
    Sensing,
)
from iiwa_coop.control.pose import POSE_DIM, PoseTask
from iiwa_coop.control.rnn import Resolution
from iiwa_coop.errors import ConfigError, UsageError
from iiwa_coop.run.reach import start_joints_rad
from iiwa_coop.trajectory import SampledTrajectory, Trajectory
from iiwa_coop.world.scene import Scene, SceneConfig, build_scene

CommandedBy = Literal["controller", "one_agent", "agent_per_arm"]
"""Who commands the arms: the scenario's controller (or plug-in team); one agent for all
the arms (:class:`~iiwa_coop.envs.gym_env.CoopTransportEnv`); or one agent per arm, whose
messages go through the scenario's network
(:class:`~iiwa_coop.envs.parallel_env.CoopTransportParallelEnv`)."""


@dataclass(frozen=True, kw_only=True, eq=False)
class RunPlan:
    """Everything one run is made of, each part made once by :func:`assemble`. The loop
    (:class:`~iiwa_coop.run.sim.Simulation`) runs a plan and builds nothing."""

    scenario: Scenario
    """The validated scenario the parts were made from (timing, mode, limits, outputs)."""
    scene: Scene
    """The compiled MuJoCo scene (arms, payload, welds), at the start below."""
    start_joints_rad: np.ndarray
    """(N, 7) the arms' joint angles at t = 0 (rad): the reachable start the scene holds."""
    trajectory: SampledTrajectory
    """The desired path ``d_0(t)``, ``v_d(t)`` (and ``R_d(t)``), sampled at the control
    periods: the one object the controller and the recorder read."""
    schedule: Schedule
    """The communication graphs and the times their switches come into force."""
    faults: FaultPlan | None
    """The scenario's faults resolved to control steps; None without faults."""
    network: Network | None
    """What the messages go through (graphs, switches, communication faults): the
    controller's, or the agents'; None for a controller without one (``hold``, one agent)."""
    controller: Controller
    """What turns each period's sensing into the joint-velocity command (N, 7): the paper's
    controller, a baseline, the plug-in team, or :class:`AgentsCommand`."""


def assemble(
    s: Scenario, *, scene: Scene | None = None, commanded_by: CommandedBy = "controller"
) -> RunPlan:
    """The plan of scenario ``s``: ``scene`` (the scenario's, built here if None; a caller
    that checks its camera first passes it in) and the parts made on it, each once (the
    avoidance rows of ``controller.avoidance`` sense this same scene). ``commanded_by``: see
    :data:`CommandedBy`. Bad input found while building (a scene MuJoCo cannot compile, a
    plug-in that cannot be made) raises ConfigError."""
    scene = scene or build_scene_checked(s)
    trajectory = SampledTrajectory(build_trajectory(s), s.control_dt)
    schedule = build_schedule(s)
    faults = build_fault_plan(s, schedule)
    network = build_network(s, schedule, faults, commanded_by)
    controller: Controller
    if commanded_by == "controller":
        controller = build_controller(s, schedule, trajectory, faults, scene, network)
    else:
        controller = AgentsCommand(network)
    return RunPlan(
        scenario=s,
        scene=scene,
        start_joints_rad=scene.config.initial_joints_rad,
        trajectory=trajectory,
        schedule=schedule,
        faults=faults,
        network=network,
        controller=controller,
    )


class AgentsCommand:
    """The loop's controller when agents command (an environment's ``step``): never asked
    for a command. Carries the agents' network (None for one agent), whose counts the loop
    records with faults."""

    def __init__(self, network: Network | None = None) -> None:
        self.network = network

    def reset(self, sensing: Sensing) -> None:
        del sensing

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        raise UsageError("AgentsCommand.command", t_s, "the agents' actions, through step()")

    def telemetry(self) -> dict[str, np.ndarray]:
        return {}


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


def build_network(
    s: Scenario,
    schedule: Schedule,
    faults: FaultPlan | None = None,
    commanded_by: CommandedBy = "controller",
) -> Network | None:
    """The network of ``commanded_by``'s messages on ``schedule`` (``faults`` feeding it):
    a plug-in team's or the agents' (a vector per message), the paper controller's (its
    estimates, of the task's width; all-to-all for ``centralized``), or None (``hold``, one
    agent)."""
    method = s.controller.method
    if commanded_by == "one_agent" or (commanded_by == "controller" and method == "hold"):
        return None
    if commanded_by == "agent_per_arm" or is_plugin(method):
        return Network(schedule, faults=faults)
    n_task = POSE_DIM if s.controller.task == "pose" else 3
    return Network(schedule, centralized=method == "centralized", faults=faults, dim=n_task)


def build_controller(
    s: Scenario,
    schedule: Schedule,
    trajectory: Trajectory,
    faults: FaultPlan | None = None,
    scene: Scene | None = None,
    network: Network | None = None,
) -> Controller:
    """The controller of ``controller.method``, its messages through ``network`` (default:
    :func:`build_network`'s, which ``faults`` feeds). With ``controller.avoidance``, its
    damper rows sense the geometry of ``scene`` (the scenario's own, built here if not
    given)."""
    method, n_arms = s.controller.method, s.arms.count
    if network is None:
        network = build_network(s, schedule, faults)
    if is_plugin(method):
        return build_team(s, schedule, trajectory, faults, network=network)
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
    assert network is not None  # every method but hold has one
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
    speed_min, speed_max = s.arms.velocity_limits
    return Avoidance(scene or build_scene_checked(s), damper, (speed_min, speed_max))


def build_team(
    s: Scenario,
    schedule: Schedule,
    trajectory: Trajectory,
    faults: FaultPlan | None = None,
    arms: list[ArmController] | None = None,
    network: Network | None = None,
) -> ArmTeam:
    """Per-arm controllers as the team the loop runs: ``arms``, or one instance per arm of the
    plug-in ``controller.method`` made with ``controller.params``; ``network`` (default: the
    scenario's graphs, switches and ``faults``) carries their messages."""
    if arms is None:
        arms = arm_controllers(s.controller.method, s.controller.params, s.arms.count)
    limits = ArmLimits(*s.arms.joint_limits, *s.arms.velocity_limits)
    if network is None:
        network = Network(schedule, faults=faults)
    return ArmTeam(arms, network, trajectory, limits, s.control_dt, s.controller.method)
