"""One run end to end: scenario in; Rollout, metrics, figures, video and report out."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from iiwa_coop import outputs
from iiwa_coop.config import Scenario, load_scenario, scenario_to_yaml
from iiwa_coop.metrics import summarize
from iiwa_coop.plots import graph_figures, make_figures
from iiwa_coop.render import render_video
from iiwa_coop.report import write_report
from iiwa_coop.rollout import Rollout
from iiwa_coop.scene import Scene
from iiwa_coop.sim import simulate


@dataclass
class RunResult:
    rollout: Rollout
    metrics: dict[str, Any]
    folder: Path | None
    warnings: list[str]
    video: Path | None = None


def run_scenario(
    scenario: str | os.PathLike | Scenario,
    overrides: Sequence[str] = (),
    write: bool = True,
    progress: Callable[[float, float], None] | None = None,
    warnings: Sequence[str] = (),
) -> RunResult:
    """Run a scenario (a YAML path or a parsed Scenario) and return what it recorded.

    With ``write``, the run folder gets ``scenario.yaml`` first, then ``timeseries.npz``
    and ``summary.json`` (also when the run diverged or was interrupted), then, unless it
    was interrupted, the figures, the video and ``report.md`` as ``output`` asks.
    ``warnings``: those found when a parsed Scenario was loaded, for the report.
    """
    warnings = list(warnings)
    if not isinstance(scenario, Scenario):
        scenario, warnings = load_scenario(scenario, list(overrides))
    folder = outputs.new_run_folder(scenario.output.dir, scenario.name) if write else None
    if folder is not None:
        outputs.write_text(folder / "scenario.yaml", scenario_to_yaml(scenario))
    rollout = simulate(scenario, progress=progress)
    rollout.warnings = warnings + rollout.warnings
    metrics = summarize(rollout)
    result = RunResult(rollout, metrics, folder, rollout.warnings)
    if folder is not None:
        with outputs.signals_deferred():
            outputs.write_npz(folder / "timeseries.npz", rollout.series)
            outputs.write_json(folder / "summary.json", metrics)
        if rollout.scene is not None and rollout.status != "interrupted":
            result.video = _write_views(folder, rollout.scene, rollout, metrics)
    return result


def _write_views(folder: Path, scene: Scene, rollout: Rollout, metrics: dict) -> Path | None:
    """Figures, video and report.md; a missing GL context costs only the video."""
    s = rollout.scenario
    video = None
    if s.output.video and rollout.series:
        video, reason = render_video(rollout, scene, folder / "video.mp4")
        if reason:
            rollout.warnings.append(reason)
    figures, graphs = {}, []
    if s.output.plots and rollout.series:
        figures = make_figures(rollout, folder / "figures")
    if s.output.plots and rollout.schedule is not None:
        graphs = [path for path, _ in graph_figures(rollout.schedule, folder / "figures")]
    write_report(folder, s, metrics, figures, graphs, video, rollout.warnings)
    return video
