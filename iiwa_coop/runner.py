"""One run end to end: scenario in; Rollout, metrics, figures, video and report out."""

from __future__ import annotations

import os
import time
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
    was interrupted, the figures, the video and ``report.md`` as ``output`` asks, and
    ``summary.json`` again with the time they took. ``warnings``: those found when a
    parsed Scenario was loaded, for the report.
    """
    started = time.perf_counter()
    warnings = list(warnings)
    if not isinstance(scenario, Scenario):
        scenario, warnings = load_scenario(scenario, list(overrides))
    folder = outputs.new_run_folder(scenario.output.dir, scenario.name) if write else None
    if folder is not None:
        outputs.write_text(folder / "scenario.yaml", scenario_to_yaml(scenario))
    rollout = simulate(scenario, progress=progress)
    rollout.warnings = warnings + rollout.warnings
    metrics = summarize(rollout) | {"plots_s": None, "video_s": None}
    metrics["total_s"] = time.perf_counter() - started
    result = RunResult(rollout, metrics, folder, rollout.warnings)
    if folder is not None:
        with outputs.signals_deferred():
            outputs.write_npz(folder / "timeseries.npz", rollout.series)
            outputs.write_json(folder / "summary.json", metrics)
        if rollout.scene is not None and rollout.status != "interrupted":
            result.video = _write_views(folder, rollout.scene, rollout, metrics)
            metrics["total_s"] = time.perf_counter() - started
            outputs.write_json(folder / "summary.json", metrics)
    return result


def _write_views(
    folder: Path, scene: Scene, rollout: Rollout, metrics: dict[str, Any]
) -> Path | None:
    """Figures, video and report.md; a missing GL context costs only the video. Puts the
    wall seconds they took into ``metrics`` (``plots_s``, ``video_s``)."""
    s = rollout.scenario
    video = None
    if s.output.video and rollout.series:
        started = time.perf_counter()
        video, reason = render_video(rollout, scene, folder / "video.mp4")
        metrics["video_s"] = time.perf_counter() - started
        if reason:
            rollout.warnings.append(reason)
    figures: dict[str, Path] = {}
    graphs: list[Path] = []
    started = time.perf_counter()
    if s.output.plots and rollout.series:
        figures = make_figures(rollout, folder / "figures")
    if s.output.plots and rollout.schedule is not None:
        extra = s.output.figure_format
        graphs = [p for p, _ in graph_figures(rollout.schedule, folder / "figures", extra)]
    if s.output.plots:
        metrics["plots_s"] = time.perf_counter() - started
    write_report(folder, s, metrics, figures, graphs, video, rollout.warnings)
    return video
