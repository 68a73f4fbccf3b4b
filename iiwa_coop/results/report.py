"""``report.md``: one page per run with the scenario, the metrics, the figures and the video.

Links are relative to the run folder, so the folder can be moved or zipped whole. A file
that does not exist (a figure that was not drawn, a video that could not be made) is not
linked.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from iiwa_coop.config import Scenario
from iiwa_coop.config.load import trajectory_dump
from iiwa_coop.results.outputs import write_text

FIGURE_TITLES = {  # in the order of the paper's Fig. 2, then the physics figures
    "arm1_path": "Arm 1's path against the desired path (Fig. 2a)",
    "joint_angles": "Joint angles with their bounds (Fig. 2b)",
    "joint_speeds": "Joint speeds with their bounds (Fig. 2c)",
    "lambda": "The RNN's costate lambda (Fig. 2d)",
    "observer": "Observer estimates vhat_i against v_d, and the observer error (Fig. 2e)",
    "tracking_error": "Tracking error |d_i - d_0| (Fig. 2f)",
    "equality_residual": "Equality residual |J_i x - vhat_i + k e_i| (Fig. 2g)",
    "displacement": "r_i(t) - r_i(0) per axis (Fig. 2h-j)",
    "payload_stretch": "Payload stretch (physics mode)",
    "weld_force": "Grasp weld forces (physics mode)",
    "internal_wrench": "Internal wrench: the welds' squeeze and twist (physics mode)",
    "orientation_error": "Orientation error of the flanges (and the payload) against R_d(t)",
    "angular_velocity": "Angular velocity estimates against w_d (pose control)",
}


def _link(target: Path, folder: Path) -> str:
    return Path(os.path.relpath(target, folder)).as_posix()


SHORT_LIST = 3  # lists up to this long are printed whole
LIST_NOTE = "Lists: min / median / max of their n values; summary.json holds every value."


def list_summary(values: list[Any]) -> str | None:
    """A list of numbers (nested: flattened) as ``min / median / max (n=N)`` to 3
    significant figures (LIST_NOTE says so under a table); up to SHORT_LIST numbers as
    they are (4 figures). None if not all numbers. summary.json keeps every value."""
    flat = np.asarray(values, dtype=object).ravel().tolist() if values else []
    if not flat or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in flat):
        return None
    numbers = np.asarray(flat, float)
    if len(numbers) <= SHORT_LIST:
        return "[" + ", ".join(f"{v:.4g}" for v in numbers) + "]"
    low, mid, high = np.min(numbers), np.median(numbers), np.max(numbers)
    return f"{low:.3g} / {mid:.3g} / {high:.3g} (n={len(numbers)})"


def _format(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, list):
        summary = list_summary(value)
        return summary if summary is not None else str(value)
    if isinstance(value, float):
        return f"{value:.4g}" if math.isfinite(value) and abs(value) >= 1e-3 else f"{value:.3e}"
    return str(value)


def parameter_lines(s: Scenario) -> list[str]:
    """The scenario's key parameters, one markdown bullet each."""
    topo = s.topology
    graph = f"{len(topo.edges)} edges" if topo.edges is not None else f"graph {topo.graph}"
    switches = "; ".join(
        f"at {sw.at:g} s to leaders {sw.leaders}"
        + (f", {len(sw.edges)} edges" if sw.edges is not None else f", graph {sw.graph}")
        for sw in topo.switches
    )
    traj = trajectory_dump(s)
    c, o = s.controller, s.observer
    return [
        f"- mode: {s.mode}; method: {c.method}; seed: {s.seed}",
        f"- duration: {s.duration:g} s; timestep: {s.timestep:g} s; control period: "
        f"{s.control_dt:g} s",
        f"- arms: {s.arms.count}; joint bounds {s.arms.joint_limits} rad; joint speed bounds "
        f"{s.arms.velocity_limits} rad/s",
        f"- payload: {s.payload.mass:g} kg, {_payload_shape(s)}, {s.payload.grasp} grasps",
        f"- topology: {graph}, leaders {topo.leaders}"
        + (f"; switches {switches}" if switches else ""),
        "- trajectory: " + ", ".join(f"{k} {v}" for k, v in traj.items()),
        f"- observer (7): k1 = {o.k1:g}, k2 = {o.k2:g}, k3 = {o.k3:g}",
        f"- controller: k = {c.k:g}, alpha = {c.alpha:g}, eps = {c.eps:g}"
        + (f", RNN step {c.rnn_step:g} s" if c.rnn_step is not None else ""),
    ]


def _payload_shape(s: Scenario) -> str:
    if s.payload.size is None:
        return s.payload.shape
    return f"{s.payload.shape} {' x '.join(f'{v:g}' for v in s.payload.size)} m"


# Known only once the report itself is written: summary.json has it.
NOT_IN_REPORT = ("total_s",)


# Torques that point welds (torquescale 0) make exactly zero; what is computed is round-off.
POINT_WELD_TORQUES = ("weld_torque_max_nm", "weld_torque_static_nm", "internal_torque_max_nm")


def metric_notes(s: Scenario | None, metrics: dict[str, Any]) -> dict[str, str]:
    """What a metric's value means where the number alone misleads: under point grasps, the
    weld torques (zero in the model) and the flanges' orientation error (the flanges turn
    freely on point welds; the payload's own error is beside it)."""
    if s is None or s.payload.grasp != "point":
        return {}
    notes = {
        key: f"0: point welds carry no torque (computed round-off: {_format(metrics[key])})"
        for key in POINT_WELD_TORQUES
        if metrics.get(key) is not None
    }
    flanges, payload = (
        metrics.get("orientation_error_max_rad"),
        metrics.get("payload_orientation_error_max_rad"),
    )
    if flanges is not None and payload is not None:  # physics mode: the welds act
        notes["orientation_error_max_rad"] = (
            f"{_format(flanges)}: the flanges', which point welds let turn; the payload's "
            f"own: {_format(payload)} rad"
        )
    return notes


def metrics_table(metrics: dict[str, Any], s: Scenario | None = None) -> list[str]:
    rows = ["| metric | value |", "| --- | --- |"]
    shown = {k: v for k, v in metrics.items() if k not in NOT_IN_REPORT}
    notes = metric_notes(s, metrics)
    rows += [f"| {key} | {notes.get(key) or _format(value)} |" for key, value in shown.items()]
    if any(isinstance(v, list) and len(v) > SHORT_LIST for v in shown.values()):
        rows += ["", LIST_NOTE]
    return rows


def write_report(
    folder: str | os.PathLike,
    scenario: Scenario,
    metrics: dict[str, Any],
    figures: dict[str, Path],
    graph_figures: list[Path],
    video: Path | None,
    warnings: list[str],
) -> Path:
    """Write ``folder/report.md`` and return its path."""
    folder = Path(folder)
    lines = [f"# {scenario.name}", "", *parameter_lines(scenario), ""]
    status = metrics.get("status", "unknown")
    lines += [f"Status: **{status}**" + (f": {metrics['message']}" if "message" in metrics else "")]
    if warnings:
        lines += ["", "## Warnings", "", *(f"- {w}" for w in dict.fromkeys(warnings))]
    lines += ["", "## Metrics", "", *metrics_table(metrics, scenario)]
    if video is not None and Path(video).is_file():
        lines += ["", "## Video", "", f"[{Path(video).name}]({_link(Path(video), folder)})"]
    recording = folder / "run.rrd"
    if recording.is_file():
        lines += ["", "## Rerun recording", ""]
        lines += [f"[{recording.name}]({recording.name}): open it with `rerun {recording.name}`"]
    graphs = [Path(p) for p in graph_figures if Path(p).is_file()]
    if graphs:
        lines += ["", "## Communication topologies", ""]
        lines += [f"![{p.stem}]({_link(p, folder)})" for p in graphs]
    order = {name: k for k, name in enumerate(FIGURE_TITLES)}
    drawn = {
        name: Path(p)
        for name, p in sorted(figures.items(), key=lambda item: order.get(item[0], len(order)))
        if Path(p).is_file()
    }
    if drawn:
        lines += ["", "## Figures"]
        for name, path in drawn.items():
            title = FIGURE_TITLES.get(name, name)
            lines += ["", f"### {title}", "", f"![{name}]({_link(path, folder)})"]
    path = folder / "report.md"
    write_text(path, "\n".join(lines) + "\n")
    return path
