"""The paper's experiments end to end (Sec. V), on every control period of full 10 s runs.

circle10 (Sec. V-A) and rhodonea6 (Sec. V-C, topology switch at t = 5 s), kinematic mode
as in the paper and physics mode with the welded payload, plus the Fig. 3 finding that
removing the position feedback (eq. (8), k = 0) tracks worse.
"""

from __future__ import annotations

import numpy as np
import pytest

from iiwa_coop.config import load_scenario
from iiwa_coop.results.metrics import summarize, tracking_error
from iiwa_coop.run.sim import simulate
from tests.conftest import SCENARIOS

KINEMATIC_TRACKING_M = 1e-4  # the paper's Fig. 2(f) level
PHYSICS_TRACKING_M = 1e-3
PHYSICS_STRETCH_M = 1e-3
NO_VIDEO = ["output.video=false", "output.plots=false"]


def _run(name: str, *overrides: str):
    scenario, warnings = load_scenario(SCENARIOS / f"{name}.yaml", [*NO_VIDEO, *overrides])
    assert warnings == []
    rollout = simulate(scenario)
    assert rollout.status == "completed", rollout.message
    return rollout, summarize(rollout)


@pytest.fixture(scope="module")
def circle_kinematic():
    return _run("circle10", "mode=kinematic")


@pytest.fixture(scope="module")
def circle_physics():
    return _run("circle10", "mode=physics")


@pytest.fixture(scope="module", params=["kinematic", "physics"])
def rhodonea(request):
    return request.param, *_run("rhodonea6", f"mode={request.param}")


def test_circle10_kinematic_meets_the_papers_accuracy(circle_kinematic):
    _, m = circle_kinematic
    print({k: m[k] for k in ("tracking_error_max_m", "formation_error_max_m")})
    assert m["tracking_error_max_m"] <= KINEMATIC_TRACKING_M  # measured 1.9e-5 m
    assert m["joint_angle_excess_max_rad"] <= 1e-9
    assert m["joint_velocity_excess_max_rad_s"] <= 1e-9
    assert m["infeasible_steps"] == 0


def test_circle10_exercises_the_joint_bounds(circle_kinematic):
    rollout, _ = circle_kinematic
    q, (lo, hi) = rollout.series["q"], rollout.scenario.arms.joint_limits
    gap = np.minimum(hi - q, q - lo).min()
    assert 0.0 <= gap < 1e-3  # some joint reaches its bound and none crosses it


def test_circle10_physics_carries_the_payload(circle_physics):
    _, m = circle_physics
    assert m["mujoco_warnings"] == 0
    assert m["stretch_max_m"] <= PHYSICS_STRETCH_M  # measured 4.7e-6 m
    assert m["tracking_error_max_m"] <= PHYSICS_TRACKING_M  # measured 1.2e-4 m
    assert m["payload_tracking_error_max_m"] <= PHYSICS_TRACKING_M


def test_rhodonea6_holds_the_bounds_through_the_switch(rhodonea):
    mode, rollout, m = rhodonea
    bound = KINEMATIC_TRACKING_M if mode == "kinematic" else PHYSICS_TRACKING_M
    series = rollout.series
    switched = series["topology_index"] == 1
    assert switched.any() and series["t"][switched][0] == pytest.approx(5.0)
    leaders = np.flatnonzero(series["leaders"][switched][0]) + 1
    assert list(leaders) == [2, 6]
    after = tracking_error(series)[switched].max()
    assert after <= bound, (mode, after)  # measured 5.5e-5 (kinematic), 4.6e-4 m (physics)
    assert m["tracking_error_max_m"] <= bound
    if mode == "physics":
        assert m["stretch_max_m"] <= PHYSICS_STRETCH_M and m["mujoco_warnings"] == 0


def test_position_feedback_beats_eq_8(circle_kinematic):
    # Fig. 3: with k = 0 (eq. (8), the method of the paper's ref. [11]) the error drifts.
    _, with_feedback = circle_kinematic
    _, without = _run("circle10", "mode=kinematic", "controller.k=0")
    print(with_feedback["tracking_error_max_m"], without["tracking_error_max_m"])
    assert without["tracking_error_max_m"] > 20 * with_feedback["tracking_error_max_m"]  # 78x
