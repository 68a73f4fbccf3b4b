"""Sweep files: the schema, the expansion into runs, and the checks made before anything runs.

A sweep file names a base scenario (a path relative to the sweep file) and what varies::

    name: seeds200
    base: ../scenarios/circle10.yaml
    set: {mode: kinematic, output.video: false}      # applied to every run
    grid: {controller.k: [0, 10]}                    # cartesian product of the lists
    samples: [{arms.count: 2, topology.leaders: [1]}, ...]   # explicit override sets
    random: {n: 20, seed: 0, keys: {controller.k: {uniform: [0, 40]}}}
    seeds: 200                                       # seeds 0..199, or a list [3, 5, 8]
    success: {tracking_error_max_m: {le: 1.0e-4}, status: completed}
    keep: summary                                    # summary | timeseries | all
    metrics: [tracking_error_max_m, stretch_max_m]   # what the report plots

The runs are every grid point x every sample x every random draw x every seed (a missing
section contributes one empty set of overrides). Every key is a scenario key path as
``--set`` takes it, checked against the scenario schema; ``faults.<type>.<key>`` (e.g.
``faults.packet_loss.probability``) sets that key of the base's first fault of that type,
adding one if there is none, and a value of 0 for ``probability``, ``steps`` or ``std``
leaves that fault out (no loss, no delay, no noise). Each run is then the base scenario
with ``--set`` overrides, exactly as ``iiwa-coop run BASE --set ...`` would run it.
"""

from __future__ import annotations

import copy
import difflib
import itertools
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, get_origin

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from iiwa_coop.arms.plugins import allow_plugins
from iiwa_coop.config import Scenario, apply_override, parse_scenario, read_yaml
from iiwa_coop.config.schema import FAULT_MODELS
from iiwa_coop.errors import ConfigError

# Every key of summary.json (iiwa_coop.results.metrics.summarize); a test holds this to real runs.
SUMMARY_METRICS = (
    "scenario", "status", "mode", "method", "arms", "seed", "duration_s", "simulated_s",
    "steps", "settle_time_s", "metrics_window_s", "tracking_error_max_m", "tracking_error_final_m",
    "formation_error_max_m", "joint_angle_excess_max_rad", "joint_velocity_excess_max_rad_s",
    "observer_error_max", "equality_residual_max", "infeasible_steps", "infeasible_s_per_arm",
    "lambda_abs_max", "rnn_step_cap_periods", "orientation_error_max_rad",
    "orientation_formation_error_max_rad",
    "stretch_max_m", "payload_orientation_error_max_rad",
    "weld_violation_max_m", "weld_force_max_n", "weld_force_static_n", "payload_weight_n",
    "weld_torque_max_nm", "weld_torque_static_nm", "internal_force_max_n",
    "internal_torque_max_nm",
    "payload_tracking_error_max_m", "joint_velocity_measured_excess_max_rad_s",
    "arm_clearance_min_m", "arm_clearance_min_at", "arm_payload_clearance_min_m",
    "arm_payload_clearance_min_at", "arm_pedestal_clearance_min_m",
    "arm_pedestal_clearance_min_at", "penetration_s", "contact_force_max_n",
    "mujoco_warnings", "wall_time_s", "startup_s", "realtime_factor", "plots_s", "video_s",
    "total_s", "message",
)  # fmt: skip
TIMING_METRICS = ("wall_time_s", "startup_s", "realtime_factor", "plots_s", "video_s", "total_s")
# Derived in the report from summary metrics: wall ms per control period per arm.
DERIVED_METRICS = ("period_cost_per_arm_ms",)
DEFAULT_METRICS = ("tracking_error_max_m", "stretch_max_m", "weld_force_max_n", "infeasible_steps")
COMPARISONS = {
    "le": lambda a, b: a <= b,
    "lt": lambda a, b: a < b,
    "ge": lambda a, b: a >= b,
    "gt": lambda a, b: a > b,
    "eq": lambda a, b: a == b,
}
_FAULT_OFF_KEYS = ("probability", "steps", "std")  # a swept 0 here means: no such fault

# Wall seconds per simulated second per arm on one core, and the fixed cost of a run on a
# warm worker (scene build), measured on the 2-core development machine (circle10, 2 s).
COST_S_PER_ARM_S = {"kinematic": 0.012, "physics": 0.030}
COST_S_PER_RUN = 0.15
# What controller.avoidance adds per simulated second per arm (its geometric sensing and
# rows), and the reachable start's search per arm: circle10 kinematic over 200 seeds
# (sweeps/clearance200.yaml), medians of 4.19 s against 0.51 s simulating 10 s with ten
# arms; a whole run without avoidance took 2.6 s, 1.35 s before the search was counted.
COST_S_PER_ARM_S_AVOIDANCE = 0.037
COST_S_PER_ARM_REACHABLE_START = 0.12
MAX_RUNS = 100_000  # runs in one sweep (grid x samples x random.n x seeds)
MAX_DRAW = 2.0**62  # a random draw's bounds are smaller than this (numpy's int64 range)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


Overrides = dict[str, Any]


class Draw(_Strict):
    """One key of a random search: a uniform, log-uniform or integer range, or a choice."""

    uniform: Annotated[list[float], Field(min_length=2, max_length=2)] | None = None
    log_uniform: Annotated[list[float], Field(min_length=2, max_length=2)] | None = None
    integers: Annotated[list[int], Field(min_length=2, max_length=2)] | None = None
    choice: Annotated[list[Any], Field(min_length=1)] | None = None


class RandomSearch(_Strict):
    n: Annotated[int, Field(ge=1)]
    seed: Annotated[int, Field(ge=0)] = 0
    keys: Annotated[dict[str, Draw], Field(min_length=1)]


class SweepFile(_Strict):
    """A sweep file's keys, checked (docs/sweeps.md)."""

    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")]
    base: str
    set: Overrides = {}
    grid: Overrides = {}
    samples: list[Overrides] | None = None
    random: RandomSearch | None = None
    seeds: Annotated[int, Field(ge=1)] | list[Annotated[int, Field(ge=0)]] | None = None
    success: dict[str, Any] = {}
    keep: Literal["summary", "timeseries", "all"] = "summary"
    metrics: list[str] = list(DEFAULT_METRICS)


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its id, the values it varies (as the sweep file writes them) and
    the ``--set`` overrides of the base scenario that make it, in order."""

    id: str
    point: Overrides
    seed: int | None
    overrides: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "point": self.point, "seed": self.seed, "set": list(self.overrides)}


@dataclass
class Sweep:
    """A checked sweep file: the base scenario (its raw mapping, so that a remote worker
    needs no file), the varied keys, and every run."""

    spec: SweepFile
    base_path: Path
    base_raw: dict[str, Any]
    runs: list[Run]
    varied_keys: list[str]
    warnings: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.spec.name

    def success(self, result: dict[str, Any]) -> bool:
        """Whether a results line meets every success criterion (a missing metric fails)."""
        return all(_meets(result.get(key), want) for key, want in self.spec.success.items())


def load_sweep(path: str | os.PathLike, extra_set: Sequence[str] = ()) -> Sweep:
    """Read, check and expand a sweep file; ``extra_set``: ``--set`` items from the command
    line, added to the file's ``set``. Raises ConfigError (one line) on the first problem."""
    raw = _read_sweep_yaml(path)
    for item in extra_set:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError("--set", item, "expected KEY=VALUE, e.g. controller.k=20")
        scratch: dict[str, Any] = {}
        apply_override(scratch, f"value={text}")  # parsed as --set parses it for `run`
        raw.setdefault("set", {})[key] = scratch["value"]
    spec = _parse(raw)
    if "\0" in spec.base:
        raise ConfigError("base", spec.base, "expected a scenario file path without a null byte")
    base_path = (Path(path).resolve().parent / spec.base).resolve()
    if not base_path.is_file():
        raise ConfigError("base", spec.base, f"expected a scenario file (looked for {base_path})")
    allow_plugins(folders=[Path(path).parent, base_path.parent])
    return expand(spec, base_path, read_yaml(base_path))


def _read_sweep_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """The sweep file, read as scenario files are (``1e-5`` is a number)."""
    if not Path(path).is_file():
        raise ConfigError("sweep", str(path), "expected an existing sweep YAML file")
    try:
        return read_yaml(path)
    except ConfigError as err:
        key = "sweep" if err.key == "scenario" else err.key
        raise ConfigError(key, err.value, err.valid) from None


_VALID = {  # where pydantic's message would name a union's inner types
    "seeds": "expected a count >= 1 or a list of seeds >= 0",
    "samples": "expected a list of override mappings",
}


def _parse(raw: dict[str, Any]) -> SweepFile:
    try:
        return SweepFile.model_validate(raw)
    except ValidationError as err:
        first = err.errors()[0]
        key = ".".join(str(part) for part in first["loc"]) or "sweep"
        if first["type"] == "extra_forbidden":
            valid = ", ".join(SweepFile.model_fields)
            raise ConfigError(key, first["input"], f"unknown key; valid keys: {valid}") from None
        if first["type"] == "missing":
            raise ConfigError(key, None, "this key is required") from None
        top = str(first["loc"][0])
        if top in _VALID:
            raise ConfigError(top, raw[top], _VALID[top]) from None
        message = first["msg"].removeprefix("Input should be ").removeprefix("Value ")
        raise ConfigError(key, first["input"], f"expected {message}") from None


def expand(spec: SweepFile, base_path: Path, base_raw: dict[str, Any]) -> Sweep:
    """Check every key path and value, then list the runs (grid x samples x random x seeds)."""
    for key, value in spec.set.items():
        check_key_path("set", key, value)
    _check_run_count(spec)
    points = _grid_points(spec) if spec.grid else [{}]
    samples = _samples(spec) if spec.samples is not None else [{}]
    draws = _random_draws(spec.random) if spec.random is not None else [{}]
    _check_success(spec)
    _check_metrics(spec)
    combos = [a | b | c for a, b, c in itertools.product(points, samples, draws)]
    seeds: list[int | None]
    if spec.seeds is None:
        seeds = [None]
    elif isinstance(spec.seeds, int):
        seeds = list(range(spec.seeds))
    else:
        if not spec.seeds:
            raise ConfigError("seeds", [], "expected a count >= 1 or a non-empty list of seeds")
        seeds = list(dict.fromkeys(spec.seeds))
    if "seed" in {k for combo in combos for k in combo} and spec.seeds is not None:
        raise ConfigError("seeds", spec.seeds, "expected no seeds: the grid already varies seed")
    fixed = _fault_base(spec, base_raw)
    runs: list[Run] = []
    for combo, seed in itertools.product(combos, seeds):
        overrides = _to_overrides(spec.set, fixed) + _to_overrides(combo, fixed, spec.set)
        if seed is not None:
            overrides.append(f"seed={seed}")
        runs.append(Run(f"{len(runs):04d}", combo, seed, tuple(overrides)))
    varied = [key for key in dict.fromkeys(k for combo in combos for k in combo)]
    sweep = Sweep(spec, base_path, base_raw, runs, varied)
    sweep.warnings = _check_values(sweep, runs[:: len(seeds)])
    return sweep


def _check_run_count(spec: SweepFile) -> None:
    """The number of runs, counted before any is listed: at most MAX_RUNS, else a
    ConfigError naming the largest factor (``grid``, ``samples``, ``random.n``, ``seeds``)."""
    for key, values in spec.grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid.{key}", values, "expected a non-empty list of values")
    seeds = spec.seeds if isinstance(spec.seeds, int) else len(set(spec.seeds or [0]))
    factors = {
        "grid": math.prod(len(values) for values in spec.grid.values()),
        "samples": len(spec.samples or [None]),
        "random.n": spec.random.n if spec.random is not None else 1,
        "seeds": seeds,
    }
    total = math.prod(factors.values())
    if total > MAX_RUNS:
        key = max(factors, key=lambda name: factors[name])
        value = (
            " x ".join(str(len(v)) for v in spec.grid.values()) if key == "grid" else factors[key]
        )
        product = " x ".join(f"{factors[name]} ({name})" for name in factors if factors[name] > 1)
        raise ConfigError(
            key, value, f"expected a sweep of at most {MAX_RUNS} runs; this one has {product} "
            f"= {total:.3g}",
        )  # fmt: skip


def _grid_points(spec: SweepFile) -> list[Overrides]:
    for key, values in spec.grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid.{key}", values, "expected a non-empty list of values")
        check_key_path("grid", key, values[0])
    keys = list(spec.grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*spec.grid.values())]


def _samples(spec: SweepFile) -> list[Overrides]:
    assert spec.samples is not None
    if not spec.samples:
        raise ConfigError("samples", [], "expected a non-empty list of override mappings")
    for index, sample in enumerate(spec.samples):
        for key, value in sample.items():
            check_key_path(f"samples[{index}]", key, value)
    return [dict(sample) for sample in spec.samples]


def _random_draws(search: RandomSearch) -> list[Overrides]:
    """``n`` draws of every key, from one generator seeded with ``random.seed``."""
    rng = np.random.default_rng(search.seed)
    for key, draw in search.keys.items():
        ways = [name for name in Draw.model_fields if getattr(draw, name) is not None]
        if len(ways) != 1:
            raise ConfigError(
                f"random.keys.{key}", draw.model_dump(exclude_none=True),
                "expected exactly one of uniform, log_uniform, integers, choice",
            )  # fmt: skip
        lo_hi = draw.uniform or draw.log_uniform or draw.integers
        if lo_hi is not None and not all(abs(x) < MAX_DRAW for x in lo_hi):  # no inf or nan
            valid = f"expected finite bounds, of magnitude below {MAX_DRAW:g}"
            raise ConfigError(f"random.keys.{key}", lo_hi, valid)
        if lo_hi is not None and not lo_hi[0] <= lo_hi[1]:
            raise ConfigError(f"random.keys.{key}", lo_hi, "expected [low, high] with low <= high")
        if draw.log_uniform is not None and draw.log_uniform[0] <= 0:
            raise ConfigError(f"random.keys.{key}", lo_hi, "expected a range of positive numbers")
        check_key_path("random.keys", key, None)
    draws = []
    for _ in range(search.n):
        draws.append({key: _draw(rng, draw) for key, draw in search.keys.items()})
    return draws


def _draw(rng: np.random.Generator, draw: Draw) -> Any:
    if draw.uniform is not None:
        low, high = draw.uniform
        return float(rng.uniform(low, high))
    if draw.log_uniform is not None:
        lo, hi = np.log(draw.log_uniform)
        return float(np.exp(rng.uniform(lo, hi)))
    if draw.integers is not None:
        return int(rng.integers(draw.integers[0], draw.integers[1], endpoint=True))
    assert draw.choice is not None
    return draw.choice[int(rng.integers(len(draw.choice)))]


def check_key_path(section: str, path: str, value: Any) -> None:
    """``path`` names a key of the scenario schema (or ``faults.<type>.<key>``)."""
    parts = path.split(".")
    where = f"{section}.{path}" if section else path
    if parts[0] == "faults" and len(parts) > 1:
        _check_fault_path(where, parts, value)
        return
    models: list[type[BaseModel]] = [Scenario]
    for depth, part in enumerate(parts):
        names = {f.alias or name: f for m in models for name, f in m.model_fields.items()}
        if part not in names:
            close = difflib.get_close_matches(part, list(names), n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            keys = ", ".join(names)
            raise ConfigError(where, value, f"unknown key; {hint}valid keys: {keys}")
        if depth < len(parts) - 1:
            if get_origin(names[part].annotation) is dict:  # controller.params: free keys
                return  # that the plug-in's constructor checks
            models = _models_in(names[part].annotation)
            if not models:
                section_path = ".".join(parts[: depth + 1])
                raise ConfigError(where, value, f"{section_path} is not a section")


def _check_fault_path(where: str, parts: list[str], value: Any) -> None:
    if len(parts) != 3 or parts[1] not in FAULT_MODELS:
        valid = ", ".join(f"faults.{kind}.<key>" for kind in FAULT_MODELS)
        raise ConfigError(where, value, f"unknown key; expected one of {valid}")
    model = FAULT_MODELS[parts[1]]
    keys = [f.alias or name for name, f in model.model_fields.items() if name != "type"]
    if parts[2] not in keys:
        raise ConfigError(where, value, f"unknown key; valid keys: {', '.join(keys)}")


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The sections an annotation may hold (several for a tagged union; none for a list)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    if getattr(annotation, "__origin__", None) in (list, dict):
        return []
    return [m for arg in getattr(annotation, "__args__", ()) for m in _models_in(arg)]


def _check_success(spec: SweepFile) -> None:
    for key, want in spec.success.items():
        if key not in SUMMARY_METRICS:
            close = difflib.get_close_matches(key, SUMMARY_METRICS, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ConfigError(f"success.{key}", want, f"unknown metric; {hint}see summary.json")
        if isinstance(want, dict):
            bad = set(want) - set(COMPARISONS)
            if bad or not want or not all(_is_number(v) for v in want.values()):
                raise ConfigError(
                    f"success.{key}", want, f"expected {{op: number}} with op one of "
                    f"{', '.join(COMPARISONS)}, or a value the metric must equal",
                )  # fmt: skip


def _check_metrics(spec: SweepFile) -> None:
    if not spec.metrics:
        raise ConfigError("metrics", [], "expected a non-empty list of metrics to plot")
    for key in spec.metrics:
        if key not in SUMMARY_METRICS + DERIVED_METRICS:
            close = difflib.get_close_matches(key, SUMMARY_METRICS + DERIVED_METRICS, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ConfigError("metrics", key, f"unknown metric; {hint}see summary.json")


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _meets(value: Any, want: Any) -> bool:
    if not isinstance(want, dict):
        return value == want
    if not _is_number(value) or (isinstance(value, float) and math.isnan(value)):
        return False
    return all(COMPARISONS[op](value, bound) for op, bound in want.items())


def _fault_base(spec: SweepFile, base_raw: dict[str, Any]) -> list[Any]:
    """The base's faults list after the plain ``set`` overrides (the sugar builds on it)."""
    raw = copy.deepcopy(base_raw)
    for key, value in spec.set.items():
        if not _is_fault_key(key):
            apply_override(raw, f"{key}={format_value(value)}")
    faults = raw.get("faults", [])
    return faults if isinstance(faults, list) else []


def _is_fault_key(key: str) -> bool:
    return key.startswith("faults.")


def _to_overrides(
    values: Overrides, base_faults: list[Any], under: Overrides | None = None
) -> list[str]:
    """``key=value`` items for ``--set``; the ``faults.<type>.<key>`` ones become one
    ``faults=[...]`` item built on the base's faults (and those of ``under``)."""
    out = [f"{k}={format_value(v)}" for k, v in values.items() if not _is_fault_key(k)]
    fault_keys = {k: v for k, v in (under or {}).items() if _is_fault_key(k)}
    fault_keys |= {k: v for k, v in values.items() if _is_fault_key(k)}
    if any(_is_fault_key(k) for k in values):
        out.append(f"faults={format_value(_faults_with(base_faults, fault_keys))}")
    return out


def _faults_with(base: list[Any], values: Overrides) -> list[Any]:
    faults = copy.deepcopy(base)
    off: set[int] = set()
    for key, value in values.items():
        _, kind, name = key.split(".")
        index = next(
            (i for i, f in enumerate(faults) if isinstance(f, dict) and f.get("type") == kind),
            None,
        )
        if index is None:
            faults.append({"type": kind})
            index = len(faults) - 1
        faults[index][name] = value
        if name in _FAULT_OFF_KEYS and value == 0:
            off.add(index)
    return [f for i, f in enumerate(faults) if i not in off]


def format_value(value: Any) -> str:
    """A value as ``--set`` reads it back (YAML flow style, one line)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=math.inf, sort_keys=False)
    text = text.strip()
    text = text.removesuffix("...").strip()
    try:
        same = yaml.safe_load(text) == value
    except yaml.YAMLError:
        same = False
    return text if same else json.dumps(value)


# Checks of the initial joints (drawn from the seed) and what depends on them.
_SEED_DEPENDENT = ("arms.initial_joints (arm", "trajectory (peak speed")


def _check_values(sweep: Sweep, firsts: list[Run]) -> list[str]:
    """Parse every distinct set of overrides (at the first seed) with the scenario schema,
    so that a bad value stops the sweep before anything runs. Seed-dependent checks (the
    initial joints inside their bounds, the path's speed reachable from them) are left to
    the runs when there are several seeds: each run records its own as ``invalid``."""
    warnings: list[list[str]] = []
    for run in firsts:
        try:
            _, found = scenario_of(sweep.base_raw, run.overrides)
        except ConfigError as err:
            if err.key.startswith(_SEED_DEPENDENT) and len(firsts) < len(sweep.runs):
                continue  # depends on the seed: recorded as that run's result (invalid)
            where = ", ".join(f"{k}={format_value(v)}" for k, v in run.point.items())
            key = f"{err.key} (run {run.id}: {where or 'base'})"
            raise ConfigError(key, err.value, err.valid) from None
        warnings.append(found)
    return aggregate_warnings(warnings)


_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w])")


def aggregate_warnings(per_point: list[list[str]]) -> list[str]:
    """The warnings of many sweep points, one line per kind: lines that differ only in their
    numbers are one line, ``76 of 5000 points: ...``, each number that varies shown as its
    range ``lo..hi``; a line every point gives, once, as it is."""
    groups: dict[str, list[list[float]]] = {}
    lines: dict[str, set[str]] = {}
    for found in per_point:
        for line in dict.fromkeys(found):
            template = _NUMBER.sub("#", line)
            groups.setdefault(template, []).append([float(x) for x in _NUMBER.findall(line)])
            lines.setdefault(template, set()).add(line)
    out = []
    for template, numbers in groups.items():
        if len(lines[template]) == 1:
            out.append(next(iter(lines[template])))
            continue
        pieces = template.split("#")
        shown = [_span([row[k] for row in numbers]) for k in range(len(pieces) - 1)]
        text = "".join(p + v for p, v in zip(pieces, [*shown, ""], strict=True))
        out.append(f"{len(numbers)} of {len(per_point)} points: {text}")
    return out


def _span(values: list[float]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:g}" if lo == hi else f"{lo:g}..{hi:g}"


def scenario_of(
    base_raw: dict[str, Any], overrides: tuple[str, ...] | list[str]
) -> tuple[Scenario, list[str]]:
    """The scenario (and warnings) of the base mapping with ``--set`` overrides, exactly as
    :func:`iiwa_coop.config.load_scenario` reads a file with them."""
    raw = copy.deepcopy(base_raw)
    for item in overrides:
        apply_override(raw, item)
    return parse_scenario(raw)


def estimate_cost_s(sweep: Sweep) -> float:
    """Estimated one-core seconds of the whole sweep (COST_S_PER_* above)."""
    total = 0.0
    for run in sweep.runs:
        raw = copy.deepcopy(sweep.base_raw)
        for item in run.overrides:
            apply_override(raw, item)
        duration = float(raw.get("duration", 10.0))
        arms = int(raw.get("arms", {}).get("count", 1))
        mode = raw.get("mode", "physics")
        per_arm_s = COST_S_PER_ARM_S.get(mode, 0.03)
        if _nested(raw, "controller", "avoidance") is not None:
            per_arm_s += COST_S_PER_ARM_S_AVOIDANCE
        total += COST_S_PER_RUN + duration * arms * per_arm_s
        if _nested(raw, "arms", "initial_joints", "reachable") is True:
            total += arms * COST_S_PER_ARM_REACHABLE_START
    return total


def _nested(raw: dict[str, Any], *keys: str) -> Any:
    """``raw[k1][k2]...``, None where a level is missing or is no mapping."""
    value: Any = raw
    for key in keys:
        if not isinstance(value, dict):
            return None
        value = value.get(key)
    return value


def describe(sweep: Sweep) -> str:
    """What the sweep runs, in one line."""
    spec = sweep.spec
    parts = []
    if spec.grid:
        parts.append(" x ".join(str(len(v)) for v in spec.grid.values()) + " grid")
    if spec.samples:
        parts.append(f"{len(spec.samples)} samples")
    if spec.random:
        parts.append(f"{spec.random.n} random draws")
    seeds = len({run.seed for run in sweep.runs})
    if spec.seeds is not None:
        parts.append(f"{seeds} seeds")
    return f"{len(sweep.runs)} runs ({' x '.join(parts) or 'the base scenario'})"
