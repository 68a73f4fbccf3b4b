"""The scenario file's schema: one pydantic model per section, strict, every key checked.

Strict means ``"10"`` is not a number and ``2.0`` is not an arm count. A model checks its
own keys' types and ranges; what depends on several keys is :mod:`iiwa_coop.config.checks`.
Models that describe a domain object build it (``TrajectorySpec.build()`` is a
:class:`~iiwa_coop.trajectory.Trajectory`, ``TopologySpec.build()`` a
:class:`~iiwa_coop.comms.topology.Topology`), so each key is named once, here.

Faults (``faults:``) are each one fault over a time window, in force for
``from <= t < to`` (seconds of simulated time; where ``from`` / ``to`` are optional they
default to the run's start / end):

==================  ================================  ===========================================
type                keys                              effect
==================  ================================  ===========================================
``link_down``       ``edge: [i, j]``, from, to        no message crosses the edge (either way);
                                                      each end drops the other from its sums
``packet_loss``     ``probability``, edges?, from?,   each message (both directions of the listed
                    to?                               edges; all by default) is lost on its own;
                                                      the receiver keeps the last value it got
``delay``           ``steps``, from?, to?             every message arrives ``steps`` control
                                                      periods late
``leader_loss``     ``arm``, ``at``                   the arm no longer hears the command from
                                                      ``at`` on (b_i = 0)
``sensor_noise``    ``std`` (m), from?, to?           N(0, std^2) on each coordinate of every
                                                      arm's measured flange position
``actuator_fault``  ``arm``, ``joint``, from, to      that joint's velocity target is held at 0
                                                      (a stuck joint), after the controller
==================  ================================  ===========================================

Arm and joint ids are 1-based, as everywhere a user sees them. How faults act during a run
is :mod:`iiwa_coop.comms.faults`.

Every key carries one attribute docstring, which pydantic keeps as the field's description
(``use_attribute_docstrings``); :mod:`iiwa_coop.config.reference` writes them out as the
scenario-key reference, ``docs/reference/scenario.md``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationInfo, field_validator

from iiwa_coop.comms.topology import Topology, named_graph_edges
from iiwa_coop.errors import ConfigError
from iiwa_coop.trajectory import (
    HOLD,
    Circle,
    Line,
    Orientation,
    Oscillation,
    Product,
    Rhodonea,
    Waypoints,
)
from iiwa_coop.world.arm import ARM_DOF

MAX_ARMS = 200
MIN_PAYLOAD_MASS_KG = 1e-6  # lighter payloads give MuJoCo a degenerate inertia
NAME_PATTERN = r"^[A-Za-z0-9_.-]+$"  # the scenario's name starts its run folder's name

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Interval = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Edge = Annotated[list[int], Field(min_length=2, max_length=2)]
GraphName = Literal["ring", "path", "star", "complete", "random"]
Method = Literal["hold", "rnn", "no_feedback", "pinv", "qp", "centralized"]
"""The built-in methods; ``controller.method`` may also name a plug-in (``module:Class``)."""
Plane = Literal["xy", "xz", "yz"]


class _Section(BaseModel):
    model_config = ConfigDict(
        extra="forbid", strict=True, frozen=True, use_attribute_docstrings=True
    )


def _as_rows(value: Any) -> Any:
    """One list of angles (for every arm) as a list of one row."""
    if isinstance(value, list) and value and not any(isinstance(v, list) for v in value):
        return [value]
    return value


class InitialJoints(_Section):
    """Initial joint angles: ``mean + std * randn`` per joint (the paper's Sec. V-A), or
    explicit ``values``."""

    mean: Finite = 1.0
    """Mean of the drawn initial joint angles (rad)."""
    std: NonNegative = 0.1
    """Standard deviation of the drawn initial joint angles (rad)."""
    values: Annotated[list[list[Finite]] | None, BeforeValidator(_as_rows)] = None
    """Explicit angles (rad) instead of a draw: one list of 7 for every arm, or one list per
    arm."""
    reachable: bool = False
    """Each arm keeps the flange where the angles put it and uses its redundancy to start
    where its whole path stays inside the joint bounds; an arm that no configuration on that
    grasp point can serve gets a fresh draw, a new grasp point (:mod:`iiwa_coop.run.reach`)."""

    def draw(self, n_arms: int, seed: int) -> np.ndarray:
        """The (n_arms, 7) angles, rad: ``values``, or drawn from ``seed`` (the paper's
        ``0.1 * randn(70, 1) + 1``)."""
        if self.values is None:
            rng = np.random.default_rng(seed)
            return self.mean + self.std * rng.standard_normal((n_arms, ARM_DOF))
        rows = [len(row) for row in self.values]
        if any(r != ARM_DOF for r in rows):
            bad = next(i for i, r in enumerate(rows) if r != ARM_DOF)
            raise ConfigError(
                f"arms.initial_joints.values[{bad}]",
                self.values[bad],
                f"expected {ARM_DOF} joint angles (rad)",
            )
        if len(self.values) == 1:
            return np.tile(np.asarray(self.values[0], float), (n_arms, 1))
        if len(self.values) != n_arms:
            raise ConfigError(
                "arms.initial_joints.values",
                f"{len(self.values)} rows",
                f"expected 1 row (all arms) or arms.count = {n_arms} rows",
            )
        return np.asarray(self.values, float)


class Arms(_Section):
    """The arms: how many, where they start, and the bounds the controller keeps to."""

    count: Annotated[int, Field(ge=2, le=MAX_ARMS)]
    """N, the number of arms, on a ring around the payload (or around a box's rim)."""
    initial_joints: InitialJoints = InitialJoints()
    """Where the arms start."""
    joint_limits: Interval = [-1.5, 1.5]
    """The controller's joint-angle bounds ``[min, max]`` (rad), the same for every joint
    (12c)."""
    velocity_limits: Interval = [-0.7, 0.7]
    """The controller's joint-velocity bounds ``[min, max]`` (rad/s) (12c)."""
    actuator_kv: Positive = 100.0
    """Gain of each joint's velocity servo (N m s/rad); physics mode."""
    placement_jitter: NonNegative = 0.02
    """Bound of each base's seeded random offset (m): on the ring in x and y, or along a
    box's rim."""
    ring_radius: Positive | None = None
    """The radius of the ring of bases (m); by default the least that keeps bases 0.6 m apart
    and every initial flange 0.3 m short of the centre (a box payload sets its own)."""


class Payload(_Section):
    """The free body the arms' flanges are welded to."""

    mass: Annotated[float, Field(ge=MIN_PAYLOAD_MASS_KG, allow_inf_nan=False)] = 2.0
    """The payload's mass (kg); the welds carry its weight ``m g``."""
    grasp: Literal["point", "rigid"] = "point"
    """``point``: the welds pass force only (torquescale 0), as the paper controls position;
    ``rigid``: force and torque (torquescale 1, and stiffer)."""
    shape: Literal["hub", "box"] = "hub"
    """``hub``: a hub with spokes and a rim through the grasp points, the arms on a ring;
    ``box``: a uniform tray of ``size``, the arms around it with their flanges on its rim."""
    size: Annotated[list[Positive], Field(min_length=3, max_length=3)] | None = None
    """A box's full sizes ``[x, y, z]`` (m); required for ``shape: box``, refused for a
    hub."""

    def size_m(self) -> tuple[float, float, float] | None:
        """The box's full sizes (m); None for a hub."""
        return None if self.size is None else (self.size[0], self.size[1], self.size[2])


class _GraphSpec(_Section):
    """A graph in force: explicit 1-based ``edges`` or a named ``graph``, and its leaders."""

    edges: list[Edge] | None = None
    """Explicit undirected edges ``[i, j]`` between 1-based arms (this or ``graph``)."""
    graph: GraphName | None = None
    """A generated graph instead of ``edges``; ``random`` is resampled until connected."""
    leaders: list[int]
    """The 1-based arms that hear the command velocity."""

    def edge_list(self, n_arms: int, seed: int, edge_probability: float) -> list[tuple[int, int]]:
        """The 1-based edge list: explicit, or the named graph's."""
        if self.edges is not None:
            return [(int(a), int(b)) for a, b in self.edges]
        if self.graph is None:
            raise ConfigError("topology", "neither edges nor graph", "expected one of them")
        return named_graph_edges(self.graph, n_arms, seed, edge_probability)

    def build(self, n_arms: int, seed: int, edge_probability: float) -> Topology:
        edges = self.edge_list(n_arms, seed, edge_probability)
        return Topology.from_config(n_arms, edges, self.leaders)


class SwitchSpec(_GraphSpec):
    """The graph in force from ``at`` (s) on."""

    at: Finite
    """When this graph comes into force (s); the graph in force at ``t`` is the last with
    ``at <= t``."""


class TopologySpec(_GraphSpec):
    """The graph at t = 0, and the switches after it. ``edge_probability`` is the random
    graph's (also for switches to ``graph: random``)."""

    edge_probability: Annotated[float, Field(gt=0, le=1)] = 0.3
    """Each edge's probability in a ``graph: random`` (also for switches to one)."""
    switches: list[SwitchSpec] = []
    """Later graphs, in time order."""


Vector3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]


def _vector3(values: list[float]) -> tuple[float, float, float]:
    x, y, z = values
    return (x, y, z)


class HoldSpec(_Section):
    """Hold the payload's initial orientation (the default)."""

    type: Literal["hold"]
    """Hold the initial orientation."""

    def build(self) -> Orientation:
        return HOLD


class OscillateSpec(_Section):
    """A sinusoidal angle ``amplitude sin(2 pi t / period)`` (rad) about the fixed world
    ``axis``."""

    type: Literal["oscillate"]
    """A sinusoidal turn about a fixed axis."""
    axis: Vector3 = [1.0, 0.0, 0.0]
    """The fixed world axis it turns about (normalised)."""
    amplitude: Annotated[float, Field(ge=-np.pi, le=np.pi, allow_inf_nan=False)] = 0.1
    """The largest angle (rad)."""
    period: Positive = 10.0
    """One oscillation (s)."""

    def build(self) -> Orientation:
        return Oscillation(_vector3(self.axis), self.amplitude, self.period)


class WaypointSpec(_Section):
    """The orientation ``exp(axis_angle)`` (rad, world frame, relative to the initial one),
    reached at rest at time ``t`` (s)."""

    t: Positive
    """When the orientation is reached, at rest (s)."""
    axis_angle: Vector3
    """The orientation as an axis times its angle (rad), world frame, relative to the initial
    one."""


class WaypointsSpec(_Section):
    """Rest-to-rest turns through the waypoints ``points``, in time order, from the initial
    orientation at t = 0; held after the last."""

    type: Literal["waypoints"]
    """Rest-to-rest turns through given orientations."""
    points: Annotated[list[WaypointSpec], Field(min_length=1)]
    """The waypoints, in time order."""

    def build(self) -> Orientation:
        return Waypoints(
            tuple(w.t for w in self.points),
            tuple(_vector3(w.axis_angle) for w in self.points),
        )


OrientationPart = Annotated[HoldSpec | OscillateSpec | WaypointsSpec, Field(discriminator="type")]
ORIENTATION_MODELS: dict[str, type[BaseModel]] = {
    "hold": HoldSpec,
    "oscillate": OscillateSpec,
    "waypoints": WaypointsSpec,
}


def _as_parts(value: Any) -> Any:
    """One orientation section, or a list of them (their product, in order); ``hold``
    alone, as a word, for ``{type: hold}``."""
    if value == "hold":
        return [{"type": "hold"}]
    if isinstance(value, str):
        raise ValueError(
            f"expected hold, a section {{type: {' | '.join(ORIENTATION_MODELS)}, ...}} "
            "or a list of them"
        )
    return [value] if isinstance(value, dict) else value


class _PathSpec(_Section):
    """What every path has: the payload's desired orientation (``trajectory.orientation``),
    one section or a list of them whose product ``R_1 R_2 ...`` it is (each part turns
    about axes carried by the parts before it); ``hold`` (the default) and ``[]`` hold the
    initial orientation."""

    orientation: Annotated[list[OrientationPart], BeforeValidator(_as_parts)] = Field(
        default="hold", validate_default=True
    )
    """The payload's desired orientation under ``controller.task: pose``: ``hold`` (the
    default), one section, or a list of them (their product); ``[]`` holds it too."""

    def build_orientation(self) -> Orientation:
        parts = tuple(part.build() for part in self.orientation if part.type != "hold")
        if not parts:
            return HOLD
        return parts[0] if len(parts) == 1 else Product(parts)


class CircleSpec(_PathSpec):
    """A circle through the payload's start, once per ``period``."""

    type: Literal["circle"]
    """A circle."""
    radius: Positive = 0.1
    """The circle's radius (m)."""
    period: Positive = 10.0
    """One lap (s)."""
    plane: Plane = "xy"
    """The world plane it lies in."""

    def build(self) -> Circle:
        return Circle(self.radius, self.period, self.plane, self.build_orientation())


class RhodoneaSpec(_PathSpec):
    """``r = amplitude cos(k phi)``: an integer k draws 2k petals when even, k when odd."""

    type: Literal["rhodonea"]
    """A rhodonea (rose) curve."""
    amplitude: Positive = 0.1
    """The petals' length A (m)."""
    k: Positive = 4.0
    """The angular frequency k of ``r = A cos(k phi)``."""
    period: Positive = 10.0
    """One sweep of ``phi`` through 2 pi (s)."""
    plane: Plane = "xy"
    """The world plane it lies in."""

    def build(self) -> Rhodonea:
        return Rhodonea(self.amplitude, self.k, self.period, self.plane, self.build_orientation())


class LineSpec(_PathSpec):
    """A straight line at constant speed."""

    type: Literal["line"]
    """A straight line."""
    direction: Vector3 = [1.0, 0.0, 0.0]
    """The world direction of travel (normalised)."""
    speed: Positive = 0.01
    """The payload's speed along it (m/s)."""

    def build(self) -> Line:
        return Line(_vector3(self.direction), self.speed, self.build_orientation())


TrajectorySpec = Annotated[CircleSpec | RhodoneaSpec | LineSpec, Field(discriminator="type")]
TRAJECTORY_MODELS: dict[str, type[BaseModel]] = {
    "circle": CircleSpec,
    "rhodonea": RhodoneaSpec,
    "line": LineSpec,
}


class Observer(_Section):
    """The distributed velocity observer (7)."""

    k1: Positive = 5.0
    """Gain k1 of (7); the observer converges when ``k1 < 4 k2 lambda_min(H)``."""
    k2: Positive = 20.0
    """Gain k2 of (7)."""
    k3: Positive = 20.0
    """Gain k3 of (7)."""
    hold: Literal["shared_rate", "first_order", "zero_order"] = "shared_rate"
    """How each arm holds what it hears between samples: ``shared_rate``, extrapolated with
    the command's rate, estimated by consensus and sent with the estimates; ``first_order``,
    extrapolated from the last two samples (unstable on star and path graphs);
    ``zero_order``, held."""


class AvoidanceSpec(_Section):
    """Collision avoidance (docs/avoidance.md): velocity-damper rows in each arm's QP (12)
    for its links within ``influence_m`` of a neighbour's links, the payload or a
    pedestal."""

    type: Literal["damper"] = "damper"
    """The row: the velocity damper of Faverjon and Tournassoud."""
    safety_m: NonNegative = 0.01
    """The distance the damper keeps between an arm's link and another body (m)."""
    influence_m: Positive = 0.10
    """Pairs of geoms closer than this add a row (m); above ``safety_m``."""
    xi: Positive = 1.0
    """The damper's speed: the approach speed allowed at ``influence_m`` (m/s)."""
    max_rows: Annotated[int, Field(ge=1, le=32)] = 8
    """The most rows one arm takes per period (its nearest pairs)."""

    @field_validator("influence_m")
    @classmethod
    def _beyond_safety(cls, value: float, info: ValidationInfo) -> float:
        safety = info.data.get("safety_m", 0.0)
        if value <= safety:
            raise ValueError(f"expected a number > safety_m = {safety}")
        return value


class ControllerSpec(_Section):
    """Each arm's controller: formation feedback (9)-(10) and the QP (12) solved by the
    RNN (16). The defaults are the paper's."""

    method: str = "rnn"  # checked, and a plug-in loaded, by config.checks
    """A built-in method (:data:`Method`: ``rnn`` the paper's, ``no_feedback`` eq. (8),
    ``qp`` the exact QP each period, ``pinv`` the clipped pseudo-inverse, ``centralized``
    every arm a leader, ``hold`` zero velocity) or a plug-in ``package.module:ClassName``
    (docs/controllers.md)."""
    params: dict[str, Any] = {}
    """A plug-in's constructor keyword arguments; the built-ins take none."""
    k: NonNegative = 10.0
    """Formation feedback gain k of (10) (1/s); under ``task: pose`` the position gain."""
    alpha: Positive = 7.0
    """Escape-velocity gain alpha of the joint-angle bounds (12c) (1/s)."""
    eps: Positive = 5.0e-5
    """The RNN's time constant epsilon (16) (s)."""
    rnn_step: Positive | None = None
    """A cap on the length of one of the RNN's exact integration steps (s); unset: no cap."""
    redundancy: Literal["min_norm", "centring"] = "min_norm"
    """The QP's objective: ``min_norm``, the paper's ``|x|^2/2`` (12); ``centring`` adds
    ``c^T x``, which keeps the joints off their bounds (docs/redundancy.md)."""
    centring_gain: NonNegative = 2.0
    """The gain of ``c = centring_gain (q - q_mid) / (range/2)^2`` (rad^2/s)."""
    infeasible: Literal["paper", "least_squares"] = "paper"
    """``paper``: (16) as it is, whose ``lambda`` winds up while the QP has no solution;
    ``least_squares``: while an arm's QP is certified infeasible, the RNN tends to the
    bounded least-squares point and ``lambda`` stays bounded."""
    least_squares_leak: Positive = 1.0e-3
    """The leak on ``lambda`` under ``infeasible: least_squares`` (1/s)."""
    task: Literal["position", "pose"] = "position"
    """``position``: the paper's 3-D task (J is 3 x 7); ``pose``: the flange's full pose with
    rigid-body twists (J is 6 x 7, docs/pose.md)."""
    k_r: NonNegative = 10.0
    """The orientation feedback gain under ``task: pose`` (1/s)."""
    avoidance: AvoidanceSpec | None = None
    """Collision avoidance: damper rows against the other arms, the payload and the
    pedestals; None (the default) for the paper's scheme."""

    @field_validator("avoidance")
    @classmethod
    def _with_a_qp(cls, value: AvoidanceSpec | None, info: ValidationInfo) -> AvoidanceSpec | None:
        if value is not None and info.data.get("method") == "pinv":
            raise ValueError("expected null with method pinv (it has no QP for the rows)")
        return value


class Physics(_Section):
    """Contacts and clearance (docs/physics.md)."""

    contacts: Literal["all", "none"] = "all"
    """``all``: arm-arm, arm-payload (but the links welded to it) and arm-pedestal contacts
    act in physics mode; ``none``: the arms and the payload touch only the floor."""
    safety_distance: NonNegative = 0.01
    """The clearance that two arms, and an arm and the payload, should keep (m): drawn in
    the clearance figure, marked in the video."""


class Output(_Section):
    """What a run writes, and where."""

    dir: str = "runs"
    """The folder the run folders ``<name>-<timestamp>/`` go in."""
    video: bool = True
    """Write ``video.mp4``."""
    plots: bool = True
    """Write the figures in ``figures/``."""
    fps: Annotated[int, Field(ge=1, le=240)] = 30
    """The video's frame rate, frames per second of simulated time: it plays in real time."""
    width: Annotated[int, Field(ge=16, le=3840)] = 640
    """The video's width (pixels)."""
    height: Annotated[int, Field(ge=16, le=2160)] = 480
    """The video's height (pixels)."""
    camera: str = "auto"
    """``auto``: framed on the arms' bases and the whole desired path; or a camera of the
    scene, ``overview`` or ``top``."""
    record_every: Annotated[int, Field(ge=1)] = 1
    """Record every n-th control period (for long runs)."""
    figure_format: Literal["pdf", "svg"] | None = None
    """A copy of every PNG figure in this format, for papers; unset: PNG only."""
    video_layout: Literal["scene", "scene+path"] = "scene+path"
    """``scene+path``: the scene beside a top view of the payload's path; ``scene``: the
    scene alone, the time, topology and leaders in its corner."""
    rerun: bool = False
    """Write ``run.rrd``, the run's Rerun recording, at the end (needs the ``rerun``
    extra: ``pip install -e '.[rerun]'``)."""


# ------------------------------------------------------------------------------------ faults


class _Fault(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        frozen=True,
        validate_by_name=True,
        validate_by_alias=True,
        use_attribute_docstrings=True,
    )
    type: str
    """The kind of fault."""

    def window_s(self, duration_s: float) -> tuple[float, float]:
        """``(from, to)`` in seconds, the defaults resolved."""
        start = getattr(self, "start", None)
        end = getattr(self, "end", None)
        return (0.0 if start is None else start, duration_s if end is None else end)


class LinkDown(_Fault):
    """No message crosses the edge, either way; each end drops the other from its sums."""

    type: Literal["link_down"]
    """A link down."""
    edge: Edge
    """The edge ``[i, j]`` (1-based arms)."""
    start: Finite | None = Field(None, alias="from")
    """When the fault starts (s); unset: at the run's start."""
    end: Finite | None = Field(None, alias="to")
    """When the fault ends (s), itself excluded; unset: at the run's end."""


class PacketLoss(_Fault):
    """Each message is lost on its own; the receiver keeps the last value it got."""

    type: Literal["packet_loss"]
    """Random packet loss."""
    probability: Annotated[float, Field(gt=0, le=1)]
    """Each message's probability of being lost."""
    edges: list[Edge] | None = None
    """The edges it acts on, both directions; unset: all."""
    start: Finite | None = Field(None, alias="from")
    """When the fault starts (s); unset: at the run's start."""
    end: Finite | None = Field(None, alias="to")
    """When the fault ends (s), itself excluded; unset: at the run's end."""


class Delay(_Fault):
    """Every message arrives late."""

    type: Literal["delay"]
    """A delay."""
    steps: Annotated[int, Field(ge=1)]
    """How many control periods late."""
    start: Finite | None = Field(None, alias="from")
    """When the fault starts (s); unset: at the run's start."""
    end: Finite | None = Field(None, alias="to")
    """When the fault ends (s), itself excluded; unset: at the run's end."""


class LeaderLoss(_Fault):
    """An arm no longer hears the command (b_i = 0)."""

    type: Literal["leader_loss"]
    """A lost leader."""
    arm: int
    """The leader (1-based)."""
    at: Finite
    """From when on (s)."""

    def window_s(self, duration_s: float) -> tuple[float, float]:
        return (self.at, duration_s)


class SensorNoise(_Fault):
    """Gaussian noise on each coordinate of every arm's measured flange position."""

    type: Literal["sensor_noise"]
    """Sensor noise."""
    std: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    """The noise's standard deviation (m)."""
    start: Finite | None = Field(None, alias="from")
    """When the fault starts (s); unset: at the run's start."""
    end: Finite | None = Field(None, alias="to")
    """When the fault ends (s), itself excluded; unset: at the run's end."""


class ActuatorFault(_Fault):
    """A stuck joint: its velocity target is held at 0, after the controller."""

    type: Literal["actuator_fault"]
    """A stuck joint."""
    arm: int
    """The arm (1-based)."""
    joint: int
    """The joint (1 to 7)."""
    start: Finite | None = Field(None, alias="from")
    """When the fault starts (s); unset: at the run's start."""
    end: Finite | None = Field(None, alias="to")
    """When the fault ends (s), itself excluded; unset: at the run's end."""


AnyFault = LinkDown | PacketLoss | Delay | LeaderLoss | SensorNoise | ActuatorFault
Fault = Annotated[AnyFault, Field(discriminator="type")]
FAULT_MODELS: dict[str, type[BaseModel]] = {
    "link_down": LinkDown,
    "packet_loss": PacketLoss,
    "delay": Delay,
    "leader_loss": LeaderLoss,
    "sensor_noise": SensorNoise,
    "actuator_fault": ActuatorFault,
}


# ---------------------------------------------------------------------------------- scenario


class Scenario(_Section):
    """A scenario file: everything one run is made of."""

    name: Annotated[str, Field(min_length=1, pattern=NAME_PATTERN)]
    """Starts the run folder's name (letters, digits, ``_.-``)."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Seeds the initial joints, the placement jitter, random graphs and faults."""
    mode: Literal["physics", "kinematic"] = "physics"
    """``physics``: MuJoCo steps the welded scene, the commands go to velocity actuators;
    ``kinematic``: ``q <- q + x dt``, as in the paper."""
    duration: Positive = 10.0
    """Simulated time (s)."""
    timestep: Positive = 0.001
    """MuJoCo's physics step (s)."""
    control_dt: Positive = 0.001
    """The control period (s), a whole multiple of ``timestep``."""
    settle_time: NonNegative | None = None
    """Start of the window of the steady-state metrics (s); unset: half the duration."""
    arms: Arms
    """The arms."""
    payload: Payload = Payload()
    """The payload."""
    topology: TopologySpec
    """The communication graph and its leaders, and how it switches."""
    trajectory: TrajectorySpec
    """The payload's desired path, by ``type``."""
    observer: Observer = Observer()
    """The velocity observer."""
    controller: ControllerSpec = ControllerSpec()
    """The controller."""
    physics: Physics = Physics()
    """Contacts and the safety distance."""
    output: Output = Output()
    """What the run writes."""
    faults: list[Fault] = []
    """Faults, each in force over its own window, by ``type``."""

    @property
    def settle_time_s(self) -> float:
        """Start of the window over which the steady-state metrics are taken."""
        return self.duration / 2 if self.settle_time is None else self.settle_time

    @property
    def steps_per_control(self) -> int:
        return round(self.control_dt / self.timestep)

    def graph_entries(self) -> list[tuple[str, float, _GraphSpec]]:
        """``(key, from_s, graph)`` of the graph at t = 0 and of each switch, in order."""
        return [("topology", 0.0, self.topology)] + [
            (f"topology.switches[{k}]", sw.at, sw) for k, sw in enumerate(self.topology.switches)
        ]

    def edge_list(self, entry: _GraphSpec) -> list[tuple[int, int]]:
        """The 1-based edges of one of :meth:`graph_entries`."""
        return entry.edge_list(self.arms.count, self.seed, self.topology.edge_probability)

    def graph(self, entry: _GraphSpec) -> Topology:
        """One of :meth:`graph_entries` as a :class:`~iiwa_coop.comms.topology.Topology`."""
        return entry.build(self.arms.count, self.seed, self.topology.edge_probability)
