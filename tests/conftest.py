"""Shared fixtures: scenario dictionaries small enough for fast tests."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"


def load_raw(name: str) -> dict:
    return yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text())


@pytest.fixture
def circle10_raw() -> dict:
    return copy.deepcopy(load_raw("circle10"))


@pytest.fixture
def write_scenario(tmp_path):
    """Write a scenario dict to a YAML file whose runs go under tmp_path."""

    def _write(raw: dict, name: str = "scenario.yaml") -> Path:
        raw = copy.deepcopy(raw)
        raw.setdefault("output", {})["dir"] = str(tmp_path / "runs")
        path = tmp_path / name
        path.write_text(yaml.safe_dump(raw))
        return path

    return _write
