"""The scenario file's schema: one pydantic model per section, strict, every key checked.

Strict means ``"10"`` is not a number and ``2.0`` is not an arm count. A model checks its
own keys' types and ranges; what depends on several keys is :mod:`iiwa_coop.config.checks`.
Models that describe a domain object build it (``TrajectorySpec.build()`` is a
:class:`~iiwa_coop.trajectory.Trajectory`, ``TopologySpec.build()`` a
:class:`~iiwa_coop.comms.topology.Topology`), so each key is named once, here.

Faults (``faults:``) are each one fault over a time window, in force for
``from <= t < to`` (seconds of simulated time; where ``from`` / ``to`` are optional they
default to the run's start / end):

=================  ================================  ===========================================
type               keys                              effect
=================  ================================  ===========================================
``link_down``      ``edge: [i, j]``, from, to        no message crosses the edge (either way);
                                                     each end drops the other from its sums
``packet_loss``    ``probability``, edges?, from?,   each message (both directions of the listed
                   to?                               edges; all by default) is lost on its own;
                                                     the receiver keeps the last value it got
``delay``          ``steps``, from?, to?             every message arrives ``steps`` control
                                                     periods late
``leader_loss``    ``arm``, ``at``                   the arm no longer hears the command from
                                                     ``at`` on (b_i = 0)
``sensor_noise``   ``std`` (m), from?, to?           N(0, std^2) on each coordinate of every
                                                     arm's measured flange position
``actuator_fault`` ``arm``, ``joint``, from, to      that joint's velocity target is held at 0
                                                     (a stuck joint), after the controller
=================  ================================  ===========================================

Arm and joint ids are 1-based, as everywhere a user sees them. How faults act during a run
is :mod:`iiwa_coop.comms.faults`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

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
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


def _as_rows(value: Any) -> Any:
    """One list of angles (for every arm) as a list of one row."""
    if isinstance(value, list) and value and not any(isinstance(v, list) for v in value):
        return [value]
    return value


class InitialJoints(_Section):
    """Initial joint angles: ``mean + std * randn`` per joint (the paper's Sec. V-A), or
    explicit ``values``: one list of 7 angles for every arm, or one list per arm. With
    ``reachable``, each arm keeps the flange where these put it and uses its redundancy to
    start where its whole path stays inside the joint bounds; an arm that no configuration
    on that grasp point can serve gets a fresh draw (a new grasp point)
    (:mod:`iiwa_coop.run.reach`)."""

    mean: Finite = 1.0
    std: NonNegative = 0.1
    values: Annotated[list[list[Finite]] | None, BeforeValidator(_as_rows)] = None
    reachable: bool = False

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
    count: Annotated[int, Field(ge=2, le=MAX_ARMS)]
    initial_joints: InitialJoints = InitialJoints()
    joint_limits: Interval = [-1.5, 1.5]
    velocity_limits: Interval = [-0.7, 0.7]
    actuator_kv: Positive = 100.0
    placement_jitter: NonNegative = 0.02


class Payload(_Section):
    """``shape``: ``hub`` (a hub with spokes and a rim through the grasp points, the arms on a
    ring) or ``box`` (a tray of full ``size`` [x, y, z] m, its inertia MuJoCo's from the box
    and the mass, the arms around it with their flanges on its rim); ``grasp``: ``point``
    welds pass force only, ``rigid`` ones force and torque."""

    mass: Annotated[float, Field(ge=MIN_PAYLOAD_MASS_KG, allow_inf_nan=False)] = 2.0
    grasp: Literal["point", "rigid"] = "point"
    shape: Literal["hub", "box"] = "hub"
    size: Annotated[list[Positive], Field(min_length=3, max_length=3)] | None = None

    def size_m(self) -> tuple[float, float, float] | None:
        """The box's full sizes (m); None for a hub."""
        return None if self.size is None else (self.size[0], self.size[1], self.size[2])


class _GraphSpec(_Section):
    """A graph in force: explicit 1-based ``edges`` or a named ``graph``, and its leaders."""

    edges: list[Edge] | None = None
    graph: GraphName | None = None
    leaders: list[int]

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


class TopologySpec(_GraphSpec):
    """The graph at t = 0, and the switches after it. ``edge_probability`` is the random
    graph's (also for switches to ``graph: random``)."""

    edge_probability: Annotated[float, Field(gt=0, le=1)] = 0.3
    switches: list[SwitchSpec] = []


Vector3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]


def _vector3(values: list[float]) -> tuple[float, float, float]:
    x, y, z = values
    return (x, y, z)


class HoldSpec(_Section):
    """Hold the payload's initial orientation (the default)."""

    type: Literal["hold"]

    def build(self) -> Orientation:
        return HOLD


class OscillateSpec(_Section):
    """A sinusoidal angle ``amplitude sin(2 pi t / period)`` (rad) about the fixed world
    ``axis``."""

    type: Literal["oscillate"]
    axis: Vector3 = [1.0, 0.0, 0.0]
    amplitude: Annotated[float, Field(ge=-np.pi, le=np.pi, allow_inf_nan=False)] = 0.1
    period: Positive = 10.0

    def build(self) -> Orientation:
        return Oscillation(_vector3(self.axis), self.amplitude, self.period)


class WaypointSpec(_Section):
    """The orientation ``exp(axis_angle)`` (rad, world frame, relative to the initial one),
    reached at rest at time ``t`` (s)."""

    t: Positive
    axis_angle: Vector3


class WaypointsSpec(_Section):
    """Rest-to-rest turns through the waypoints ``points``, in time order, from the initial
    orientation at t = 0; held after the last."""

    type: Literal["waypoints"]
    points: Annotated[list[WaypointSpec], Field(min_length=1)]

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


def _held() -> list[OrientationPart]:
    """The default orientation: ``hold``."""
    return [HoldSpec(type="hold")]


class _PathSpec(_Section):
    """What every path has: the payload's desired orientation (``trajectory.orientation``),
    one section or a list of them whose product ``R_1 R_2 ...`` it is (each part turns
    about axes carried by the parts before it); ``hold`` (the default) and ``[]`` hold the
    initial orientation."""

    orientation: Annotated[list[OrientationPart], BeforeValidator(_as_parts)] = Field(
        default_factory=_held
    )

    def build_orientation(self) -> Orientation:
        parts = tuple(part.build() for part in self.orientation if part.type != "hold")
        if not parts:
            return HOLD
        return parts[0] if len(parts) == 1 else Product(parts)


class CircleSpec(_PathSpec):
    type: Literal["circle"]
    radius: Positive = 0.1
    period: Positive = 10.0
    plane: Plane = "xy"

    def build(self) -> Circle:
        return Circle(self.radius, self.period, self.plane, self.build_orientation())


class RhodoneaSpec(_PathSpec):
    """``r = amplitude cos(k phi)``: an integer k draws 2k petals when even, k when odd."""

    type: Literal["rhodonea"]
    amplitude: Positive = 0.1
    k: Positive = 4.0
    period: Positive = 10.0
    plane: Plane = "xy"

    def build(self) -> Rhodonea:
        return Rhodonea(self.amplitude, self.k, self.period, self.plane, self.build_orientation())


class LineSpec(_PathSpec):
    type: Literal["line"]
    direction: Vector3 = [1.0, 0.0, 0.0]
    speed: Positive = 0.01

    def build(self) -> Line:
        return Line(_vector3(self.direction), self.speed, self.build_orientation())


TrajectorySpec = Annotated[CircleSpec | RhodoneaSpec | LineSpec, Field(discriminator="type")]
TRAJECTORY_MODELS: dict[str, type[BaseModel]] = {
    "circle": CircleSpec,
    "rhodonea": RhodoneaSpec,
    "line": LineSpec,
}


class Observer(_Section):
    """Gains of the velocity observer (7), and how each arm holds what it hears between
    samples (``shared_rate``: extrapolated with the command's rate, estimated by consensus
    and sent with the estimates; ``first_order``: extrapolated from the last two samples,
    unstable on star and path graphs; ``zero_order``: held)."""

    k1: Positive = 5.0
    k2: Positive = 20.0
    k3: Positive = 20.0
    hold: Literal["shared_rate", "first_order", "zero_order"] = "shared_rate"


class ControllerSpec(_Section):
    """``k``: formation feedback gain (10); ``alpha``: escape-velocity gain (12c);
    ``eps``: the RNN's time constant (16); ``rnn_step``: a cap on its exact integration step (s).
    ``redundancy``: the QP's objective, ``min_norm`` (12) or ``centring`` (``|x|^2/2 + c^T x``,
    ``c = centring_gain (q - q_mid) / (range/2)^2``, rad^2/s); ``infeasible``: ``paper`` (16)
    always, or ``least_squares`` while an arm's QP is infeasible (``least_squares_leak``, 1/s);
    docs/redundancy.md. The defaults are the paper's. ``method``: a built-in (:data:`Method`) or
    a plug-in ``package.module:ClassName`` constructed with ``params`` as keyword arguments
    (docs/controllers.md; the built-ins take no params). ``task``: ``position``, the paper's
    (J is 3 x 7), or ``pose``, the flange's full pose with rigid-body twists (J is 6 x 7,
    docs/pose.md), whose orientation feedback gain is ``k_r`` (1/s; ``k`` stays the
    position gain)."""

    method: str = "rnn"  # checked, and a plug-in loaded, by config.checks
    params: dict[str, Any] = {}
    k: NonNegative = 10.0
    alpha: Positive = 7.0
    eps: Positive = 5.0e-5
    rnn_step: Positive | None = None
    redundancy: Literal["min_norm", "centring"] = "min_norm"
    centring_gain: NonNegative = 2.0
    infeasible: Literal["paper", "least_squares"] = "paper"
    least_squares_leak: Positive = 1.0e-3
    task: Literal["position", "pose"] = "position"
    k_r: NonNegative = 10.0


class Output(_Section):
    dir: str = "runs"
    video: bool = True
    plots: bool = True
    fps: Annotated[int, Field(ge=1, le=240)] = 30
    width: Annotated[int, Field(ge=16, le=3840)] = 640
    height: Annotated[int, Field(ge=16, le=2160)] = 480
    camera: str = "auto"  # framed on the team and the path; or a camera of the scene
    record_every: Annotated[int, Field(ge=1)] = 1
    figure_format: Literal["pdf", "svg"] | None = None  # a copy of each PNG figure
    video_layout: Literal["scene", "scene+path"] = "scene+path"
    rerun: bool = False
    """write ``run.rrd``, the run's Rerun recording, at the end (needs the ``rerun`` extra)."""


# ------------------------------------------------------------------------------------ faults


class _Fault(BaseModel):
    model_config = ConfigDict(
        extra="forbid", strict=True, frozen=True, validate_by_name=True, validate_by_alias=True
    )
    type: str

    def window_s(self, duration_s: float) -> tuple[float, float]:
        """``(from, to)`` in seconds, the defaults resolved."""
        start = getattr(self, "start", None)
        end = getattr(self, "end", None)
        return (0.0 if start is None else start, duration_s if end is None else end)


class LinkDown(_Fault):
    type: Literal["link_down"]
    edge: Edge
    start: Finite | None = Field(None, alias="from")
    end: Finite | None = Field(None, alias="to")


class PacketLoss(_Fault):
    type: Literal["packet_loss"]
    probability: Annotated[float, Field(gt=0, le=1)]
    edges: list[Edge] | None = None
    start: Finite | None = Field(None, alias="from")
    end: Finite | None = Field(None, alias="to")


class Delay(_Fault):
    type: Literal["delay"]
    steps: Annotated[int, Field(ge=1)]
    start: Finite | None = Field(None, alias="from")
    end: Finite | None = Field(None, alias="to")


class LeaderLoss(_Fault):
    type: Literal["leader_loss"]
    arm: int
    at: Finite

    def window_s(self, duration_s: float) -> tuple[float, float]:
        return (self.at, duration_s)


class SensorNoise(_Fault):
    type: Literal["sensor_noise"]
    std: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    start: Finite | None = Field(None, alias="from")
    end: Finite | None = Field(None, alias="to")


class ActuatorFault(_Fault):
    type: Literal["actuator_fault"]
    arm: int
    joint: int
    start: Finite | None = Field(None, alias="from")
    end: Finite | None = Field(None, alias="to")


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
    name: Annotated[str, Field(min_length=1, pattern=NAME_PATTERN)]
    seed: Annotated[int, Field(ge=0)] = 0
    mode: Literal["physics", "kinematic"] = "physics"
    duration: Positive = 10.0
    timestep: Positive = 0.001
    control_dt: Positive = 0.001
    settle_time: NonNegative | None = None
    arms: Arms
    payload: Payload = Payload()
    topology: TopologySpec
    trajectory: TrajectorySpec
    observer: Observer = Observer()
    controller: ControllerSpec = ControllerSpec()
    output: Output = Output()
    faults: list[Fault] = []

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
