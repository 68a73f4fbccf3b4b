"""Sweep overhead on Ray: per-run overhead, 2 workers against 1, against a shell loop of
``iiwa-coop run``, and the driver's memory over a 1000-run sweep.

1. 100 runs of circle10 kinematic, 2 s each (seeds 0..99), on 1 and then 2 local workers
   (a fresh Ray instance each, started before the clock starts: ``ray.init`` is reported
   apart). Per run: the overhead inside the task (its wall time minus the run's own
   simulate time: parsing the scenario, summarizing, returning) and the overhead per run as
   the driver sees it (``workers x sweep wall / runs - mean simulate time``: adds Ray's
   scheduling and the driver's writes). Throughput ratio: runs/s on 2 workers over 1.
2. The naive way: a shell loop of ``iiwa-coop run`` (one process per run, which pays
   Python, MuJoCo and numba's cache load every time) for a few of the same runs.
3. Memory: a 1000-run ``keep: summary`` sweep (50 ms runs: the driver's load is the number
   of results, not their length), the driver's peak RSS (``ru_maxrss``) in its own process.

Numbers depend on the machine's load (state it with them). Run:
``python benchmarks/bench_sweep.py [--runs 100] [--shell-runs 8] [--memory-runs 1000]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
CIRCLE10 = ROOT / "scenarios" / "circle10.yaml"
QUIET = {"output.video": False, "output.plots": False}


def _sweep(folder: Path, runs: int, duration_s: float) -> Path:
    path = folder / "bench.yaml"
    body = {
        "name": "bench", "base": str(CIRCLE10), "seeds": runs,
        "set": {"mode": "kinematic", "duration": duration_s} | QUIET,
    }  # fmt: skip
    path.write_text(yaml.safe_dump(body))
    return path


def timed_sweep(runs: int, workers: int, duration_s: float) -> dict:
    """A sweep in this process on a fresh local Ray instance; the numbers of its runs."""
    from iiwa_coop.sweep.execute import execute, new_sweep_folder, ray_environment, start_ray
    from iiwa_coop.sweep.spec import load_sweep

    ray_environment(None)
    import ray

    with tempfile.TemporaryDirectory() as tmp:
        sweep = load_sweep(_sweep(Path(tmp), runs, duration_s))
        started = time.perf_counter()
        start_ray(workers, None)
        init_s = time.perf_counter() - started
        try:
            warm = sweep.runs[:workers]  # one run per worker first: imports, numba cache
            warm_folder = new_sweep_folder(Path(tmp) / "warm", sweep)
            execute(_subset(sweep, warm), warm_folder, set(), show=False)
            folder = new_sweep_folder(Path(tmp) / "out", sweep)
            started = time.perf_counter()
            code = execute(sweep, folder, set(), show=False)
            wall_s = time.perf_counter() - started
        finally:
            ray.shutdown()
        lines = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]
    assert code == 0 and len(lines) == runs, (code, len(lines))
    simulate = [ln["simulate_s"] for ln in lines]
    in_task = [ln["task_wall_s"] - ln["simulate_s"] for ln in lines]
    return {
        "workers": workers,
        "runs": runs,
        "ray_init_s": init_s,
        "wall_s": wall_s,
        "runs_per_s": runs / wall_s,
        "simulate_median_s": statistics.median(simulate),
        "overhead_in_task_median_s": statistics.median(in_task),
        "overhead_per_run_driver_s": workers * wall_s / runs - statistics.fmean(simulate),
        "statuses": sorted({ln["status"] for ln in lines}),
    }


def _subset(sweep, runs):
    from dataclasses import replace

    return replace(sweep, runs=list(runs))


def shell_loop(runs: int, duration_s: float) -> dict:
    """``iiwa-coop run`` once per run, one after the other, as a shell loop would."""
    command = [str(Path(sys.executable).parent / "iiwa-coop"), "run", str(CIRCLE10), "--quiet"]
    with tempfile.TemporaryDirectory() as tmp:
        sets = ["mode=kinematic", f"duration={duration_s}", "output.video=false"]
        sets += ["output.plots=false", f"output.dir={tmp}"]
        started = time.perf_counter()
        for seed in range(runs):
            items = [arg for item in [*sets, f"seed={seed}"] for arg in ("--set", item)]
            subprocess.run([*command, *items], check=True, capture_output=True, cwd=ROOT)
        wall_s = time.perf_counter() - started
    return {"runs": runs, "wall_s": wall_s, "per_run_s": wall_s / runs}


def memory_child(runs: int) -> None:
    """(In its own process) a ``keep: summary`` sweep of ``runs`` 50 ms runs on 2 workers."""
    result = timed_sweep(runs, 2, 0.05)
    result["driver_max_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(result))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--shell-runs", type=int, default=8)
    parser.add_argument("--memory-runs", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=None, help="write the numbers as JSON")
    parser.add_argument("--memory-child", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        memory_child(args.memory_child)
        return
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.1f} (other processes run)")
    one = timed_sweep(args.runs, 1, args.duration)
    two = timed_sweep(args.runs, 2, args.duration)
    shell = shell_loop(args.shell_runs, args.duration)
    child = subprocess.run(
        [sys.executable, __file__, "--memory-child", str(args.memory_runs)],
        check=True, capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    memory = json.loads(child.stdout.strip().splitlines()[-1])
    print(f"\n1. {args.runs} runs of circle10 kinematic, {args.duration:g} s each")
    for r in (one, two):
        print(
            f"   {r['workers']} worker(s): {r['wall_s']:.1f} s ({r['runs_per_s']:.2f} runs/s), "
            f"simulate median {r['simulate_median_s']:.3f} s, overhead per run: in the task "
            f"{r['overhead_in_task_median_s']:.3f} s (median), as the driver sees it "
            f"{r['overhead_per_run_driver_s']:.3f} s; ray.init {r['ray_init_s']:.1f} s"
        )
    ratio = two["runs_per_s"] / one["runs_per_s"]
    print(f"   throughput 2 workers / 1 worker: {ratio:.2f}x (target >= 1.8x)")
    speedup_1 = shell["per_run_s"] / (1 / one["runs_per_s"])
    speedup_2 = shell["per_run_s"] / (1 / two["runs_per_s"])
    print(
        f"2. shell loop of iiwa-coop run: {shell['per_run_s']:.2f} s per run ({shell['runs']} runs)"
    )
    print(f"   sweep speed-up: {speedup_1:.1f}x on 1 worker, {speedup_2:.1f}x on 2 workers")
    print(
        f"3. {memory['runs']}-run keep: summary sweep: driver peak RSS "
        f"{memory['driver_max_rss_mib']:.0f} MiB (target < 2048), {memory['wall_s']:.1f} s"
    )
    if args.out:
        numbers = {"load_average": load, "one_worker": one, "two_workers": two}
        numbers |= {"throughput_ratio": ratio, "shell": shell, "memory": memory}
        numbers |= {"speedup_vs_shell": {"one_worker": speedup_1, "two_workers": speedup_2}}
        args.out.write_text(json.dumps(numbers, indent=2) + "\n")


if __name__ == "__main__":
    main()
