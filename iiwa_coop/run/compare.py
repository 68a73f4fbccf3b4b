"""Run several controllers on one scenario and compare them (the paper's Sec. V-B, Fig. 3).

Every method runs on the same scenario, seed, scene and initial state; only
``controller.method`` changes (and with ``--tasks``, ``controller.task``: every method with
each task, e.g. position-only against pose control on the same rigid grasps). The comparison
folder holds:

- ``compare.csv``: one row per method, one column per ``summary.json`` key;
- ``compare.md``: the same numbers as a markdown table (metrics down, methods across);
- ``summary.json``: ``{method: summary}``; ``scenario.yaml``: the scenario as it ran;
- ``fig3_tracking_error.png``: the paper's Fig. 3, the tracking error per axis x, y and z
  for every method on one time axis, normalised by the path's extent along each axis that
  moves and in metres along an axis that does not (see :func:`normalised_axis_error`);
- ``tracking_error.png``: ``max_i |d_i(t) - d_0(t)|`` over time, log scale, every method;
- ``internal_wrench.png`` (physics mode): the largest internal force (and, rigid grasps,
  torque) over the arms, over time, log scale, every method: how hard each controller makes
  the arms squeeze and twist the payload (:mod:`iiwa_coop.world.wrench`).

Both figures are drawn under the package's style and written as 150 dpi PNGs, plus a copy
in ``output.figure_format`` when set.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np
from matplotlib.figure import Figure

from iiwa_coop.arms.plugins import PLUGIN_PATTERN, is_plugin
from iiwa_coop.config import Method, Scenario, parse_scenario, scenario_to_yaml
from iiwa_coop.config.schema import ControllerSpec
from iiwa_coop.errors import ConfigError
from iiwa_coop.results import outputs
from iiwa_coop.results.metrics import displacement, flange_targets, summarize, tracking_error
from iiwa_coop.results.plots import figure_style, save_figure, set_log_scale
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.assemble import build_scene_checked
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import Scene

METHODS: tuple[str, ...] = get_args(Method)
TASKS: tuple[str, ...] = get_args(ControllerSpec.model_fields["task"].annotation)
DEFAULT_METHODS = "rnn,no_feedback,pinv,qp"
DEFAULT_OUT_DIR = Path("compare")
AXES = ("x", "y", "z")
FLAT_AXIS_REL = 1e-6  # an axis whose r_d range is below this fraction of the largest is flat


@dataclass
class CompareResult:
    """What :func:`compare_methods` ran and wrote. ``stopped`` is True if a run was
    interrupted (the methods after it were not run)."""

    scenario: Scenario
    folder: Path
    rollouts: dict[str, Rollout]
    metrics: dict[str, dict[str, Any]]
    table: str
    files: dict[str, Path]
    stopped: bool


def parse_methods(text: str) -> list[str]:
    """``"rnn,no_feedback"`` -> ``["rnn", "no_feedback"]``; each name once, in order. A name
    is a built-in method or a plug-in ``package.module:ClassName``."""
    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise ConfigError("--methods", text, f"expected one or more of {_VALID}")
    for name in names:
        if name not in METHODS and not PLUGIN_PATTERN.match(name):
            raise ConfigError("--methods", name, f"expected one of {_VALID}")
    return list(dict.fromkeys(names))


_VALID = f"{', '.join(METHODS)} or a plug-in 'package.module:ClassName'"


def with_method(scenario: Scenario, method: str, task: str | None = None) -> Scenario:
    """The same scenario with ``controller.method`` (and, if given, ``controller.task``)
    replaced (re-validated: a plug-in is loaded and made with ``controller.params``, which a
    built-in method is given none of)."""
    raw = scenario.model_dump(mode="json")
    raw["controller"]["method"] = method
    if task is not None:
        raw["controller"]["task"] = task
    if not is_plugin(method):
        raw["controller"]["params"] = {}
    return parse_scenario(raw)[0]


def parse_tasks(text: str) -> list[str]:
    """``"position,pose"`` -> ``["position", "pose"]``; each task once, in order."""
    names = list(dict.fromkeys(name.strip() for name in text.split(",") if name.strip()))
    if not names or any(name not in TASKS for name in names):
        bad = next((n for n in names if n not in TASKS), text)
        raise ConfigError("--tasks", bad, f"expected one or more of {', '.join(TASKS)}")
    return names


def task_variants(tasks: list[str] | None) -> list[str | None]:
    """The tasks to run each method with: ``tasks``, or [None] (the scenario's own)."""
    return list(tasks) if tasks else [None]


def variant_name(method: str, task: str | None) -> str:
    """A compared run's name: the method, and with several tasks ``method/task``."""
    return method if task is None else f"{method}/{task}"


def compare_methods(
    scenario: Scenario,
    methods: list[str],
    out_dir: str | Path,
    progress: Callable[[str, float, float], None] | None = None,
    scene: Scene | None = None,
    tasks: list[str] | None = None,
) -> CompareResult:
    """Run ``methods`` on ``scenario`` one after the other and write the comparison into
    ``out_dir`` (created if missing). With ``tasks`` (``controller.task`` values), every
    method runs with each, named ``method/task`` (:func:`variant_name`). ``progress(name,
    t_s, wall_s)`` is called during each run. A diverged run is kept and compared; an
    interrupted one stops the series. Every method is checked (a plug-in loaded) before the
    folder is made (ConfigError)."""
    scenarios = {
        variant_name(name, task): with_method(scenario, parse_methods(name)[0], task)
        for task in task_variants(tasks)
        for name in methods
    }
    folder = Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    outputs.write_text(folder / "scenario.yaml", scenario_to_yaml(scenario))
    scene = scene or build_scene_checked(scenario)
    rollouts: dict[str, Rollout] = {}
    stopped = False
    for name in scenarios:
        report = None if progress is None else _bind(progress, name)
        rollout = simulate(scenarios[name], scene=scene, progress=report)
        rollouts[name] = rollout
        if rollout.status == "interrupted":
            stopped = True
            break
    metrics = {name: summarize(r) for name, r in rollouts.items()}
    table = markdown_table(metrics)
    files = _write_outputs(folder, rollouts, metrics, table)
    return CompareResult(scenario, folder, rollouts, metrics, table, files, stopped)


def _bind(
    progress: Callable[[str, float, float], None], name: str
) -> Callable[[float, float], None]:
    return lambda t_s, wall_s: progress(name, t_s, wall_s)


def _write_outputs(
    folder: Path,
    rollouts: dict[str, Rollout],
    metrics: dict[str, dict[str, Any]],
    table: str,
) -> dict[str, Path]:
    files = {
        "csv": folder / "compare.csv",
        "table": folder / "compare.md",
        "summary": folder / "summary.json",
        "fig3": folder / "fig3_tracking_error.png",
        "tracking": folder / "tracking_error.png",
    }
    outputs.write_text(files["csv"], csv_text(metrics))
    outputs.write_text(files["table"], table + "\n")
    outputs.write_json(files["summary"], metrics)
    scenario = next(iter(rollouts.values())).scenario
    with figure_style():
        extra = scenario.output.figure_format
        save_figure(fig3_tracking_error(rollouts), files["fig3"], extra)
        save_figure(tracking_error_figure(rollouts), files["tracking"], extra)
        if any("internal_wrench" in r.series for r in rollouts.values()):
            files["internal"] = save_figure(
                internal_wrench_figure(rollouts), folder / "internal_wrench.png", extra
            )
    return files


def metric_keys(metrics: dict[str, dict[str, Any]]) -> list[str]:
    """Every key of every summary, in first-seen order."""
    return list(dict.fromkeys(key for summary in metrics.values() for key in summary))


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool | int | np.integer):
        return str(value)
    if isinstance(value, float | np.floating):
        number = float(value)
        return f"{number:.4g}" if number == 0.0 or 1e-3 <= abs(number) < 1e4 else f"{number:.3e}"
    return str(value).replace("|", "/").replace("\n", " ")


def markdown_table(metrics: dict[str, dict[str, Any]]) -> str:
    """Metrics down, methods across; a blank cell where a method has no such metric."""
    methods = list(metrics)
    lines = [
        "| metric | " + " | ".join(methods) + " |",
        "| --- | " + " | ".join("---:" for _ in methods) + " |",
    ]
    for key in metric_keys(metrics):
        cells = [_cell(metrics[m].get(key)) for m in methods]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def csv_text(metrics: dict[str, dict[str, Any]]) -> str:
    """One row per method; floats at full precision (repr)."""
    keys = metric_keys(metrics)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(keys)
    for summary in metrics.values():
        writer.writerow(["" if summary.get(k) is None else summary[k] for k in keys])
    return buffer.getvalue()


def flat_axes(r_d: np.ndarray) -> np.ndarray:
    """(3,) bool: the axes along which the desired path does not move (the circle's z):
    range below FLAT_AXIS_REL of the largest axis's range."""
    ranges = np.ptp(r_d, axis=0)
    return ranges <= FLAT_AXIS_REL * ranges.max()


def axis_scales_m(r_d: np.ndarray) -> np.ndarray:
    """(3,) the range ``max_t r_d,a - min_t r_d,a`` of each axis that moves; 1 m for a
    flat axis (:func:`flat_axes`), whose error is then shown in metres."""
    return np.where(flat_axes(r_d), 1.0, np.ptp(r_d, axis=0))


def normalised_axis_error(series: dict[str, np.ndarray]) -> np.ndarray:
    """(T, 3) Fig. 3's per-axis tracking error: per axis a, ``max_i |d_i,a(t) - d_0,a(t)|``,
    the worst arm's error along a, divided by the range of the desired path along a, or
    in metres along an axis that does not move (:func:`axis_scales_m`).

    The paper says only that the error of all robots is normalised per axis; dividing by
    the path's extent makes the moving axes comparable and unit-free. Along a flat axis
    there is no extent to divide by, so the error stays absolute.
    """
    err = np.abs(displacement(series) - series["r_d"][:, None, :]).max(axis=1)
    return err / axis_scales_m(series["r_d"])


def fig3_axis_label(axis: int, r_d: np.ndarray) -> tuple[str, str]:
    """(y label, panel title) of Fig. 3's panel for ``axis``: what the error is divided by,
    or that it is absolute."""
    name = AXES[axis]
    error = rf"$\max_i |d_{{i,{name}}} - d_{{0,{name}}}|$"
    if flat_axes(r_d)[axis]:
        return f"{name} error (m)", f"{name}: {error} in metres (the path does not move in {name})"
    extent_mm = 1e3 * np.ptp(r_d[:, axis])
    return (
        f"{name} error / {extent_mm:.3g} mm",
        f"{name}: {error} divided by the path's extent in {name}, {extent_mm:.3g} mm",
    )


#: One dash pattern per method, each drawn thinner than the ones before it, so that a method
#: whose line lies on another's (pinv and qp where no bound is active) still shows.
DASHES = ("-", (0, (5, 2)), (0, (1, 1.5)), (0, (6, 2, 1, 2)))


def line_style(k: int) -> dict[str, Any]:
    """The k-th method's line: a dash pattern of :data:`DASHES`, 2.6 points wide for the
    first and 0.35 less for each after it (at least 0.8)."""
    return {"linestyle": DASHES[k % len(DASHES)], "linewidth": max(0.8, 2.6 - 0.35 * k)}


def fig3_tracking_error(rollouts: dict[str, Rollout]) -> Figure:
    fig = Figure(figsize=(8, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    drawn = {name: r for name, r in rollouts.items() if r.series}
    errors = {name: normalised_axis_error(r.series) for name, r in drawn.items()}
    for k, (name, rollout) in enumerate(drawn.items()):
        for a, ax in enumerate(axes):
            ax.plot(rollout.series["t"], errors[name][:, a], label=name, **line_style(k))
    if drawn:
        r_d = next(iter(drawn.values())).series["r_d"]
        for a, ax in enumerate(axes):
            set_log_scale(ax, np.concatenate([err[:, a] for err in errors.values()]))
            ylabel, title = fig3_axis_label(a, r_d)
            ax.set_ylabel(ylabel)
            ax.set_title(title, loc="left", fontsize="medium")
        axes[-1].set_xlim(0.0, max(float(r.series["t"][-1]) for r in drawn.values()))
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=4)
    fig.suptitle("tracking error per axis, worst arm, every method (Fig. 3)")
    axes[-1].set_xlabel("time t (s)")
    return fig


def tracking_error_figure(rollouts: dict[str, Rollout]) -> Figure:
    fig = Figure(figsize=(8, 4.2), layout="constrained")
    ax = fig.subplots()
    drawn = {name: r for name, r in rollouts.items() if r.series}
    worst = {
        name: tracking_error(r.series, flange_targets(r)).max(axis=1) for name, r in drawn.items()
    }
    for k, (name, rollout) in enumerate(drawn.items()):
        ax.plot(rollout.series["t"], worst[name], label=name, **line_style(k))
    if drawn:
        set_log_scale(ax, np.concatenate(list(worst.values())))
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(r"$\max_i |d_i(t) - d_0(t)|$ (m)")
    ax.set_title("tracking error, worst arm, every method")
    fig.legend(loc="outside lower center", ncols=4)
    return fig


def internal_wrench_figure(rollouts: dict[str, Rollout]) -> Figure:
    """The largest internal force over the arms, and with rigid grasps the largest
    internal torque, over time, one line per method, log scale."""
    drawn = {name: r for name, r in rollouts.items() if "internal_wrench" in r.series}
    rigid = any(r.scenario.payload.grasp == "rigid" for r in drawn.values())
    parts = [("force", "internal force, worst arm (N)", slice(0, 3))]
    if rigid:
        parts.append(("torque", "internal torque, worst arm (N m)", slice(3, 6)))
    fig = Figure(figsize=(8, 1.2 + 2.6 * len(parts)), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(parts), 1, sharex=True))
    for ax, (_, ylabel, cols) in zip(axes, parts, strict=True):
        worst = {
            name: np.linalg.norm(r.series["internal_wrench"][..., cols], axis=-1).max(axis=1)
            for name, r in drawn.items()
        }
        for k, (name, rollout) in enumerate(drawn.items()):
            ax.plot(rollout.series["t"], worst[name], label=name, **line_style(k))
        set_log_scale(ax, np.concatenate(list(worst.values())))
        ax.set_ylabel(ylabel)
    axes[-1].set_xlim(0.0, max(float(r.series["t"][-1]) for r in drawn.values()))
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle("internal wrench: what the welds squeeze and twist the payload with")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=4)
    return fig
