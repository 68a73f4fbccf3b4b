"""The command line end to end: a short run writes its three files with every key."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from iiwa_coop.cli import main
from tests.conftest import HANG_S, SCENARIOS

SUMMARY_KEYS = {
    "scenario", "mode", "method", "arms", "seed", "duration_s", "steps", "settle_time_s",
    "tracking_error_max_m", "tracking_error_final_m", "formation_error_max_m",
    "observer_error_max", "equality_residual_max", "infeasible_steps", "rnn_step_cap_periods",
    "joint_angle_excess_max_rad", "joint_velocity_excess_max_rad_s", "stretch_max_m",
    "weld_violation_max_m", "weld_force_max_n", "payload_tracking_error_max_m",
    "mujoco_warnings", "wall_time_s", "realtime_factor", "status",
}  # fmt: skip
SERIES = {"t": 1, "q": 3, "joint_vel_cmd": 3, "ee_pos": 3, "r_d": 2, "v_d": 2, "payload_pos": 2}


def test_run_writes_scenario_summary_and_timeseries(tmp_path, capsys):
    code = main([
        "run", str(SCENARIOS / "circle10.yaml"), "--quiet",
        "--set", "duration=0.5", "--set", f"output.dir={tmp_path}",
        "--set", "output.video=false", "--set", "output.plots=false",
    ])  # fmt: skip
    assert code == 0
    (folder,) = tmp_path.iterdir()
    assert folder.name.startswith("circle10-")
    summary = json.loads((folder / "summary.json").read_text())
    assert summary.keys() >= SUMMARY_KEYS
    assert summary["steps"] == 500 and summary["status"] == "completed"
    series = np.load(folder / "timeseries.npz")
    for key, ndim in SERIES.items():
        assert series[key].ndim == ndim and len(series[key]) == 500, key
    assert series["q"].shape[1:] == (10, 7)
    resolved = yaml.safe_load((folder / "scenario.yaml").read_text())
    assert resolved["duration"] == 0.5 and resolved["controller"]["method"] == "rnn"
    out = capsys.readouterr().out
    assert "tracking error max" in out and str(folder) in out


@pytest.mark.e2e
def test_a_bad_key_exits_2_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "run", str(SCENARIOS / "circle10.yaml"),
         "--set", "controller.kk=3", "--set", f"output.dir={tmp_path}"],
        capture_output=True, text=True, timeout=HANG_S,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    assert proc.stderr.strip().splitlines() == [
        "error: controller.kk: got 3; unknown key; did you mean 'k'? valid keys: method, "
        "params, k, alpha, eps, rnn_step, redundancy, centring_gain, infeasible, "
        "least_squares_leak, task, k_r, avoidance"
    ]
    assert not any(tmp_path.iterdir())


def test_validate_prints_every_topology(capsys):
    assert main(["validate", str(SCENARIOS / "rhodonea6.yaml")]) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("t >= ")]
    assert len(lines) == 2 and all("lambda_min(H) = " in line for line in lines)
    assert "leaders [2, 6]" in lines[1] and "holds" in lines[1]
    assert out.splitlines()[-1].endswith("valid (6 arms, physics mode)")


def test_validate_lists_the_fault_windows(capsys):
    faults = "faults=[{type: link_down, edge: [1, 2], from: 2.0, to: 4.0}]"
    assert main(["validate", str(SCENARIOS / "circle10.yaml"), "--set", faults]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any("link_down" in line and "2 s <= t < 4 s" in line for line in lines)


def test_scene_writes_xml_that_mujoco_loads(tmp_path):
    import mujoco

    path = tmp_path / "scene.xml"
    assert main(["scene", str(SCENARIOS / "rhodonea6.yaml"), "--xml", str(path)]) == 0
    model = mujoco.MjModel.from_xml_path(str(path))
    assert (model.nu, model.neq) == (84, 6)  # per joint a velocity servo and a load motor


@pytest.mark.e2e
def test_the_summary_times_each_part_of_the_run(tmp_path, capsys):
    code = main([
        "run", str(SCENARIOS / "circle10.yaml"), "--quiet",
        "--set", "duration=0.2", "--set", f"output.dir={tmp_path}", "--set", "mode=kinematic",
        "--set", "output.video=false",
    ])  # fmt: skip
    assert code == 0
    (folder,) = tmp_path.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["video_s"] is None  # not made
    assert summary["plots_s"] > 0 and (folder / "figures").is_dir()
    parts = summary["wall_time_s"] + summary["plots_s"]
    assert parts <= summary["total_s"] <= parts + 30.0  # loading, writing, report
