"""Scenario files: the YAML schema, loading, ``--set`` overrides, one clear error per bad key.

A scenario is parsed in two passes. The pydantic models below check every key's type and
range (strict: ``"10"`` is not a number, ``2.0`` is not an arm count). Then
:func:`check_scenario` checks what depends on several keys at once (the graph against the
arm count, switch times against the duration, ...). Either pass raises
:class:`~iiwa_coop.errors.ConfigError` with one line naming the key, the value and what is
valid; warnings (legal but unusual choices) are returned, never raised.
"""

from __future__ import annotations

import difflib
import math
import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from iiwa_coop.errors import ConfigError

MAX_ARMS = 200
# KUKA LBR iiwa 7 R800 hardware joint ranges, rad (NOTES.md).
HARDWARE_JOINT_LIMITS_RAD = np.deg2rad([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])
HARDWARE_JOINT_SPEEDS_RAD_S = np.deg2rad([98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0])
N_JOINTS = 7
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Interval = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Edge = Annotated[list[int], Field(min_length=2, max_length=2)]
GraphName = Literal["ring", "path", "star", "complete", "random"]
Method = Literal["hold", "rnn", "no_feedback", "pinv", "qp", "centralized"]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class InitialJoints(_Section):
    """Initial joint angles: ``mean + std * randn`` per joint (the paper's Sec. V-A), or
    explicit ``values``: one list of 7 angles for every arm, or one list per arm."""

    mean: Finite = 1.0
    std: NonNegative = 0.1
    values: list[list[Finite]] | None = None


class Arms(_Section):
    count: Annotated[int, Field(ge=2, le=MAX_ARMS)]
    initial_joints: InitialJoints = InitialJoints()
    joint_limits: Interval = [-1.5, 1.5]
    velocity_limits: Interval = [-0.7, 0.7]
    actuator_kv: Positive = 100.0
    placement_jitter: NonNegative = 0.02


class Payload(_Section):
    mass: Positive = 2.0
    grasp: Literal["point", "rigid"] = "point"


class Switch(_Section):
    at: Finite
    edges: list[Edge] | None = None
    graph: GraphName | None = None
    leaders: list[int]


class Topology(_Section):
    edges: list[Edge] | None = None
    graph: GraphName | None = None
    edge_probability: Annotated[float, Field(gt=0, le=1)] = 0.3
    leaders: list[int]
    switches: list[Switch] = []


class Circle(_Section):
    type: Literal["circle"]
    radius: Positive = 0.1
    period: Positive = 10.0
    plane: Literal["xy", "xz", "yz"] = "xy"


class Rhodonea(_Section):
    type: Literal["rhodonea"]
    amplitude: Positive = 0.1
    petals: Positive = 4.0
    period: Positive = 10.0
    plane: Literal["xy", "xz", "yz"] = "xy"


class Line(_Section):
    type: Literal["line"]
    direction: Annotated[list[Finite], Field(min_length=3, max_length=3)] = [1.0, 0.0, 0.0]
    speed: Positive = 0.01


class Observer(_Section):
    """Gains of the velocity observer (7), and how each arm holds what it hears between
    samples (``first_order``: extrapolated from the last two; ``zero_order``: held)."""

    k1: Positive = 5.0
    k2: Positive = 20.0
    k3: Positive = 20.0
    hold: Literal["first_order", "zero_order"] = "first_order"


class Controller(_Section):
    """``k``: formation feedback gain (10); ``alpha``: escape-velocity gain (12c);
    ``eps``: the RNN's time constant (16); ``rnn_step``: its integration sub-step (s)."""

    method: Method = "rnn"
    k: NonNegative = 10.0
    alpha: Positive = 7.0
    eps: Positive = 5.0e-5
    rnn_step: Positive | None = None


class Output(_Section):
    dir: str = "runs"
    video: bool = True
    plots: bool = True
    fps: Annotated[int, Field(ge=1, le=240)] = 30
    width: Annotated[int, Field(ge=16, le=3840)] = 640
    height: Annotated[int, Field(ge=16, le=2160)] = 480
    camera: str = "overview"
    record_every: Annotated[int, Field(ge=1)] = 1


class Scenario(_Section):
    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    seed: Annotated[int, Field(ge=0)] = 0
    mode: Literal["physics", "kinematic"] = "physics"
    duration: Positive = 10.0
    timestep: Positive = 0.001
    control_dt: Positive = 0.001
    settle_time: NonNegative | None = None
    arms: Arms
    payload: Payload = Payload()
    topology: Topology
    trajectory: Annotated[Circle | Rhodonea | Line, Field(discriminator="type")]
    observer: Observer = Observer()
    controller: Controller = Controller()
    output: Output = Output()

    @property
    def settle_time_s(self) -> float:
        """Start of the window over which the steady-state metrics are taken."""
        return self.duration / 2 if self.settle_time is None else self.settle_time

    @property
    def steps_per_control(self) -> int:
        return round(self.control_dt / self.timestep)


def load_scenario(path: str | os.PathLike, overrides: list[str] = ()) -> tuple[Scenario, list[str]]:
    """Read, override, validate. Returns the scenario and its warnings."""
    raw = read_yaml(path)
    for item in overrides:
        apply_override(raw, item)
    return parse_scenario(raw)


def read_yaml(path: str | os.PathLike) -> dict[str, Any]:
    file = Path(path)
    if not file.is_file():
        raise ConfigError("scenario", str(path), "expected an existing YAML file")
    try:
        raw = yaml.safe_load(file.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown line"
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{path} ({where})", problem, "expected valid YAML") from None
    if not isinstance(raw, dict):
        raise ConfigError("scenario", raw, "expected a YAML mapping of keys to values")
    return raw


def apply_override(raw: dict[str, Any], item: str) -> None:
    """Apply one ``--set a.b=c`` override in place; ``c`` is parsed as YAML."""
    key, sep, text = item.partition("=")
    if not sep or not key:
        raise ConfigError("--set", item, "expected KEY=VALUE, e.g. controller.k=20")
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        raise ConfigError(f"--set {key}", text, "expected a YAML value") from None
    value = _number_or_text(value)
    parts = key.split(".")
    node = raw
    for depth, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            where = ".".join(parts[: depth + 1])
            raise ConfigError(f"--set {key}", item, f"{where} is not a section")
        node = child
    node[parts[-1]] = value


def _number_or_text(value: Any) -> Any:
    """YAML 1.1 reads ``1e-5`` (no dot) as text; on the command line it means a number."""
    if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
        return float(value)
    return value


def parse_scenario(raw: dict[str, Any]) -> tuple[Scenario, list[str]]:
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as err:
        raise _first_error(err, raw) from None
    return scenario, check_scenario(scenario)


def _key_of(loc: tuple) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts[-1] += f"[{item}]"
        elif item in ("circle", "rhodonea", "line") and parts and parts[-1] == "trajectory":
            continue  # the discriminated union's tag is not a key of the file
        else:
            parts.append(str(item))
    return ".".join(parts)


def _section_fields(loc: tuple) -> list[str]:
    """The valid keys of the section that holds ``loc``'s last key."""
    model: Any = Scenario
    for item in loc[:-1]:
        if isinstance(item, int):
            continue
        if model is Scenario and item == "trajectory":
            continue
        if item in ("circle", "rhodonea", "line"):
            model = {"circle": Circle, "rhodonea": Rhodonea, "line": Line}[item]
            continue
        field = model.model_fields.get(str(item))
        if field is None:
            return []
        model = _model_in(field.annotation)
    return list(model.model_fields) if model else []


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _first_error(err: ValidationError, raw: dict[str, Any]) -> ConfigError:
    first = err.errors()[0]
    loc, kind = first["loc"], first["type"]
    key = _key_of(loc)
    if kind == "extra_forbidden":
        valid = _section_fields(loc)
        close = difflib.get_close_matches(str(loc[-1]), valid, n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        return ConfigError(
            key, first["input"], f"unknown key; {hint}valid keys: {', '.join(valid)}"
        )
    if kind == "missing":
        return ConfigError(key, None, "this key is required")
    if kind == "union_tag_invalid":
        return ConfigError(key + ".type", first["input"].get("type"), _tag_choices(first))
    if kind == "union_tag_not_found":
        return ConfigError(key + ".type", None, "required: one of circle, rhodonea, line")
    return ConfigError(key, first["input"], _describe(first))


def _tag_choices(error: dict[str, Any]) -> str:
    return f"expected one of {error['ctx']['expected_tags']}"


def _describe(error: dict[str, Any]) -> str:
    ctx = error.get("ctx") or {}
    kind = error["type"]
    if kind == "literal_error":
        return f"expected one of {ctx['expected']}"
    if kind == "finite_number":
        return "expected a finite number"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        sign = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<"}.get(kind, "<=")
        return f"expected a number {sign} {next(iter(ctx.values()))}"
    return "expected " + error["msg"].removeprefix("Input should be ").removeprefix("Value ")


def check_scenario(s: Scenario) -> list[str]:
    """Checks across keys. Raises ConfigError on the first error; returns warnings."""
    warnings: list[str] = []
    _check_timing(s)
    _check_bounds(s)
    initial_joints_rad(s)
    warnings += _check_topology(s)
    warnings += _check_trajectory(s)
    _check_output(s)
    return warnings


def _check_timing(s: Scenario) -> None:
    ratio = s.control_dt / s.timestep
    if not math.isclose(ratio, round(ratio), rel_tol=0, abs_tol=1e-9) or round(ratio) < 1:
        raise ConfigError(
            "control_dt", s.control_dt, f"expected a whole multiple of timestep ({s.timestep})"
        )
    if s.control_dt > s.duration:
        raise ConfigError("control_dt", s.control_dt, f"expected <= duration ({s.duration})")
    if s.settle_time is not None and s.settle_time >= s.duration:
        raise ConfigError("settle_time", s.settle_time, f"expected < duration ({s.duration})")


def _check_bounds(s: Scenario) -> None:
    for key, (lo, hi) in (
        ("arms.joint_limits", s.arms.joint_limits),
        ("arms.velocity_limits", s.arms.velocity_limits),
    ):
        if lo >= hi:
            raise ConfigError(key, [lo, hi], "expected [min, max] with min < max")


def initial_joints_rad(s: Scenario) -> np.ndarray:
    """The (N, 7) initial joint angles: explicit values, or ``mean + std * randn`` drawn
    from the scenario seed (the paper's ``0.1 * randn(70, 1) + 1``). Checked against the
    scenario's joint bounds and the hardware range."""
    n = s.arms.count
    init = s.arms.initial_joints
    if init.values is None:
        rng = np.random.default_rng(s.seed)
        q0 = init.mean + init.std * rng.standard_normal((n, N_JOINTS))
    else:
        q0 = _explicit_joints(init.values, n)
    lo, hi = s.arms.joint_limits
    for arm, joint in zip(*np.nonzero((q0 < lo) | (q0 > hi)), strict=True):
        raise ConfigError(
            f"arms.initial_joints (arm {arm + 1}, joint {joint + 1})",
            round(float(q0[arm, joint]), 6),
            f"expected inside arms.joint_limits [{lo}, {hi}]",
        )
    for arm, joint in zip(*np.nonzero(np.abs(q0) > HARDWARE_JOINT_LIMITS_RAD), strict=True):
        raise ConfigError(
            f"arms.initial_joints (arm {arm + 1}, joint {joint + 1})",
            round(float(q0[arm, joint]), 6),
            f"expected inside the iiwa's hardware range +-{HARDWARE_JOINT_LIMITS_RAD[joint]:.4f}",
        )
    return q0


def _explicit_joints(values: list[list[float]], n: int) -> np.ndarray:
    rows = [len(row) for row in values]
    if any(r != N_JOINTS for r in rows):
        bad = next(i for i, r in enumerate(rows) if r != N_JOINTS)
        raise ConfigError(
            f"arms.initial_joints.values[{bad}]", values[bad], "expected 7 joint angles (rad)"
        )
    if len(values) == 1:
        return np.tile(np.asarray(values[0], float), (n, 1))
    if len(values) != n:
        raise ConfigError(
            "arms.initial_joints.values",
            f"{len(values)} rows",
            f"expected 1 row (all arms) or arms.count = {n} rows",
        )
    return np.asarray(values, float)


def _check_topology(s: Scenario) -> list[str]:
    from iiwa_coop.topology import check_graph

    warnings: list[str] = []
    entries = [("topology", s.topology)] + [
        (f"topology.switches[{k}]", sw) for k, sw in enumerate(s.topology.switches)
    ]
    for key, entry in entries:
        if (entry.edges is None) == (entry.graph is None):
            raise ConfigError(key, "edges and graph", "expected exactly one of edges or graph")
        edges = topology_edges(s, entry)
        warnings += check_graph(s.arms.count, edges, entry.leaders, key)
    previous = 0.0
    for k, sw in enumerate(s.topology.switches):
        if not previous < sw.at < s.duration:
            raise ConfigError(
                f"topology.switches[{k}].at",
                sw.at,
                f"expected increasing switch times inside the run ({previous}, {s.duration})",
            )
        previous = sw.at
    warnings += _gain_warnings(s)
    return warnings


def topology_edges(s: Scenario, entry: Topology | Switch) -> list[tuple[int, int]]:
    """1-based edge list of a topology entry: explicit, or a named generator."""
    from iiwa_coop.topology import named_graph_edges

    if entry.edges is not None:
        return [(int(a), int(b)) for a, b in entry.edges]
    probability = s.topology.edge_probability
    return named_graph_edges(entry.graph, s.arms.count, seed=s.seed, edge_probability=probability)


def _gain_warnings(s: Scenario) -> list[str]:
    from iiwa_coop.topology import Topology as Graph

    warnings = []
    for label, entry in [("topology", s.topology)] + [
        (f"topology.switches[{k}]", sw) for k, sw in enumerate(s.topology.switches)
    ]:
        graph = Graph.from_config(s.arms.count, topology_edges(s, entry), entry.leaders)
        ok, message = graph.gain_condition(s.observer.k1, s.observer.k2)
        if not ok:
            warnings.append(f"{label}: {message}")
    return warnings


def _check_trajectory(s: Scenario) -> list[str]:
    if s.trajectory.type == "line" and not np.any(s.trajectory.direction):
        raise ConfigError(
            "trajectory.direction", s.trajectory.direction, "expected a nonzero vector"
        )
    return []


def _check_output(s: Scenario) -> None:
    target = Path(s.output.dir)
    probe = target
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise ConfigError("output.dir", s.output.dir, "expected a folder this user can write")


def scenario_to_yaml(s: Scenario) -> str:
    """The resolved scenario, as it ran, in the file format."""
    return yaml.safe_dump(s.model_dump(mode="json"), sort_keys=False)
