"""The compiled run loop (iiwa_coop.run.compiled) against the reference loop, on what
takes other compiled specializations or other paths through it: the pose task, hold,
every fault type, switching topologies, and the shipped scenarios; the same periods to
the bit (the core cases: tests/test_compiled_loop.py, whose helpers these use). Those that
take the pose task's kernel specialization are in the slow tier, so that the quick tier
compiles the position task's and ``hold``'s alone."""

from __future__ import annotations

import json

import pytest

from iiwa_coop.errors import ConfigError
from iiwa_coop.run.sim import simulate
from tests.conftest import SCENARIOS, load_raw
from tests.test_compiled_loop import EVERY_FAULT_IN_1_S, _assert_same, _compiled_run, _scenario

HOLD_CASES = {
    "hold": ("circle10", ["duration=0.4", "controller.method=hold"]),
    "hold, physics": ("circle10", ["mode=physics", "duration=0.4", "controller.method=hold"]),
    "hold, the pose task": ("circle10_pose", ["duration=0.4", "controller.method=hold"]),
    "hold, the pose task, physics": (
        "tray6",
        ["mode=physics", "duration=0.4", "controller.method=hold"],
    ),
}


@pytest.mark.parametrize(("name", "overrides"), HOLD_CASES.values(), ids=HOLD_CASES.keys())
def test_hold_runs_the_same_in_both_loops(name, overrides):
    """``hold`` (zero joint velocity, no controller: the loop's floor), on either task: the
    rows, the physics and the actuators as the reference loop writes them."""
    s = _scenario(name, *overrides)
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled > 0.5 * rollout.control_steps
    assert "vhat" not in rollout.series
    _assert_same(simulate(s, loop="reference"), rollout)


PINV_CASES = {
    "pinv, infeasible": ("circle10", ["duration=3.2", "seed=0", "controller.method=pinv"]),
    "pinv, physics": ("circle10", ["mode=physics", "duration=0.5", "controller.method=pinv"]),
}
"""(The pose task's foil, checked by hand to the bit, would compile a kernel of its own.)"""


@pytest.mark.slow  # the foil's kernel specialization
@pytest.mark.parametrize(("name", "overrides"), PINV_CASES.values(), ids=PINV_CASES.keys())
def test_the_pinv_foil_runs_the_same_in_both_loops(name, overrides):
    """``pinv`` (the clipped pseudo-inverse in place of the RNN): the commands, the QPs'
    residuals and certificates (seed 0: arm 10's QP infeasible from 2.955 s, its clipped
    commands unsure, decided by daqp after the chunk) and the multipliers it does not
    have, as the reference loop writes them."""
    s = _scenario(name, *overrides)
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled == rollout.control_steps - 1
    assert not rollout.series["lam"].any()
    assert rollout.series["infeasible"].any() == ("seed=0" in overrides)
    _assert_same(simulate(s, loop="reference"), rollout)


POSE_CASES = {
    "circle10_pose kinematic": ("circle10_pose", ["duration=0.5"]),
    "circle10_pose physics": ("circle10_pose", ["mode=physics", "duration=0.5"]),
    "tray6 physics, no feedback": (
        "tray6",
        ["mode=physics", "duration=0.4", "controller.method=no_feedback"],
    ),
}


@pytest.mark.slow  # the pose task's kernel specialization, as in the two tests below
@pytest.mark.parametrize(("name", "overrides"), POSE_CASES.values(), ids=POSE_CASES.keys())
def test_the_pose_task_runs_the_same_in_both_loops(name, overrides):
    """The 6-D task: the flanges' rotations and the Jacobians' rotational rows sensed, the
    pose reference and displacements, the rotational feedback, and the rotational series
    recorded, as the reference loop does them."""
    s = _scenario(name, *overrides)
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled > 0.5 * rollout.control_steps
    assert "omega_hat" in rollout.series
    _assert_same(simulate(s, loop="reference"), rollout)


# rhodonea6's switch (Fig. 4a -> 4b) at 0.3 s, and back to the ring at 0.6 s.
TWO_SWITCHES = "topology.switches=" + json.dumps([
    {"at": 0.3, "edges": [[1, 3], [3, 5], [5, 1], [2, 4], [4, 6], [6, 2], [1, 2]],
     "leaders": [2, 6]},
    {"at": 0.6, "edges": [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]], "leaders": [1, 3]},
])  # fmt: skip
NETWORK_CASES = {
    "every fault, kinematic": ("circle10_faults", ["duration=1.0", EVERY_FAULT_IN_1_S]),
    "every fault, physics": (
        "circle10_faults",
        ["mode=physics", "duration=1.0", EVERY_FAULT_IN_1_S],
    ),
    "every fault, first-order hold, every 3rd period recorded": (
        "circle10_faults",
        ["duration=1.0", EVERY_FAULT_IN_1_S, "observer.hold=first_order", "output.record_every=3"],
    ),
    "every fault, the pose task": ("circle10_pose", ["duration=1.0", EVERY_FAULT_IN_1_S]),
    "every fault, hold": (
        "circle10_faults",
        ["mode=physics", "duration=1.0", EVERY_FAULT_IN_1_S, "controller.method=hold"],
    ),
    "two switches": ("rhodonea6", ["mode=physics", "duration=0.9", TWO_SWITCHES]),
    "two switches, first-order hold, centralized": (
        "rhodonea6",
        ["duration=0.9", TWO_SWITCHES, "observer.hold=first_order",
         "controller.method=centralized"],
    ),
}  # fmt: skip


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        pytest.param(*v, id=k, marks=[pytest.mark.slow] * ("pose" in k))
        for k, v in NETWORK_CASES.items()
    ],
)
def test_faults_and_switches_run_the_same_in_both_loops(name, overrides):
    """Packet loss (its draws taken ahead from the fault's own generator), a link down, a
    delay, a lost leader, sensor noise (drawn ahead too), a stuck joint, and switching
    topologies (the hold restarts at a switch): the same periods, messages and recorded
    fault series as the reference loop's."""
    s = _scenario(name, *overrides)
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled > 0.5 * rollout.control_steps
    _assert_same(simulate(s, loop="reference"), rollout)


@pytest.mark.slow  # circle10_pose and tray6: the pose task's kernel specialization
@pytest.mark.parametrize("mode", ["kinematic", "physics"])
def test_every_shipped_scenario_runs_the_same_in_both_loops(mode):
    """Each shipped scenario, 0.3 s: the compiled loop where it covers the scenario, the
    reference loop elsewhere; the same rollout. (crowded8, whose avoidance takes a kernel
    specialization of its own: tests/test_compiled_avoidance.py, in both modes.)"""
    covered = []
    for path in sorted(SCENARIOS.glob("*.yaml")):
        if path.stem == "crowded8":
            continue
        try:
            s = _scenario(path.stem, "duration=0.3", f"mode={mode}")
        except ConfigError:  # a fault or switch after 0.3 s: both take the reference loop
            raw = load_raw(path.stem)
            assert raw.get("faults") or raw["topology"].get("switches"), path.stem
            continue
        rollout, periods_compiled = _compiled_run(s)
        _assert_same(simulate(s, loop="reference"), rollout)
        if periods_compiled:
            covered.append(path.stem)
    assert covered == ["circle10", "circle10_pose", "ring100", "tray6"]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "mode"),
    [("circle10_faults", "kinematic"), ("circle10_faults", "physics"), ("rhodonea6", "kinematic")],
)
def test_the_shipped_fault_and_switch_scenarios_run_the_same_in_both_loops(name, mode):
    """circle10_faults (its six faults) in both modes and rhodonea6 (its switch at 5 s),
    whole: the compiled loop runs them as the reference loop does."""
    s = _scenario(name, f"mode={mode}")
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled > 0.5 * rollout.control_steps
    _assert_same(simulate(s, loop="reference"), rollout)
