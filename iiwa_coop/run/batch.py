"""Many runs at once: K runs of one scenario, each with its own overrides (seed, initial
joints, gains, observer gains, trajectory parameters, faults, sensor noise), on T threads.

Runs whose scene is the same (overrides that leave the model alone: gains, observer gains,
the trajectory, faults; not a seed, whose start the scene's welds hold) share one compiled
``MjModel`` (:class:`SceneCache`, which a sweep's batch uses too); each run has its own
``MjData``, controller and recorder, and equals the run made alone, to the bit
(tests/test_batch.py). The compiled loop (:mod:`iiwa_coop.run.compiled`) releases Python's
lock for each chunk of control periods, and the clearance series for its one compiled
call, so the threads run those on as many cores; what a run does in Python (assembling,
its first period, the periods it hands back) takes turns. A batch
of :data:`~iiwa_coop.run.compiled.COMPILE_PAYS_PERIODS` periods or more compiles the
compiled loop if it is not in numba's cache yet; a smaller one takes it only from there.

A stop (SIGINT, SIGTERM) while the batch runs is held: every run under way stops between
two chunks and ends ``interrupted`` with what it recorded, as :func:`simulate` ends one,
and the runs not yet begun end at their first period; :func:`run_batch` then returns.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, wait

import yaml

from iiwa_coop.config import (
    Scenario,
    apply_override,
    load_scenario,
    parse_scenario,
    scenario_to_yaml,
)
from iiwa_coop.config.checks import check_cost, cost_limits
from iiwa_coop.errors import ConfigError, CostError, Terminated, UsageError
from iiwa_coop.results.outputs import DeferredSignals
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.run.compiled import COMPILE_PAYS_PERIODS
from iiwa_coop.run.runner import prepare_scene
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import Scene

WAIT_S = 0.05
"""How often the batch's own thread looks for a held stop (s)."""


class _RunStop(DeferredSignals):
    """One run's stop in a batch: marked by the batch's thread, which holds the signals;
    :meth:`deliver` raises it in the run's thread as the handler there would
    (KeyboardInterrupt; :class:`~iiwa_coop.errors.Terminated` for SIGTERM)."""

    def deliver(self) -> None:
        if self.pending:
            signum, self.pending = self.pending, 0
            self.delivered = signum
            raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt


class SceneCache:
    """The prepared scenes (:func:`~iiwa_coop.run.runner.prepare_scene`) of a batch's runs,
    one per scene (:func:`~iiwa_coop.run.assemble.scene_config`) and camera checked: a
    run whose scene is already here gets it, else it is built. Safe from several threads
    (one builds at a time); a build that raises is not kept, so each run that needs it
    raises as it would alone."""

    def __init__(self) -> None:
        self._scenes: dict[tuple[str, str | None], Scene] = {}
        self._lock = threading.Lock()

    def prepare(self, s: Scenario) -> Scene:
        """The scene of ``s``, built on first use (ConfigError as :func:`prepare_scene`)."""
        key = (repr(scene_config(s)), s.output.camera if s.output.video else None)
        with self._lock:
            if key not in self._scenes:
                self._scenes[key] = prepare_scene(s)
            return self._scenes[key]


def batch_scenarios(
    scenario: str | os.PathLike[str] | Scenario, overrides_per_run: Sequence[Sequence[str]]
) -> list[Scenario]:
    """The runs' scenarios: ``scenario`` (a YAML path or a parsed Scenario) with each run's
    ``--set`` overrides, each checked before any run begins (ConfigError, the run's index
    first in the key; also a cost past :func:`~iiwa_coop.config.checks.check_cost`'s
    limits, and recorders that together would take more than its memory limit)."""
    out, recorders = [], 0.0
    for k, overrides in enumerate(overrides_per_run):
        try:
            if isinstance(scenario, Scenario):
                raw = yaml.safe_load(scenario_to_yaml(scenario))
                for item in overrides:
                    apply_override(raw, item)
                s = parse_scenario(raw)[0]
            else:
                s = load_scenario(scenario, list(overrides))[0]
            recorders += check_cost(s)["recorder_bytes"]
        except ConfigError as err:
            raise type(err)(f"run {k}: {err.key}", err.value, err.valid) from None
        out.append(s)
    limit = cost_limits()["recorder_bytes"]
    if recorders > limit:  # the runs' rollouts are held together
        raise CostError(
            "run_batch (the runs' recorders together)",
            f"{recorders / 2**30:.3g} GiB",
            f"expected at most {limit / 2**30:.3g} GiB: fewer or shorter runs per batch",
        )
    return out


def run_batch(
    scenario: str | os.PathLike[str] | Scenario,
    overrides_per_run: Sequence[Sequence[str]],
    threads: int | None = None,
) -> list[Rollout]:
    """One :class:`~iiwa_coop.results.rollout.Rollout` per entry of ``overrides_per_run``
    (each a list of ``--set`` overrides of ``scenario``), in that order, each equal to
    ``simulate`` of that run alone; run on ``threads`` threads (default: the CPUs this
    process may use). Bad input raises ConfigError before any run; a stop ends the runs as
    the module says."""
    if threads is not None and not (isinstance(threads, int) and threads >= 1):
        raise UsageError("run_batch(threads=...)", threads, "a count >= 1, or None (the CPUs)")
    scenarios = batch_scenarios(scenario, overrides_per_run)
    cache = SceneCache()
    scenes = [cache.prepare(s) for s in scenarios]
    periods = sum(round(s.duration / s.control_dt) for s in scenarios)
    loop = "compiled" if periods >= COMPILE_PAYS_PERIODS else "auto"  # the batch wins it back
    stops = [_RunStop() for _ in scenarios]
    n_threads = threads or _usable_cpus()
    with DeferredSignals() as held, ThreadPoolExecutor(max_workers=n_threads) as pool:
        futures = [
            pool.submit(simulate, s, scene, loop=loop, signals=stop)
            for s, scene, stop in zip(scenarios, scenes, stops, strict=True)
        ]
        while wait(futures, timeout=WAIT_S).not_done:
            if held.pending:
                for stop in stops:
                    stop.pending = held.pending
                held.pending = 0  # taken by the runs: each says so in its status
    return [f.result() for f in futures]


def _usable_cpus() -> int:
    """The CPUs this process may run on (all of them where the OS cannot say)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1
