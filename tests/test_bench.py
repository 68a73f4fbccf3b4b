"""The benchmark suite runs (``--quick``) and prints its table; numbers are not judged."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import HANG_S, ROOT


@pytest.mark.e2e
def test_benchmarks_quick(tmp_path):
    out = tmp_path / "results.json"
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=HANG_S,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    for heading in ("1. closed loop", "2. scaling", "3. per-arm solve", "4. kinematic mode"):
        assert heading in done.stdout
    results = json.loads(out.read_text())
    assert results["quick"] is True
    assert "cold_start" not in results  # compiling everything anew: not in a quick run
    floor = results["closed_loop"]["floor"]  # the replay is the run's trajectory (checked)
    assert floor["with_solver_period_over_bare"] > floor["replay_over_bare"]["median"] > 0.0
    for key in ("cpu_model", "cpu_count", "python", "mujoco", "numpy"):
        assert results["machine"][key]
    assert [r["arms"] for r in results["scaling"]] == [2, 5]
    assert results["solve"]["qps"] == 50
    assert {r["solver"].split(",")[0] for r in results["solve"]["rows"]} >= {
        "RNN (16)",
        "daqp (solve_exact)",
    }
