"""A sweep's runs in batches on a real local Ray (127.0.0.1, one instance for the module):
batched lines equal unbatched ones and each run made alone; resume and a failing run stay
per run; ``--batch`` is checked before anything starts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from iiwa_coop.arms.plugins import plugin_policy
from iiwa_coop.cli import main
from iiwa_coop.sweep.batches import MAX_BATCH_S, batch_size, locality_key, plan_batches
from iiwa_coop.sweep.execute import (
    RESULTS,
    execute,
    new_sweep_folder,
    ray_environment,
    run_task,
    start_ray,
)
from iiwa_coop.sweep.spec import TIMING_METRICS, load_sweep
from tests.conftest import SCENARIOS

CIRCLE10 = SCENARIOS / "circle10.yaml"
TWO_ARMS = {
    "mode": "kinematic", "duration": 0.1, "arms.count": 2, "topology.edges": [[1, 2]],
    "topology.leaders": [1], "output.video": False, "output.plots": False,
}  # fmt: skip
TIMED = ("host", "pid", "task_wall_s", "sweep_wall_s", "simulate_s")
"""Result-line fields that time or place a run: the rest must not depend on batching."""


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray instance with 2 CPUs on 127.0.0.1 for the module, shut down after."""
    with pytest.MonkeyPatch.context() as patch:
        patch.delenv("RAY_ADDRESS", raising=False)
        ray_environment(None)  # sets Ray's single-machine switch in os.environ
        import ray

        start_ray(2, None)
        try:
            yield
        finally:
            ray.shutdown()


def _sweep(tmp_path: Path, **body):
    body = {"name": "b", "base": str(CIRCLE10), "set": TWO_ARMS} | body
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    return load_sweep(path)


def _execute(sweep, out: Path, batch: int, done: frozenset[str] = frozenset()) -> Path:
    folder = new_sweep_folder(out, sweep) if not done else out
    assert execute(sweep, folder, set(done), show=False, batch=batch) == 0
    return folder


def _lines(folder: Path) -> dict[str, dict]:
    lines = [json.loads(text) for text in (folder / RESULTS).read_text().splitlines()]
    by_id = {line["id"]: line for line in lines}
    assert len(by_id) == len(lines), "a run recorded twice"
    return by_id


def _untimed(line: dict) -> dict:
    metrics = {k: v for k, v in line["metrics"].items() if k not in TIMING_METRICS}
    return {k: v for k, v in line.items() if k not in TIMED} | {"metrics": metrics}


@pytest.mark.e2e
def test_a_batched_sweep_equals_the_unbatched_one_and_resumes_in_a_batch(tmp_path, ray_local):
    """Four runs (k 0 and 10 x seeds 0 and 1, kept time series): in one task of 4 (one
    worker process, one run after another) and in four tasks of 1, the same lines but the timings,
    and the same files to the bit. Then two lines deleted and the folder resumed with
    ``batch=2``: only those two run again, in one task, and equal what they were."""
    sweep = _sweep(tmp_path, grid={"controller.k": [0, 10]}, seeds=2, keep="timeseries")
    batched = _execute(sweep, tmp_path / "batched", batch=4)
    alone = _execute(sweep, tmp_path / "alone", batch=1)
    mine, theirs = _lines(batched), _lines(alone)
    assert sorted(mine) == sorted(theirs) == ["0000", "0001", "0002", "0003"]
    assert len({line["pid"] for line in mine.values()}) == 1  # one task ran the batch
    for run_id, line in theirs.items():
        assert line["status"] == "completed"
        assert _untimed(mine[run_id]) == _untimed(line), run_id
        with (
            np.load(batched / "runs" / run_id / "timeseries.npz") as a,
            np.load(alone / "runs" / run_id / "timeseries.npz") as b,
        ):
            assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)

    results = alone / RESULTS
    kept = [text for text in results.read_text().splitlines(keepends=True)
            if json.loads(text)["id"] in ("0000", "0003")]  # fmt: skip
    results.write_text("".join(kept))
    _execute(sweep, alone, batch=2, done=frozenset({"0000", "0003"}))
    resumed = _lines(alone)
    assert sorted(resumed) == sorted(theirs)
    assert resumed["0001"]["pid"] == resumed["0002"]["pid"]  # the missing two: one task
    for run_id in ("0001", "0002"):
        assert _untimed(resumed[run_id]) == _untimed(theirs[run_id]), run_id


@pytest.mark.e2e
def test_a_failing_run_in_a_batch_fails_only_itself(tmp_path, ray_local):
    """One task of four runs: a seed whose initial joints leave their bounds (invalid), a
    1e30 kg payload in physics (diverged), and the two that complete; each line as the run
    gives it made alone (run_task in this process, without Ray)."""
    sweep = _sweep(
        tmp_path, samples=[{}, {"mode": "physics", "payload.mass": 1.0e30}],
        seeds=[1, 2], set=TWO_ARMS | {"arms.initial_joints.std": 0.3},
    )  # fmt: skip
    lines = _lines(_execute(sweep, tmp_path / "out", batch=4))
    statuses = {run_id: line["status"] for run_id, line in sorted(lines.items())}
    assert statuses == {"0000": "completed", "0001": "invalid", "0002": "diverged",
                        "0003": "invalid"}  # fmt: skip
    assert lines["0001"]["message"].startswith("arms.initial_joints (arm 1, joint 5): got 1.5399")
    assert "state exploded" in lines["0002"]["message"]
    assert len({line["pid"] for line in lines.values()}) == 1
    for run in sweep.runs:
        made_alone = run_task(sweep.base_raw, run.as_dict(), "summary", plugin_policy())
        line = lines[run.id]
        assert (line["status"], line["message"]) == (made_alone["status"], made_alone["message"])
        untimed = {k: v for k, v in made_alone.get("metrics", {}).items()
                   if k not in TIMING_METRICS}  # fmt: skip
        assert _untimed(line)["metrics"] == untimed, run.id


def test_batches_keep_the_runs_that_may_share_a_model_side_by_side(tmp_path):
    """seeds200's shape (k 0 and 10 x 200 seeds): every run once, batches of K, and both
    gains of a seed (the same model) in the same batch."""
    sweep = _sweep(tmp_path, grid={"controller.k": [0, 10]}, seeds=200)
    batches = plan_batches(sweep.runs, 14)
    assert [len(b) for b in batches] == [14] * 28 + [8]
    assert sorted(run.id for b in batches for run in b) == [run.id for run in sweep.runs]
    for seed in range(200):
        (where,) = {k for k, b in enumerate(batches) for run in b if run.seed == seed}
        assert sum(run.seed == seed for run in batches[where]) == 2
    assert locality_key(sweep.runs[0]) == locality_key(sweep.runs[200])
    assert locality_key(sweep.runs[0]) != locality_key(sweep.runs[1])


def test_the_chosen_batch_size_spreads_the_runs_and_bounds_a_batch_in_time():
    # 400 runs of an estimated 1.35 s, one batch at a time on 2 threads: the time bound
    assert batch_size(400, 1, 2, 1.35) == int(MAX_BATCH_S * 2 / 1.35) == 14
    # 6 short runs on 1 slot: four batches per slot at most, so ceil(6 / 4) = 2 runs
    assert batch_size(6, 1, 2, 0.186) == 2
    assert batch_size(3, 2, 1, 0.5) == 1 and batch_size(5, 1, 1, 100.0) == 1


@pytest.mark.parametrize("value", ["0", "-3", "two", "1.5", ""])
def test_a_bad_batch_is_one_line_and_leaves_no_folder(tmp_path, capsys, value):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"name": "b", "base": str(CIRCLE10), "seeds": 2}))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--batch", value, "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == (
        f"error: --batch: got {value!r}; expected a whole count of runs per Ray task >= 1, "
        "e.g. --batch 8"
    )
    assert not out.exists()
