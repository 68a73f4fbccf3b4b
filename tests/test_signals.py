"""A stop between the end of the simulation loop and the writing of the run folder keeps
the recorded data: the run pauses there (``IIWA_COOP_PAUSE_AFTER_LOOP_S``, a test hook that
says so on stderr), the signal is sent at that moment, and the folder holds the whole time
series with a status that matches the exit code."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import yaml

from iiwa_coop.config import apply_override
from iiwa_coop.run.runner import PAUSE_AFTER_LOOP_ENV
from tests.conftest import ROOT, load_raw

pytestmark = pytest.mark.e2e


@pytest.mark.parametrize(
    ("signum", "code", "name"), [(signal.SIGINT, 130, "SIGINT"), (signal.SIGTERM, 143, "SIGTERM")]
)
def test_a_stop_after_the_loop_keeps_the_time_series(tmp_path, signum, code, name):
    raw = load_raw("circle10")
    for item in ("mode=kinematic", "duration=0.2", "output.video=false", "output.plots=true"):
        apply_override(raw, item)
    raw["output"]["dir"] = str(tmp_path / "runs")
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(raw))
    proc = subprocess.Popen(
        [sys.executable, "-m", "iiwa_coop.cli", "run", str(path), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=os.environ | {PAUSE_AFTER_LOOP_ENV: "600"},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if line.startswith("paused after the simulation loop"):
                break
        else:
            pytest.fail(f"the run never paused: {proc.communicate()}")
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == code, err
    assert "Traceback" not in err
    (folder,) = (tmp_path / "runs").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["message"] == (
        f"interrupted by {name} after the simulation loop, before the run folder was written"
    )
    assert summary["steps"] == 200  # every period of the run, recorded and kept
    with np.load(folder / "timeseries.npz") as npz:
        # arm_pairs (P, 2) names arm_clearance_m's columns: the one array that is not a series
        assert {len(npz[key]) for key in npz.files if key != "arm_pairs"} == {200}
    assert not (folder / "figures").exists()  # the views are skipped, as after any stop
