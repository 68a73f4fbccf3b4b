"""Never lose data: divergence and interruption write what was recorded, writes are atomic,
run folders are never reused, and a run repeats bit for bit."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

from iiwa_coop.cli import main
from iiwa_coop.config import apply_override, parse_scenario
from iiwa_coop.results import outputs
from iiwa_coop.results.metrics import summarize
from iiwa_coop.results.rollout import Rollout, completion_warnings
from iiwa_coop.run.runner import run_scenario
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import Scene
from tests.conftest import HANG_S, ROOT, load_raw, stderr_rest, stderr_until

QUIET = ["output.video=false", "output.plots=false"]


def _scenario(*overrides: str, faults: list[dict] | None = None, out: Path | None = None):
    raw = load_raw("circle10")
    for item in [*QUIET, *overrides]:
        apply_override(raw, item)
    if out is not None:
        raw["output"]["dir"] = str(out)
    raw["faults"] = faults or []
    return parse_scenario(raw)[0]


def _scenario_file(tmp_path: Path, *overrides: str) -> Path:
    raw = load_raw("circle10")
    for item in [*QUIET, *overrides]:
        apply_override(raw, item)
    raw["output"]["dir"] = str(tmp_path / "runs")
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def _run_folder(tmp_path: Path) -> Path:
    (folder,) = (tmp_path / "runs").iterdir()
    return folder


def _assert_complete(folder: Path, status: str, every: int = 1) -> dict:
    """summary.json says ``status``; timeseries.npz loads and holds every finished step
    (recorded ``every`` periods)."""
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == status
    with np.load(folder / "timeseries.npz") as npz:
        # arm_pairs (P, 2) names arm_clearance_m's columns: the one array that is not a series
        lengths = {name: len(npz[name]) for name in npz.files if name != "arm_pairs"}
    assert set(lengths.values()) == {-(-summary["steps"] // every)}, lengths
    assert not list(folder.glob(".*.tmp"))
    return summary


@pytest.fixture(autouse=True)
def _keep_sigterm_handler():
    previous = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, previous)


# --------------------------------------------------------------------------- divergence


@pytest.mark.e2e
def test_an_absurd_payload_diverges_through_the_cli(tmp_path):
    """10^30 kg, weighing 10^31 N on the welds: the arms' joints pass 50 rad/s in 1 ms."""
    path = _scenario_file(tmp_path, "payload.mass=1e30", "duration=1")
    proc = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "run", str(path), "--quiet"],
        capture_output=True,
        text=True,
        timeout=HANG_S,
        cwd=ROOT,
    )
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "error: the run diverged: t = 0.0010 s: state exploded: arm" in proc.stderr
    summary = _assert_complete(_run_folder(tmp_path), "diverged")
    assert summary["steps"] == 1 and "state exploded" in summary["message"]


def test_a_nan_in_the_command_path_is_caught_and_saved(tmp_path, monkeypatch, capsys):
    """A trajectory that turns NaN at t = 0.05 s (asked at one time or at many, as the
    loop samples it): the leaders' estimates follow."""
    from iiwa_coop.run import assemble

    real = assemble.build_trajectory

    class Poisoned:
        def __init__(self, inner):
            self.inner = inner

        def displacement(self, t_s):
            return self.inner.displacement(t_s)

        def velocity(self, t_s):
            v = self.inner.velocity(t_s)
            return np.where(np.asarray(t_s)[..., None] >= 0.05, np.nan, v)

    monkeypatch.setattr(assemble, "build_trajectory", lambda s: Poisoned(real(s)))
    code = main(["run", str(_scenario_file(tmp_path, "duration=0.2")), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert "error: the run diverged: t = 0.05" in err and "the controller cannot go on" in err
    summary = _assert_complete(_run_folder(tmp_path), "diverged")
    assert 50 <= summary["steps"] <= 52


def test_a_mujoco_warning_ends_the_run_and_says_where(monkeypatch):
    """A NaN joint speed at arm 2 joint 3: MuJoCo resets the state and counts a warning."""
    make_data = Scene.make_data

    def bad_data(scene):
        data = make_data(scene)
        data.qvel[scene.dof_adr[1, 2]] = np.nan
        return data

    monkeypatch.setattr(Scene, "make_data", bad_data)
    rollout = simulate(_scenario("duration=0.1"))
    assert rollout.status == "diverged"
    assert rollout.message.startswith("t = 0.0000 s: MuJoCo warning: mjWARN_BADQVEL x1")
    assert "(last at arm 2 joint 3)" in rollout.message
    assert rollout.mujoco_warnings == 1 and rollout.control_steps == 0


def test_a_joint_thrown_past_its_bounds_ends_the_run_and_says_where():
    """kv = 1e12 with 20 ms steps overshoots a joint by more than |v_min| / alpha past its
    bound: the speed bounds (12c) are then empty."""
    s = _scenario("arms.actuator_kv=1e12", "timestep=0.02", "control_dt=0.02", "duration=1")
    rollout = simulate(s)
    assert rollout.status == "diverged"
    assert "outside arms.joint_limits [-1.5, 1.5]" in rollout.message
    q = rollout.series["q"]
    assert len(q) == rollout.control_steps and np.abs(q).max() <= 1.5 + 0.7 / 7


def test_interrupted_while_building_returns_an_empty_rollout(monkeypatch):
    from iiwa_coop.run import assemble as build

    def interrupted(_):
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "build_scene", interrupted)
    rollout = simulate(_scenario("duration=0.1"))
    assert (rollout.status, rollout.series, rollout.scene) == ("interrupted", {}, None)
    assert summarize(rollout)["steps"] == 0


def test_a_nan_command_ends_the_run_and_says_where(monkeypatch):
    from iiwa_coop.run import assemble

    real = assemble.build_controller

    def poisoned(*args):
        controller = real(*args)
        command = controller.command

        def nan_at_arm_4(t_s, sensing, dt_s):
            x = command(t_s, sensing, dt_s).copy()
            x[3, 5] = np.nan if t_s >= 0.03 else x[3, 5]
            return x

        controller.command = nan_at_arm_4
        return controller

    monkeypatch.setattr(assemble, "build_controller", poisoned)
    rollout = simulate(_scenario("duration=0.1"))
    assert (rollout.status, rollout.control_steps) == ("diverged", 30)
    assert rollout.message == "t = 0.0300 s: NaN in the command of arm 4 joint 6"
    assert len(rollout.series["t"]) == 31  # the row with the NaN is kept


def test_an_interruption_keeps_the_rows_of_the_finished_periods(monkeypatch):
    from iiwa_coop.run import assemble

    real = assemble.build_controller

    def interrupted_at_step_20(*args):
        controller = real(*args)
        command = controller.command

        def maybe_stop(t_s, sensing, dt_s):
            if round(t_s / dt_s) == 20:
                raise KeyboardInterrupt
            return command(t_s, sensing, dt_s)

        controller.command = maybe_stop
        return controller

    monkeypatch.setattr(assemble, "build_controller", interrupted_at_step_20)
    rollout = simulate(_scenario("duration=0.1", "output.record_every=3"))
    assert (rollout.status, rollout.control_steps) == ("interrupted", 20)
    assert rollout.message == "interrupted by KeyboardInterrupt at t = 0.020 s"
    assert rollout.stop_signal == "SIGINT"
    assert np.allclose(rollout.series["t"], np.arange(0, 20, 3) * 1e-3)


def test_a_stop_while_the_rollout_is_put_together_keeps_every_row(monkeypatch):
    """SIGINT while the clearance series are measured, after the last period: the rollout
    is interrupted, not lost, and holds all 100 periods."""
    from iiwa_coop.run import sim

    real = sim.record_clearance

    def signalled(rollout, scene, series):
        os.kill(os.getpid(), signal.SIGINT)
        real(rollout, scene, series)

    monkeypatch.setattr(sim, "record_clearance", signalled)
    rollout = simulate(_scenario("duration=0.1"))
    assert (rollout.status, rollout.control_steps, rollout.stop_signal) == (
        "interrupted",
        100,
        "SIGINT",
    )
    assert rollout.message == "interrupted by SIGINT after the simulation loop"
    assert len(rollout.series["t"]) == 100 and "arm_clearance_m" in rollout.series


class _Term(KeyboardInterrupt):
    """Stands in for the CLI's Terminated."""


def _raise_term(signum, frame):
    raise _Term


def test_a_signal_inside_a_period_stops_the_run_after_that_period(monkeypatch):
    """SIGTERM sent from inside the controller at step 20: step 20 finishes, the run stops
    before step 21, and the handler in place (here raising _Term) is the one that ran."""
    from iiwa_coop.run import assemble

    signal.signal(signal.SIGTERM, _raise_term)
    real = assemble.build_controller

    def signalled_at_step_20(*args):
        controller = real(*args)
        command = controller.command

        def maybe_signal(t_s, sensing, dt_s):
            x = command(t_s, sensing, dt_s)
            if round(t_s / dt_s) == 20:
                os.kill(os.getpid(), signal.SIGTERM)
            return x

        controller.command = maybe_signal
        return controller

    monkeypatch.setattr(assemble, "build_controller", signalled_at_step_20)
    rollout = simulate(_scenario("duration=0.1"))
    assert (rollout.status, rollout.control_steps) == ("interrupted", 21)
    assert rollout.message == "interrupted by _Term at t = 0.021 s"
    assert rollout.stop_signal == "SIGTERM"  # the signal caught, whatever its handler raised
    assert {len(v) for k, v in rollout.series.items() if k != "arm_pairs"} == {21}
    assert signal.getsignal(signal.SIGTERM) is _raise_term


# --------------------------------------------------------------------------- interruption


def _loop_under_way(line: str) -> bool:
    """A progress line (one every 5 s of wall time) past 0 s simulated; not the line that
    says the compiled loop compiles (a cold cache)."""
    done = re.match(r"progress: ([0-9.]+)/", line)
    return done is not None and float(done[1]) > 0.0


MID_RUN = {  # the overrides, the run's periods, and its rows' spacing (the first progress
    # line comes after 5 s of wall time: long runs, few rows)
    "physics": (["duration=300", "output.record_every=100"], 300_000, 100),
    # the compiled loop (iiwa_coop.run.compiled): a stop lands between two of its chunks
    "kinematic": (["mode=kinematic", "duration=600", "output.record_every=100"], 600_000, 100),
}


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("mode", "signum", "code", "name"),
    [
        ("kinematic", signal.SIGINT, 130, "KeyboardInterrupt"),
        ("physics", signal.SIGTERM, 143, "Terminated"),
    ],
)
def test_a_signal_mid_run_writes_what_was_recorded(tmp_path, mode, signum, code, name):
    """The signal is sent once the run says its loop is under way (a progress line). Each
    mode and each signal once (each case waits for a progress line, 5 s of wall time): the
    other two pairs take the same paths, as the command line turns either signal into one
    exception and either mode stops between two chunks of the compiled loop."""
    overrides, periods, every = MID_RUN[mode]
    path = _scenario_file(tmp_path, *overrides)
    proc = subprocess.Popen(
        [sys.executable, "-m", "iiwa_coop.cli", "run", str(path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        err = stderr_until(proc, _loop_under_way)
        proc.send_signal(signum)
        err += stderr_rest(proc)
    finally:
        proc.kill()
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert f"stopped: interrupted by {name}" in err
    summary = _assert_complete(_run_folder(tmp_path), "interrupted", every)
    assert 0 < summary["steps"] < periods
    assert summary["simulated_s"] == pytest.approx(summary["steps"] * 0.001)


# ----------------------------------------------------------------------------- safe writes


def test_a_failed_rewrite_leaves_the_old_file_whole(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    outputs.write_json(target, {"status": "completed", "steps": 10})

    def broken_disk(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(outputs.os, "fsync", broken_disk)
    with pytest.raises(OSError, match="Input/output"):
        outputs.write_json(target, {"status": "interrupted", "steps": 3})
    assert json.loads(target.read_text()) == {"status": "completed", "steps": 10}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_an_interrupted_first_write_leaves_no_file(tmp_path, monkeypatch):
    def half_then_stop(handle, **arrays):
        handle.write(b"PK\x03\x04 half an archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(outputs.np, "savez_compressed", half_then_stop)
    with pytest.raises(KeyboardInterrupt):
        outputs.write_npz(tmp_path / "timeseries.npz", {"t": np.arange(3.0)})
    assert list(tmp_path.iterdir()) == []


class _Stop(Exception):
    pass


def _raise_stop(signum, frame):
    raise _Stop(signum)


def test_a_signal_during_a_write_waits_for_the_write(tmp_path, monkeypatch):
    """SIGTERM arriving halfway through the archive: the file is finished, renamed, and
    only then is the signal delivered."""
    signal.signal(signal.SIGTERM, _raise_stop)
    real = np.savez_compressed

    def signalled_midway(handle, **arrays):
        handle.write(b"")
        os.kill(os.getpid(), signal.SIGTERM)
        real(handle, **arrays)

    monkeypatch.setattr(outputs.np, "savez_compressed", signalled_midway)
    target = tmp_path / "timeseries.npz"
    with pytest.raises(_Stop):
        outputs.write_npz(target, {"t": np.arange(1000.0)})
    with np.load(target) as npz:
        assert np.array_equal(npz["t"], np.arange(1000.0))
    assert signal.getsignal(signal.SIGTERM) is _raise_stop


def test_signals_deferred_delivers_after_the_block():
    signal.signal(signal.SIGTERM, _raise_stop)
    reached = False
    with pytest.raises(_Stop), outputs.signals_deferred():
        os.kill(os.getpid(), signal.SIGTERM)
        reached = True
    assert reached


def test_a_run_never_reuses_a_folder(tmp_path, monkeypatch):
    monkeypatch.setattr(outputs.time, "strftime", lambda fmt: "20260101-000000")
    taken = tmp_path / "circle10-20260101-000000"
    taken.mkdir()
    (taken / "summary.json").write_text("earlier run")
    first = outputs.new_run_folder(tmp_path, "circle10")
    second = outputs.new_run_folder(tmp_path, "circle10")
    assert first.name == "circle10-20260101-000000-1"
    assert second.name == "circle10-20260101-000000-2"
    assert (taken / "summary.json").read_text() == "earlier run"
    assert list(first.iterdir()) == [] and list(second.iterdir()) == []


# ----------------------------------------------------------------------------- determinism


def test_the_same_scenario_repeats_bit_for_bit_with_random_faults(tmp_path):
    faults = [
        {"type": "packet_loss", "probability": 0.2},
        {"type": "sensor_noise", "std": 1e-4},
    ]
    folders = [
        run_scenario(_scenario("duration=1", faults=faults, out=tmp_path / "runs")).folder
        for _ in range(2)
    ]
    summaries = []
    for folder in folders:
        summary = json.loads((folder / "summary.json").read_text())
        for timing in ("wall_time_s", "startup_s", "realtime_factor", "plots_s", "video_s"):
            summary.pop(timing)
        summary.pop("total_s")
        summaries.append(summary)
    assert summaries[0] == summaries[1]
    assert summaries[0]["tracking_error_max_m"] > 0
    with np.load(folders[0] / "timeseries.npz") as a, np.load(folders[1] / "timeseries.npz") as b:
        assert a.files == b.files and "ee_pos_measured" in a.files
        for name in a.files:
            assert np.array_equal(a[name], b[name]), name
    other_seed = simulate(_scenario("duration=0.2", "seed=2", faults=faults))
    with np.load(folders[0] / "timeseries.npz") as a:
        assert not np.array_equal(other_seed.series["messages_lost"], a["messages_lost"][:200])


# -------------------------------------------------------------------------- end warnings


def test_infeasible_periods_give_one_warning_at_the_end():
    s = _scenario("duration=0.01")
    infeasible = np.zeros((10, 10), bool)
    infeasible[4:7, 9] = True
    infeasible[6, 2] = True
    rollout = Rollout(s, {"t": np.arange(10) * 1e-3, "infeasible": infeasible})
    assert completion_warnings(rollout) == [
        "the QP (12) was infeasible in 3 of 10 recorded control periods (first at t = 0.004 s; "
        "arms [3, 10]): the joint bounds could not give the task velocity there, so tracking "
        "is not guaranteed; slow the trajectory or widen arms.velocity_limits / "
        "arms.joint_limits"
    ]
    assert completion_warnings(Rollout(s, {"t": np.arange(3.0)})) == []


def test_mujoco_names_the_warning_it_counts():
    """Guards _warning_place: MuJoCo's lastinfo of BADQVEL is the dof index."""
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint/><geom size='0.1'/></body></worldbody></mujoco>"
    )
    data = mujoco.MjData(model)
    data.qvel[0] = np.nan
    mujoco.mj_step(model, data)
    warning = data.warning[mujoco.mjtWarning.mjWARN_BADQVEL]
    assert warning.number == 1 and warning.lastinfo == 0


def test_record_every_keeps_every_nth_period_and_the_series_aligned():
    rollout = simulate(_scenario("duration=0.1", "output.record_every=7"))
    assert np.allclose(rollout.series["t"], np.arange(0, 100, 7) * 1e-3)
    assert {len(v) for k, v in rollout.series.items() if k != "arm_pairs"} == {15}
