"""What the command line says about itself and about its runs: ``--version``, ``runs``,
a sweep's progress. (The compile message on an empty numba cache, and where a run's time
went: tests/test_readonly.py.)"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from importlib import metadata

import pytest

from iiwa_coop import __version__
from tests.conftest import SCENARIOS

QUIET_RUN = ["--set", "mode=kinematic", "--set", "duration=0.05"]
NO_VIEWS = ["--set", "output.video=false", "--set", "output.plots=false"]


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", *args],
        capture_output=True, text=True, timeout=600, check=False, env=env,
    )  # fmt: skip


@pytest.mark.e2e
def test_version_prints_the_version_the_commit_and_mujoco():
    proc = _cli("--version")
    assert proc.returncode == 0, proc.stderr
    line = proc.stdout.strip()
    mujoco = metadata.version("mujoco")
    assert re.fullmatch(
        rf"iiwa-coop {re.escape(__version__)}( \(git [0-9a-f]{{7,}}\))?, MuJoCo {mujoco}", line
    ), line
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False,
        cwd=os.path.dirname(__file__),
    )  # fmt: skip
    if head.returncode == 0:  # a checkout: the commit is the one checked out
        assert f"(git {head.stdout.strip()})" in line


def test_runs_lists_each_run_with_its_method(tmp_path, capsys):
    from iiwa_coop.cli import main

    for method in ("rnn", "pinv"):
        args = ["run", str(SCENARIOS / "circle10.yaml"), "--quiet", *QUIET_RUN, *NO_VIEWS]
        args += ["--set", f"controller.method={method}", "--set", f"output.dir={tmp_path}"]
        assert main(args) == 0
    capsys.readouterr()
    assert main(["runs", str(tmp_path)]) == 0
    head, *rows = capsys.readouterr().out.splitlines()
    assert head.split()[:4] == ["name", "status", "method", "duration"]
    assert [row.split()[1:3] for row in rows] == [["completed", "rnn"], ["completed", "pinv"]]


def test_sweep_progress_counts_what_runs_and_learns_the_time_left(capsys, monkeypatch):
    """Two CPUs, four tasks handed to Ray: two run. A resumed sweep's earlier runs do not
    make a rate; the time left comes from the runs finished here."""
    from iiwa_coop.sweep import execute

    clock = iter([160.0, 220.0])
    monkeypatch.setattr(execute.time, "perf_counter", lambda: next(clock))
    progress = execute.Progress(total=10, mode="lines", done=6, slots=2, started=100.0)
    progress.running = 4  # resumed with 6 done; 4 tasks handed to Ray
    progress.update(force=True)  # 1 min in, none finished here
    assert capsys.readouterr().err == "6/10 done, 0 failed, 2 running, 0.0 runs/min, time left: -\n"
    progress.finished({"status": "completed", "task_wall_s": 30.0})
    progress.finished({"status": "diverged", "task_wall_s": 90.0})
    progress.update(force=True)  # 2 min in: 2 runs here, median 60 s, 2 left on 2 slots
    assert (
        capsys.readouterr().err == "8/10 done, 1 failed, 2 running, 1.0 runs/min, ~1.0 min left\n"
    )
