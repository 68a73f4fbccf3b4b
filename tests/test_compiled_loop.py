"""The compiled run loop (iiwa_coop.run.compiled) against the reference loop: the same
periods to the bit, on every recorded series, the status and the counters; MuJoCo's C API
reached through the bindings' addresses, checked, and the fallback when it is not."""

from __future__ import annotations

import json
import random
import warnings

import mujoco
import numpy as np
import pytest

from iiwa_coop.config import apply_override, parse_scenario
from iiwa_coop.config.checks import RNN_STEPS_CAP_PER_ARM, check_cost
from iiwa_coop.control.rnn import MAX_STEPS_PER_ARM
from iiwa_coop.errors import ConfigError, UsageError
from iiwa_coop.results.metrics import summarize
from iiwa_coop.run import compiled, sim
from iiwa_coop.run.assemble import assemble, build_fault_plan, build_scene_checked, build_schedule
from iiwa_coop.run.sim import Simulation, simulate
from iiwa_coop.world.capi import c_api_problem
from tests.conftest import load_raw
from tests.test_hostile_fuzz import _base, mutate

KINEMATIC = ["mode=kinematic", "output.video=false", "output.plots=false"]


def _scenario(name: str = "circle10", *overrides: str):
    raw = load_raw(name)
    for item in [*KINEMATIC, *overrides]:
        apply_override(raw, item)
    return parse_scenario(raw)[0]


def _compiled_run(s, scene=None):
    """``simulate(s, scene, loop="compiled")`` (the compiled loop where it covers s), and
    how many periods the compiled loop ran."""
    counts = []
    real = Simulation.run

    def run(self, *args):
        try:
            real(self, *args)
        finally:
            counts.append(self.periods_compiled)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Simulation, "run", run)
        rollout = simulate(s, scene=scene, loop="compiled")
    return rollout, counts[-1]  # the run's own (the reachable start's search runs its own)


def _assert_same(reference, rollout) -> None:
    assert (rollout.status, rollout.message) == (reference.status, reference.message)
    assert rollout.control_steps == reference.control_steps
    assert rollout.unrecorded_infeasible_periods == reference.unrecorded_infeasible_periods
    assert rollout.step_cap_periods == reference.step_cap_periods
    assert rollout.closest == reference.closest
    assert rollout.series.keys() == reference.series.keys()
    for name, values in reference.series.items():
        np.testing.assert_array_equal(rollout.series[name], values, err_msg=name, strict=True)


CASES = {
    "paper": ["duration=1.5"],
    "no feedback": ["duration=0.6", "controller.method=no_feedback"],
    "infeasible, winding up": ["duration=1.2", "seed=0"],
    "every 7th period recorded": ["duration=0.9", "output.record_every=7"],
    "least squares": ["duration=0.7", "controller.infeasible=least_squares"],
    "first-order hold": ["duration=0.5", "observer.hold=first_order"],
    "zero-order hold": ["duration=0.5", "observer.hold=zero_order"],
    "2 ms periods": ["duration=0.8", "control_dt=0.002", "timestep=0.002"],
    "physics": ["mode=physics", "duration=0.6"],
    "physics, rigid grasps": ["mode=physics", "duration=0.4", "payload.grasp=rigid"],
    "physics, two steps a period": ["mode=physics", "duration=0.4", "timestep=0.0005"],
    "physics, every 3rd period recorded": ["mode=physics", "duration=0.4", "output.record_every=3"],
    "physics, infeasible": ["mode=physics", "duration=1.2", "seed=0"],
}
EXPLODING = ["duration=0.6", "arms.velocity_limits=[-90, 90]", "controller.alpha=2000"]


THROWN = ["mode=physics", "arms.actuator_kv=1e12", "timestep=0.02", "control_dt=0.02"]
DIVERGING = {
    "a command past the speed check": ([*EXPLODING, "controller.k=3000"], "state exploded"),
    "a joint thrown past its bound": ([*THROWN, "duration=1"], "outside arms.joint_limits"),
}


@pytest.mark.parametrize(("overrides", "message"), DIVERGING.values(), ids=DIVERGING.keys())
def test_a_diverging_run_ends_as_in_the_reference_loop(overrides, message):
    """A feedback gain that the period cannot carry (kinematic: the command passes
    50 rad/s), and a servo so stiff that a joint overshoots its bound (physics: the speed
    bounds (12c) are empty, the RNN's check fails): the compiled periods run until that
    period, which is handed over and failed in Python, its row kept where the reference
    keeps it."""
    s = _scenario("circle10", *overrides)
    rollout, periods_compiled = _compiled_run(s)
    assert rollout.status == "diverged" and message in rollout.message
    assert 0 < periods_compiled < rollout.control_steps
    _assert_same(simulate(s, loop="reference"), rollout)


def _every_fault(first_s: float) -> str:
    """circle10_faults' six faults as an override, their windows (within its 10 s) scaled
    to a tenth and moved to start at ``first_s``."""
    return "faults=" + json.dumps([
        {"type": "packet_loss", "probability": 0.2},
        {"type": "link_down", "edge": [4, 9], "from": first_s + 0.2, "to": first_s + 0.4},
        {"type": "delay", "steps": 3, "from": first_s + 0.4, "to": first_s + 0.5},
        {"type": "leader_loss", "arm": 5, "at": first_s + 0.6},
        {"type": "sensor_noise", "std": 5.0e-5, "from": first_s + 0.7, "to": first_s + 0.8},
        {"type": "actuator_fault", "arm": 2, "joint": 1, "from": first_s + 0.85,
         "to": first_s + 0.9},
    ])  # fmt: skip


EVERY_FAULT_IN_1_S = _every_fault(0.0)


# Without the formation feedback, seed 0 drives arms into QPs (12) that have no solution
# from about 3.1 s: daqp proves it in Python, period by period.
INFEASIBLE_FROM_3_1_S = ["duration=4.0", "controller.k=0", "seed=0"]
EVERY_FAULT_AFTER_3_2_S = _every_fault(3.0)  # while that run's QPs are infeasible


def test_faults_in_the_periods_handed_over_run_the_same_in_both_loops(monkeypatch):
    """Without room for unsure arms (UNSURE_ROOM 0), periods whose QPs are infeasible are
    handed to Python after their controller ran compiled (880 of them here): the draws
    taken ahead are spent only up to the period handed over, its noisy measurement and its
    stuck joint recorded as the reference records them."""
    monkeypatch.setattr(sim, "UNSURE_ROOM", 0)
    s = _scenario("circle10_faults", *INFEASIBLE_FROM_3_1_S, EVERY_FAULT_AFTER_3_2_S)
    rollout, periods_compiled = _compiled_run(s)
    handed_over = rollout.control_steps - 1 - periods_compiled
    assert 0.15 * rollout.control_steps < handed_over < 0.5 * rollout.control_steps
    _assert_same(simulate(s, loop="reference"), rollout)


def test_the_draws_taken_ahead_are_those_the_python_loop_draws():
    """Two chunks' packet-loss and sensor-noise draws taken ahead
    (FaultPlan.draw_ahead), against a second plan asked step by step (lost,
    sensor_noise), and the generators left by FaultPlan.spend where that plan's are."""
    s = _scenario("circle10_faults", "duration=1.0", EVERY_FAULT_IN_1_S)
    plan, alone = (build_fault_plan(s, build_schedule(s)) for _ in range(2))
    assert plan is not None and alone is not None
    table = plan.table(compiled.CHUNK_PERIODS)
    for first, last, ran in [(690, 889, 750), (751, 950, 950)]:
        plan.draw_ahead(table, first, last)
        for step in range(first, ran + 1):
            lost, noise = alone.lost(step), alone.sensor_noise(step)
            assert lost is not None
            drawn = table.loss_draws[0, step - first] < 0.2
            np.testing.assert_array_equal(drawn, lost, strict=True)
            if noise is not None:
                row = step - max(700, first)
                np.testing.assert_array_equal(5.0e-5 * table.noise_draws[0, row], noise)
        plan.spend(first, ran)
    for mine, theirs in zip(plan._rngs, alone._rngs, strict=True):
        assert mine.bit_generator.state == theirs.bit_generator.state


SPECIALIZED = {"least squares"}
"""Cases that take a kernel specialization of their own (the resolved RNN's slack): in the
slow tier, so that the quick tier compiles the position task's and ``hold``'s alone."""


@pytest.mark.parametrize(
    "overrides",
    [
        pytest.param(v, id=k, marks=[pytest.mark.slow] * (k in SPECIALIZED))
        for k, v in CASES.items()
    ],
)
def test_the_compiled_loop_runs_the_reference_loops_periods_to_the_bit(overrides):
    """circle10 in kinematic and physics mode, with what changes a period's path through
    the loop:
    QPs the certificate leaves unsure (handed over to daqp in Python), the infeasible
    seed, rows skipped, the resolved RNN's slack (least squares), the observer's holds,
    and the period."""
    s = _scenario("circle10", *overrides)
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled > 0.5 * rollout.control_steps
    _assert_same(simulate(s, loop="reference"), rollout)


def test_a_physics_run_whose_arms_collide_records_the_contact_forces_as_the_reference():
    """circle10's bases on the 0.97 m ring: arm 3 runs into arm 4 from about 4.2 s, and
    the contact forces (``mj_contactForce`` on the contacts in MuJoCo's arena, read through
    mjData's offsets) are the reference loop's to the bit."""
    s = _scenario("circle10", "mode=physics", "arms.ring_radius=0.97", "duration=4.4")
    rollout, periods_compiled = _compiled_run(s)
    assert rollout.series["contact_force_n"].max() > 1.0
    assert periods_compiled > 0.8 * rollout.control_steps
    _assert_same(simulate(s, loop="reference"), rollout)


@pytest.mark.slow  # the resolved RNN's kernel specialization (SPECIALIZED)
def test_a_centring_run_at_the_reachable_start_is_certified_and_runs_compiled():
    """The reachable start with centring and least squares (sweeps/clearance200.yaml): the
    RNN's point misses (12b) by up to 0.1 m/s and its least-norm correction leaves the box
    in every period (until 2026-12-24 each was handed to daqp), but the correction over
    the joints left free certifies every arm (qp.certify): every period runs compiled, the
    same rollout."""
    s = _scenario(
        "circle10",
        "duration=0.4",
        "arms.initial_joints.reachable=true",
        "controller.redundancy=centring",
        "controller.infeasible=least_squares",
    )
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled == rollout.control_steps - 1
    _assert_same(simulate(s, loop="reference"), rollout)


@pytest.mark.parametrize(("steps_per_period", "capped"), [(15_000, 0), (25_000, 6)])
def test_periods_at_the_rnns_step_cap_are_counted_the_same_in_both_loops(steps_per_period, capped):
    """``controller.rnn_step`` of a period over 25 000: each arm takes at least 25 000
    exact steps a period, past the cap of 20 000 (rnn.MAX_STEPS_PER_ARM), so each of the 6
    periods counts, in the summary and in a warning; over 15 000 (and a few switches),
    none does. The compiled loop counts as the reference loop does, and two runs of one plan
    count each its own."""
    assert RNN_STEPS_CAP_PER_ARM == MAX_STEPS_PER_ARM  # the scenario checks' copy
    s = _scenario("circle10", "duration=0.006", f"controller.rnn_step={1e-3 / steps_per_period}")
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled == 5
    _assert_same(simulate(s, loop="reference"), rollout)
    assert summarize(rollout)["rnn_step_cap_periods"] == rollout.step_cap_periods == capped
    warned = [w for w in rollout.warnings if "exact steps per arm" in w]
    assert len(warned) == (capped > 0)
    plan = assemble(s)  # its controller counts afresh in each run
    assert [simulate(plan, loop="reference").step_cap_periods for _ in "ab"] == [capped] * 2


@pytest.mark.parametrize(
    "room, every, handed_over",
    [(compiled.UNSURE_ROOM, 1, 0), (0, 1, 889), (40, 1, 18), (compiled.UNSURE_ROOM, 3, 0)],
)
def test_infeasible_periods_are_decided_after_their_chunk(monkeypatch, room, every, handed_over):
    """Periods whose QPs (12) have no solution leave their certificate unsure; their arms
    are decided by daqp after the chunk (889 periods here, each with an infeasible arm),
    into their rows or, every 3rd period recorded, the count of the others. Where the
    room for them (UNSURE_ROOM) runs out, a period is handed to Python, which decides it
    (all of them without room). Every way, the run equals the reference."""
    monkeypatch.setattr(sim, "UNSURE_ROOM", room)
    s = _scenario("circle10", *INFEASIBLE_FROM_3_1_S, f"output.record_every={every}")
    rollout, periods_compiled = _compiled_run(s)
    _assert_same(simulate(s, loop="reference"), rollout)
    assert rollout.control_steps - 1 - periods_compiled == handed_over
    infeasible = rollout.series["infeasible"].any(axis=1).sum()
    assert infeasible + rollout.unrecorded_infeasible_periods == 889


def test_a_state_whose_sensing_fails_is_reported_as_the_reference_loop_reports_it(
    monkeypatch,
):
    """A NaN joint written into the state before the third chunk: that chunk hands its
    first period back before anything of it ran, and the Python loop fails it as its own."""
    s = _scenario("circle10", "duration=1.0")
    calls = []
    real = sim.run_periods

    def poisoned(first, last, *args):
        calls.append(first)
        if len(calls) == 3:
            state = args[7]  # the LoopState, after dt_s .. reference
            state.qpos[state.qpos_adr[2, 0]] = np.nan
        return real(first, last, *args)

    monkeypatch.setattr(sim, "run_periods", poisoned)
    rollout, _ = _compiled_run(s)
    assert rollout.status == "diverged"
    assert rollout.message == f"t = {calls[2] * 0.001:.4f} s: NaN in the measured state of arm 3"
    assert rollout.control_steps == calls[2] == len(rollout.series["t"])


@pytest.mark.slow
def test_50_random_valid_scenarios_run_the_same_in_both_loops():
    """The fuzz test's mutations of a kinematic circle10 (tests/test_hostile_fuzz.py),
    those that parse, pass the cost check and take well under a second, 0.3 s each."""
    rng = random.Random(20261224)
    base = _base() | {"duration": 0.3}
    checked = covered = 0
    while checked < 50:
        try:
            s = parse_scenario(mutate(base, rng))[0]
            check_cost(s)
        except ConfigError:
            continue
        if s.duration > 0.3 or s.controller.eps < 1e-7:  # seconds each (the RNN's steps ~ 1/eps)
            continue
        scene = build_scene_checked(s)
        rollout, periods_compiled = _compiled_run(s, scene)
        _assert_same(simulate(s, scene=scene, loop="reference"), rollout)
        checked += 1
        covered += periods_compiled > 0
    assert covered >= 25


def test_the_c_api_answers_through_the_bindings_addresses():
    assert c_api_problem() is None


def test_a_wrong_address_is_caught():
    """A data address that is another MjData's: the call moves that one, not the view."""
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    other = mujoco.MjData(model)

    def wrong(obj):
        return other._address if isinstance(obj, mujoco.MjData) else obj._address

    assert "did not move the Python view" in c_api_problem(wrong)


def test_bindings_without_addresses_are_caught():
    def missing(obj):
        raise AttributeError(f"'{type(obj).__name__}' object has no attribute '_address'")

    assert "not reachable from compiled code" in c_api_problem(missing)


@pytest.fixture
def c_api_check():
    compiled.c_api_ready.cache_clear()
    yield
    compiled.c_api_ready.cache_clear()


def test_without_the_c_api_every_run_takes_the_reference_loop_after_one_warning(
    monkeypatch, c_api_check
):
    monkeypatch.setattr(compiled, "c_api_problem_once", lambda: "no _address here")
    s = _scenario("circle10", "duration=0.2")
    with pytest.warns(RuntimeWarning, match="the compiled run loop is off.*no _address here"):
        first, periods_compiled = _compiled_run(s)
    assert periods_compiled == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the check and its warning: once per process
        second, periods_compiled = _compiled_run(s)
    assert periods_compiled == 0
    _assert_same(first, second)


def _auto_run(s):
    rollout, _ = _compiled_run(s)  # the compiled loop compiled, or loaded, in this process
    counts = []
    real = Simulation.run

    def run(self, *args):
        real(self, *args)
        counts.append(self.periods_compiled)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Simulation, "run", run)
        auto = simulate(s)
    _assert_same(rollout, auto)
    return counts[-1]


def test_auto_takes_the_compiled_loop_once_its_kernel_is_compiled():
    assert _auto_run(_scenario("circle10", "duration=0.3")) > 0


def test_auto_leaves_a_short_run_to_the_reference_loop_until_the_kernel_is_cached(
    monkeypatch,
):
    """Not yet compiled, nor in numba's cache: a run shorter than COMPILE_PAYS_PERIODS
    takes the reference loop (its first run is not slowed by the compile), a longer one
    compiles the kernel."""
    monkeypatch.setattr(compiled, "is_compiled", lambda kernel, args: False)
    s = _scenario("circle10", "duration=0.3")
    assert _auto_run(s) == 0
    monkeypatch.setattr(compiled, "COMPILE_PAYS_PERIODS", 300)
    assert _auto_run(s) > 0


def test_is_compiled_reads_numbas_cache_index():
    """The compiled loop's kernel, once compiled with its cache on, is found in the index
    of a fresh dispatcher of the same function, as numba would load it; a new signature is
    not."""
    from iiwa_coop.jit import is_compiled

    kernel = compiled.all_finite
    kernel(np.zeros(3))
    fresh = type(kernel)(kernel.py_func, targetoptions=kernel.targetoptions)
    fresh.enable_caching()
    assert is_compiled(fresh, (np.zeros(3),))
    assert not is_compiled(fresh, (np.zeros((2, 2, 2, 2), dtype=np.int8),))


def test_the_reference_loop_is_asked_for_by_name():
    s = _scenario("circle10", "duration=0.05")
    with pytest.raises(UsageError, match="loop"):
        simulate(s, loop="fast")


def test_a_long_run_says_it_compiles_the_compiled_loop(monkeypatch):
    """With the controller cached but nothing of the compiled loop: a run long enough to
    compile it says so; a short one and a run of another method do not."""
    from iiwa_coop.run import runner

    monkeypatch.setattr(runner, "compile_pending", lambda kernel=None: kernel is runner.run_periods)
    long = ["duration=400", "output.record_every=1000"]
    assert runner.compile_note(_scenario("circle10", *long)) == runner.LOOP_COMPILE_NOTE
    assert runner.compile_note(_scenario("circle10", "duration=10")) is None
    assert runner.compile_note(_scenario("circle10", *long, "controller.method=qp")) is None
