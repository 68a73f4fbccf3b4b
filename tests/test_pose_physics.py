"""The physics targets of pose control through rigid welds, on circle10_pose.yaml
as shipped (10 s, physics): position within 1e-3 m, orientation within 5e-3 rad, no MuJoCo
warning, welds at the micrometre level, and an internal force at least ten times lower than
position-only control's on the same rigid grasps (measured: 0.86 N against 234 N)."""

from __future__ import annotations

import pytest

from iiwa_coop.config import load_scenario
from iiwa_coop.results.metrics import summarize
from iiwa_coop.run.sim import simulate
from tests.conftest import SCENARIOS

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def summaries() -> dict[str, dict]:
    out = {}
    for task in ("pose", "position"):
        sets = ["output.video=false", "output.plots=false", f"controller.task={task}"]
        s, _ = load_scenario(SCENARIOS / "circle10_pose.yaml", sets)
        out[task] = summarize(simulate(s))
    return out


def test_pose_control_tracks_the_pose_through_rigid_welds(summaries):
    m = summaries["pose"]
    assert m["status"] == "completed" and m["mujoco_warnings"] == 0
    assert m["payload_tracking_error_max_m"] <= 1e-3  # measured 7.3e-5
    assert m["tracking_error_max_m"] <= 1e-3  # 7.7e-5
    assert m["payload_orientation_error_max_rad"] <= 5e-3  # 1.9e-5
    assert m["orientation_error_max_rad"] <= 5e-3  # 1.9e-5
    assert m["weld_violation_max_m"] <= 1e-5  # 2.5e-6


def test_pose_control_squeezes_the_payload_ten_times_less_than_position_control(summaries):
    pose, position = summaries["pose"], summaries["position"]
    assert position["status"] == "completed" and position["mujoco_warnings"] == 0
    assert 10.0 * pose["internal_force_max_n"] <= position["internal_force_max_n"]
    assert 10.0 * pose["internal_torque_max_nm"] <= position["internal_torque_max_nm"]
    # position-only control turns the payload it cannot see: 2.1e-2 rad
    assert (
        position["payload_orientation_error_max_rad"]
        > 10 * pose["payload_orientation_error_max_rad"]
    )
