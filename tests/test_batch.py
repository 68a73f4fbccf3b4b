"""run_batch: K runs of one scenario on T threads, each equal to the run made alone."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from iiwa_coop.errors import ConfigError, UsageError
from iiwa_coop.run import batch, sim
from iiwa_coop.run.batch import batch_scenarios, run_batch
from iiwa_coop.run.sim import simulate
from tests.conftest import SCENARIOS

CIRCLE10 = SCENARIOS / "circle10.yaml"
QUIET = ["output.video=false", "output.plots=false"]


def _assert_same(alone, batched) -> None:
    assert (batched.status, batched.message) == (alone.status, alone.message)
    assert batched.control_steps == alone.control_steps
    assert batched.series.keys() == alone.series.keys()
    for name, values in alone.series.items():
        np.testing.assert_array_equal(batched.series[name], values, err_msg=name, strict=True)


RUNS = [
    ["mode=kinematic", "duration=0.4", "seed=0", *QUIET],
    ["mode=kinematic", "duration=0.4", "seed=3", "controller.k=5", *QUIET],
    ["mode=kinematic", "duration=0.4", "observer.k2=25", "trajectory.radius=0.08", *QUIET],
    ["mode=physics", "duration=0.3", "seed=2", *QUIET],
    ["mode=physics", "duration=0.3", "arms.ring_radius=1.3", *QUIET],  # a scene of its own
    ["mode=kinematic", "duration=0.3", "controller.method=qp", *QUIET],  # the Python loop
]


@pytest.mark.parametrize("threads", [1, 2])
def test_a_batch_equals_its_runs_made_alone(threads):
    batched = run_batch(CIRCLE10, RUNS, threads=threads)
    alone = [simulate(s) for s in batch_scenarios(CIRCLE10, RUNS)]
    assert len(batched) == len(RUNS)
    for one, other in zip(alone, batched, strict=True):
        _assert_same(one, other)


def test_runs_that_share_a_model_share_one_scene(monkeypatch):
    built = []
    real = batch.prepare_scene

    def counting(s):
        built.append(s.arms.ring_radius)
        return real(s)

    monkeypatch.setattr(batch, "prepare_scene", counting)
    gains = [["duration=0.02", *QUIET, f"controller.k={k}"] for k in (1, 5, 10, 20)]
    run_batch(CIRCLE10, gains, threads=2)
    assert built == [1.2]  # (a seed moves the start, whose pose the scene's welds hold)


def test_bad_input_in_any_run_is_refused_before_any_run(monkeypatch):
    ran = []
    monkeypatch.setattr(batch, "simulate", lambda *a, **k: ran.append(a))
    with pytest.raises(ConfigError, match=r"^run 1: controller.k: got -1"):
        run_batch(CIRCLE10, [["duration=0.02"], ["controller.k=-1"]])
    assert ran == []


def test_a_stop_ends_every_run_with_what_it_recorded(monkeypatch):
    """SIGINT from inside a run's third chunk: the batch's thread holds it, every run
    stops between two chunks (or at its first period), interrupted, its rows whole, and
    run_batch returns."""
    real = sim.run_periods
    calls = []

    def signalled(*args):
        calls.append(args[0])
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return real(*args)

    monkeypatch.setattr(sim, "run_periods", signalled)
    monkeypatch.setattr(batch, "COMPILE_PAYS_PERIODS", 1)  # the compiled loop, cached or not
    runs = [["mode=kinematic", "duration=5", *QUIET, f"seed={k}"] for k in range(4)]
    rollouts = run_batch(CIRCLE10, runs, threads=2)
    assert {r.status for r in rollouts} == {"interrupted"}
    for rollout in rollouts:
        assert rollout.stop_signal == "SIGINT"
        assert len(rollout.series.get("t", ())) == rollout.control_steps < 5000


def test_recorders_that_together_pass_the_memory_limit_are_refused(monkeypatch):
    """Each run alone fits; the 40 rollouts held together would not."""
    from iiwa_coop.config import checks

    one = checks.estimate_cost(batch_scenarios(CIRCLE10, [["duration=1"]])[0])["recorder_bytes"]
    monkeypatch.setattr(batch, "cost_limits", lambda: {"recorder_bytes": 10 * one})
    with pytest.raises(ConfigError, match="recorders together"):
        run_batch(CIRCLE10, [["duration=1", f"controller.k={k}"] for k in range(40)])


@pytest.mark.parametrize("threads", [0, -1, 1.5])
def test_a_thread_count_below_one_is_a_usage_error(threads):
    with pytest.raises(UsageError, match="threads"):
        run_batch(CIRCLE10, [["duration=0.02"]], threads=threads)
