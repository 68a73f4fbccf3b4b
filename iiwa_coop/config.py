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

from iiwa_coop.arm import (
    ARM_DOF,
    HARDWARE_JOINT_LIMITS_RAD,
    HARDWARE_JOINT_SPEEDS_RAD_S,
    flange_jacobians,
)
from iiwa_coop.errors import ConfigError
from iiwa_coop.faults import FAULT_MODELS, Fault, check_faults

MAX_ARMS = 200
MIN_PAYLOAD_MASS_KG = 1e-6  # lighter payloads give MuJoCo a degenerate inertia


class _Loader(yaml.SafeLoader):
    """YAML 1.1 as PyYAML reads it, except that ``1e-5`` (no dot) is a number, as in YAML 1.2."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$"),
    list("-+0123456789."),
)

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
    mass: Annotated[float, Field(ge=MIN_PAYLOAD_MASS_KG, allow_inf_nan=False)] = 2.0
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
    ``eps``: the RNN's time constant (16); ``rnn_step``: a cap on its exact integration step (s)."""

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
    faults: list[Fault] = []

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
        raw = yaml.load(file.read_text(), Loader=_Loader)
    except yaml.YAMLError as err:
        raise _yaml_error(str(path), err) from None
    except UnicodeDecodeError as err:
        raise ConfigError(
            "scenario", str(path), f"expected a UTF-8 text file ({err.reason})"
        ) from None
    if not isinstance(raw, dict):
        raise ConfigError("scenario", raw, "expected a YAML mapping of keys to values")
    return raw


def _yaml_error(path: str, err: yaml.YAMLError) -> ConfigError:
    mark, context = getattr(err, "problem_mark", None), getattr(err, "context_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown line"
    problem = getattr(err, "problem", None) or str(err).splitlines()[0]
    valid = "expected valid YAML"
    if context is not None and getattr(err, "context", None):
        valid += f" ({err.context} that starts at line {context.line + 1})"
    return ConfigError(f"{path} {where}", problem, valid)


def apply_override(raw: dict[str, Any], item: str) -> None:
    """Apply one ``--set a.b=c`` override in place; ``c`` is parsed as YAML."""
    key, sep, text = item.partition("=")
    if not sep or not key:
        raise ConfigError("--set", item, "expected KEY=VALUE, e.g. controller.k=20")
    try:
        value = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError:
        raise ConfigError(f"--set {key}", text, "expected a YAML value") from None
    parts = key.split(".")
    node = raw
    for depth, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            where = ".".join(parts[: depth + 1])
            raise ConfigError(f"--set {key}", item, f"{where} is not a section")
        node = child
    node[parts[-1]] = value


def parse_scenario(raw: dict[str, Any]) -> tuple[Scenario, list[str]]:
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as err:
        raise _first_error(err, raw) from None
    return scenario, check_scenario(scenario)


_TAGGED = {
    "trajectory": {"circle": Circle, "rhodonea": Rhodonea, "line": Line},
    "faults": FAULT_MODELS,
}


def _tags_after(parts: list[str]) -> dict[str, type[BaseModel]]:
    """The discriminated union's models, if ``parts`` ends at a union-typed value."""
    if not parts:
        return {}
    return _TAGGED.get(re.sub(r"\[\d+\]$", "", parts[-1]), {})


def _key_of(loc: tuple) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts[-1] += f"[{item}]"
        elif item in _tags_after(parts):
            continue  # the discriminated union's tag is not a key of the file
        else:
            parts.append(str(item))
    return ".".join(parts)


def _section_fields(loc: tuple) -> list[str]:
    """The valid keys (as written in the file) of the section that holds ``loc``'s last key."""
    model: Any = Scenario
    names: list[str] = []
    for item in loc[:-1]:
        if isinstance(item, int):
            names[-1] += f"[{item}]"
            continue
        tagged = _tags_after(names)
        if item in tagged:
            model = tagged[item]
            continue
        names.append(str(item))
        if _tags_after(names):
            continue
        field = model.model_fields.get(str(item))
        if field is None:
            return []
        model = _model_in(field.annotation)
    if model is None:
        return []
    return [f.alias or name for name, f in model.model_fields.items()]


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _first_error(err: ValidationError, raw: dict[str, Any]) -> ConfigError:
    errors = err.errors()
    # A misspelt key also makes its correct spelling missing: report the misspelling.
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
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
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        tags = ", ".join(_tags_after(key.split(".")))
        value = first["input"].get("type") if isinstance(first["input"], dict) else None
        return ConfigError(key + ".type", value, f"expected one of {tags}")
    return ConfigError(key, first["input"], _describe(first))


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
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return "expected a section (a mapping of keys to values)"
    if kind == "list_type":
        return "expected a list"
    return "expected " + error["msg"].removeprefix("Input should be ").removeprefix("Value ")


def check_scenario(s: Scenario) -> list[str]:
    """Checks across keys. Raises ConfigError on the first error; returns warnings."""
    warnings: list[str] = []
    _check_timing(s)
    warnings += _check_bounds(s)
    q0 = initial_joints_rad(s)
    warnings += _check_topology(s)
    warnings += check_faults(s)
    _check_trajectory(s, q0)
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


def _check_bounds(s: Scenario) -> list[str]:
    """min < max for both bounds; a warning where they go beyond the iiwa's hardware."""
    warnings = []
    for key, (lo, hi), hardware, what in (
        ("arms.joint_limits", s.arms.joint_limits, HARDWARE_JOINT_LIMITS_RAD, "range"),
        ("arms.velocity_limits", s.arms.velocity_limits, HARDWARE_JOINT_SPEEDS_RAD_S, "top speed"),
    ):
        if lo >= hi:
            raise ConfigError(key, [lo, hi], "expected [min, max] with min < max")
        beyond = np.flatnonzero((lo < -hardware) | (hi > hardware))
        if beyond.size:
            limits = ", ".join(f"{hardware[j]:.3f}" for j in beyond)
            warnings.append(
                f"{key}: [{lo}, {hi}] goes beyond the iiwa's hardware {what} on joints "
                f"{(beyond + 1).tolist()} (+-{limits})"
            )
    return warnings


def initial_joints_rad(s: Scenario) -> np.ndarray:
    """The (N, 7) initial joint angles: explicit values, or ``mean + std * randn`` drawn
    from the scenario seed (the paper's ``0.1 * randn(70, 1) + 1``). Checked against the
    scenario's joint bounds and the hardware range."""
    n = s.arms.count
    init = s.arms.initial_joints
    if init.values is None:
        rng = np.random.default_rng(s.seed)
        q0 = init.mean + init.std * rng.standard_normal((n, ARM_DOF))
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
    if any(r != ARM_DOF for r in rows):
        bad = next(i for i, r in enumerate(rows) if r != ARM_DOF)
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
        edges = entry.edges if entry.edges is not None else topology_edges(s, entry)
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


def _check_trajectory(s: Scenario, q0: np.ndarray) -> None:
    """The path's peak speed must be reachable by every arm at its initial joints in every
    direction, inside the joint-speed bounds (12c); later in the run it is counted instead
    (``infeasible_steps``), as it depends on where the arms go."""
    from iiwa_coop.build import build_trajectory
    from iiwa_coop.qp import velocity_bounds
    from iiwa_coop.trajectory import max_speed_m_s

    if s.trajectory.type == "line" and not np.any(s.trajectory.direction):
        raise ConfigError(
            "trajectory.direction", s.trajectory.direction, "expected a nonzero vector"
        )
    if s.controller.method == "hold":
        return
    peak = max_speed_m_s(build_trajectory(s), s.duration)
    lo, hi = velocity_bounds(q0, *s.arms.joint_limits, *s.arms.velocity_limits, s.controller.alpha)
    jac = flange_jacobians(q0)
    reach = [worst_direction_speed_m_s(jac[i], lo[i], hi[i]) for i in range(len(q0))]
    arm = int(np.argmin(reach))
    if peak > reach[arm]:
        raise ConfigError(
            "trajectory (peak speed, m/s)",
            round(peak, 6),
            f"expected <= {reach[arm]:.6g} m/s, the speed arm {arm + 1} can reach in its worst "
            f"direction at its initial joints inside arms.velocity_limits "
            f"{s.arms.velocity_limits} and the escape bounds (12c, controller.alpha = "
            f"{s.controller.alpha:g}); slow the trajectory or widen arms.velocity_limits",
        )


def worst_direction_speed_m_s(jac: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The largest speed s such that every task velocity v with |v| <= s is J x for some
    lo <= x <= hi: the distance from 0 to the boundary of the zonotope {J x}.

    That distance is the least support h(n) = sum_k max(n.J_k lo_k, n.J_k hi_k) over the
    zonotope's facet normals, which in 3-D are the unit cross products +-(J_a x J_b) of
    pairs of columns. 0 when the zonotope is flat (J loses rank) or 0 is not inside it.
    """
    cols = np.asarray(jac, float).T
    a, b = np.triu_indices(len(cols), k=1)
    normals = np.cross(cols[a], cols[b])
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-12 * max(float(length.max()), 1e-300)
    if not keep.any():
        return 0.0
    proj = (normals[keep] / length[keep, None]) @ cols.T
    up = np.maximum(proj * lo, proj * hi).sum(axis=1)
    down = np.maximum(-proj * lo, -proj * hi).sum(axis=1)
    return max(0.0, float(min(up.min(), down.min())))


def _check_output(s: Scenario) -> None:
    target = Path(s.output.dir)
    probe = target
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise ConfigError("output.dir", s.output.dir, "expected a folder this user can write")


def scenario_to_yaml(s: Scenario) -> str:
    """The resolved scenario, as it ran, in the file format."""
    return yaml.safe_dump(s.model_dump(mode="json", by_alias=True), sort_keys=False)
