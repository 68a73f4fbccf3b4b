"""Shared fixtures: scenario dictionaries small enough for fast tests; waiting on a
process without a clock (a busy machine makes a test slower, never failed)."""

from __future__ import annotations

import copy
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
HANG_S = 900.0
"""How long a test waits on a process before it calls it hung (s): a net for a hang that
would stall the suite, never a bound on speed."""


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


def wait_until(ready: Callable[[], bool], proc: subprocess.Popen, what: str) -> None:
    """Poll ``ready()`` until it holds; fails only if ``proc`` ends first, never on time."""
    while not ready():
        assert proc.poll() is None, f"{what}: the process ended first"
        time.sleep(0.05)


def stderr_until(proc: subprocess.Popen, said: Callable[[str], bool]) -> str:
    """What ``proc`` (started with ``stderr=PIPE, text=True``) printed on stderr up to and
    with the first line for which ``said(line)`` holds: the process saying it has reached a
    moment. Fails if it ends first. Read the rest with :func:`stderr_rest`."""
    assert proc.stderr is not None
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if said(line):
            return "".join(seen)
    proc.wait(timeout=HANG_S)
    raise AssertionError(f"ended ({proc.returncode}) before the line: {''.join(seen)[-2000:]}")


def stderr_rest(proc: subprocess.Popen) -> str:
    """The rest of ``proc``'s stderr after :func:`stderr_until`, once it has ended."""
    assert proc.stderr is not None
    rest = proc.stderr.read()
    proc.wait(timeout=HANG_S)
    return rest
