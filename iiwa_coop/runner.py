"""One run end to end: scenario in, Rollout, metrics and the run folder out."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from iiwa_coop import outputs
from iiwa_coop.config import Scenario, load_scenario, scenario_to_yaml
from iiwa_coop.metrics import summarize
from iiwa_coop.sim import Rollout, simulate


@dataclass
class RunResult:
    rollout: Rollout
    metrics: dict[str, Any]
    folder: Path | None
    warnings: list[str]


def run_scenario(
    scenario: str | os.PathLike | Scenario,
    overrides: list[str] = (),
    write: bool = True,
    progress: Callable[[float, float], None] | None = None,
) -> RunResult:
    """Run a scenario (a YAML path or a parsed Scenario). With ``write``, the run folder
    gets ``scenario.yaml``, ``summary.json`` and ``timeseries.npz`` even when the run
    diverged or was interrupted."""
    warnings: list[str] = []
    if not isinstance(scenario, Scenario):
        scenario, warnings = load_scenario(scenario, list(overrides))
    folder = outputs.new_run_folder(scenario.output.dir, scenario.name) if write else None
    if folder is not None:
        outputs.write_text(folder / "scenario.yaml", scenario_to_yaml(scenario))
    rollout = simulate(scenario, progress=progress)
    rollout.warnings = warnings
    metrics = summarize(rollout)
    if folder is not None:
        outputs.write_npz(folder / "timeseries.npz", rollout.series)
        outputs.write_json(folder / "summary.json", metrics)
    return RunResult(rollout, metrics, folder, warnings)
