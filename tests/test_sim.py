"""The loop: the hold floor in physics mode, and kinematic mode's integration."""

from __future__ import annotations

import numpy as np
import pytest

from iiwa_coop.config import load_scenario
from iiwa_coop.results.metrics import summarize
from iiwa_coop.run.assemble import build_trajectory, scene_config
from iiwa_coop.run.sim import LOOP_PARTS, simulate
from iiwa_coop.trajectory import SAMPLE_BLOCK
from iiwa_coop.world.scene import build_scene
from tests.conftest import SCENARIOS


def _scenario(*overrides):
    return load_scenario(SCENARIOS / "circle10.yaml", ["output.video=false", *overrides])[0]


def test_hold_keeps_the_payload_still():
    s = _scenario("controller.method=hold", "duration=2")
    rollout = simulate(s)
    m = summarize(rollout)
    drift = np.linalg.norm(rollout.series["payload_pos"] - rollout.series["payload_pos"][0], axis=1)
    assert m["mujoco_warnings"] == 0
    assert m["stretch_max_m"] < 1e-4
    assert drift.max() < 1e-3  # the load torques hold its weight up
    assert rollout.series["t"].shape == (2000,)


def test_kinematic_mode_integrates_the_command():
    s = _scenario("mode=kinematic", "duration=0.2")
    series = simulate(s).series
    dt = s.control_dt
    np.testing.assert_allclose(
        series["q"][1:], series["q"][:-1] + dt * series["joint_vel_cmd"][:-1], atol=1e-12
    )


def test_recorded_flange_positions_are_mujocos(tmp_path):
    s = _scenario("mode=kinematic", "duration=0.05")
    series = simulate(s).series
    scene = build_scene(scene_config(s))
    data = scene.make_data()
    scene.set_arm_joints(data, series["q"][-1])
    np.testing.assert_allclose(scene.flange_positions(data), series["ee_pos"][-1], atol=1e-12)


def test_physics_follows_the_command_velocity():
    s = _scenario("duration=1")
    series = simulate(s).series
    lag = np.abs(series["qvel"][200:] - series["joint_vel_cmd"][200:]).max()
    assert lag < 0.05  # rad/s: velocity servos at kv = 100 track the RNN's command


@pytest.mark.parametrize("every", [1, 10])
def test_record_every(every):
    s = _scenario("mode=kinematic", "duration=0.1", f"output.record_every={every}")
    t = simulate(s).series["t"]
    assert len(t) == 100 // every
    np.testing.assert_allclose(t, np.arange(len(t)) * every * s.control_dt, atol=1e-15)


def test_record_every_still_counts_every_infeasible_period():
    # seed 0 goes infeasible from about 2.95 s (see scenarios/circle10.yaml)
    runs = {
        every: summarize(simulate(_scenario("mode=kinematic", "seed=0", "duration=3.2",
                                            f"output.record_every={every}")))
        for every in (1, 7)
    }  # fmt: skip
    assert runs[1]["infeasible_steps"] > 100
    assert runs[7]["infeasible_steps"] == runs[1]["infeasible_steps"]


def test_the_timing_hook_times_every_part_of_the_loop():
    """``part_times`` (the loop's public timing hook) holds every part, each spent, and
    together no more than the run's wall time."""
    parts: dict[str, float] = {}
    rollout = simulate(_scenario("duration=0.05"), part_times=parts)
    assert set(parts) == set(LOOP_PARTS)
    assert all(v > 0.0 for v in parts.values()), parts
    assert sum(parts.values()) <= rollout.wall_time_s


def test_the_recorded_path_is_the_trajectory_at_every_period():
    """The path is sampled a block of periods at a time (vectorised) for the controller and
    the recorder: it equals the trajectory asked at each period's time alone, across a
    block boundary."""
    s = _scenario("mode=kinematic", f"duration={(SAMPLE_BLOCK + 5) * 1e-3}")
    series = simulate(s).series
    path = build_trajectory(s)
    d_0 = np.array([path.displacement(t) for t in series["t"]])
    v_d = np.array([path.velocity(t) for t in series["t"]])
    np.testing.assert_allclose(series["r_d"], d_0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(series["v_d"], v_d, rtol=0, atol=1e-15)
