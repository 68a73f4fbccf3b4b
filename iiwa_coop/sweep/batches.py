"""A sweep's runs in batches: one Ray task runs K runs, one after another, on one CPU.

The runs still to do are ordered so that those which may share a compiled model sit side by
side (:func:`locality_key`: the overrides other than the keys that leave the model alone),
then cut into batches of K. K is ``--batch K``, or chosen (:func:`batch_size`) so that each
batch in flight at once gets about :data:`BATCHES_PER_SLOT` batches of the sweep and no
batch is estimated to take more than :data:`MAX_BATCH_S`: the progress line moves and a
stop's grace lets the batches under way finish. Ray runs as many batches at once as the
cluster has CPUs (:data:`TASK_THREADS`).

Which runs share a model is decided on the worker, exactly
(:class:`~iiwa_coop.run.batch.SceneCache`); the order here only makes sharing likely.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from iiwa_coop.errors import ConfigError
from iiwa_coop.sweep.spec import Run

TASK_THREADS = 1
"""A batch's threads (its Ray CPUs). Processes, not threads, share a node's cores: the
threads of one batch take turns at Python's lock for each run's Python (assembling, the
periods handed back, the clearance's and the summary's), and ``sweeps/seeds200.yaml`` on
2 workers took 297 s in batches of 14 on 2 threads, 179 s in batches of 7 on one CPU each
and 174 s with one run a task (a slow hour, numba's cache warm). ``keep: all`` needs it
too: figures and video are not safe on threads."""
BATCHES_PER_SLOT = 4
"""Batches per batch slot (a batch in flight at once) when K is chosen."""
MAX_BATCH_S = 10.0
"""The most wall seconds a chosen K may take on its threads, by the sweep's cost estimate."""
MODEL_FREE_KEYS = (
    "controller", "observer", "trajectory", "topology", "faults", "output", "duration",
    "control_dt", "name",
)  # fmt: skip
"""Top-level scenario keys whose overrides leave the compiled model alone."""


def check_batch(text: str) -> int:
    """``--batch``'s value: a whole count of runs per task >= 1 (ConfigError if not)."""
    valid = "expected a whole count of runs per Ray task >= 1, e.g. --batch 8"
    try:
        size = int(text)
    except (TypeError, ValueError):
        raise ConfigError("--batch", text, valid) from None
    if size < 1:
        raise ConfigError("--batch", text, valid)
    return size


def batch_size(n_runs: int, slots: int, threads: int, run_cost_s: float) -> int:
    """K for ``n_runs`` runs on ``slots`` batches in flight at once, each on ``threads``
    threads, a run estimated at ``run_cost_s`` one-core seconds (see the module)."""
    spread = math.ceil(n_runs / (max(1, slots) * BATCHES_PER_SLOT))
    by_time = math.floor(MAX_BATCH_S * threads / max(run_cost_s, 1e-9))
    return max(1, min(spread, by_time))


def locality_key(run: Run) -> tuple[str, ...]:
    """The run's overrides that may change its compiled model (the seed among them)."""
    return tuple(item for item in run.overrides if _top_key(item) not in MODEL_FREE_KEYS)


def _top_key(item: str) -> str:
    return item.partition("=")[0].split(".")[0]


def plan_batches(runs: Sequence[Run], size: int) -> list[list[Run]]:
    """``runs`` in batches of ``size`` (the last one shorter), those that may share a model
    side by side (a stable order: the sweep's own among equals)."""
    ordered = sorted(runs, key=locality_key)
    return [ordered[k : k + size] for k in range(0, len(ordered), size)]
