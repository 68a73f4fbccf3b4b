"""Many runs at once (``iiwa_coop.run.batch.run_batch``): threads against one thread.

A batch of K circle10 kinematic runs (default 64, 2 simulated s each), first differing in
the feedback gain only (one shared scene), then in the seed (a scene each: the seed moves
the start that the welds hold). For each, the wall time with 1 thread and with T threads
(default: the CPUs), interleaved, best of the repetitions; and the CPU time of one run made
alone against the batch's CPU time per run. The compiled loop is compiled first (a batch
this size would compile it itself: ``COMPILE_PAYS_PERIODS``).

    python benchmarks/bench_batch.py [--runs 64] [--duration 2] [--reps 2]
"""

from __future__ import annotations

import argparse
import os
import time

from iiwa_coop.run.batch import batch_scenarios, run_batch
from iiwa_coop.run.sim import simulate

CIRCLE10 = "scenarios/circle10.yaml"
QUIET = ["mode=kinematic", "output.video=false", "output.plots=false"]


def timed(runs: list[list[str]], threads: int) -> tuple[float, float]:
    """Wall and CPU (this process, all threads) seconds of one batch."""
    wall, cpu = time.perf_counter(), time.process_time()
    rollouts = run_batch(CIRCLE10, runs, threads=threads)
    if {r.status for r in rollouts} != {"completed"}:
        raise RuntimeError(f"a run did not complete: {[r.message for r in rollouts]}")
    return time.perf_counter() - wall, time.process_time() - cpu


def bench(label: str, runs: list[list[str]], threads: int, reps: int) -> None:
    alone = []
    for s in batch_scenarios(CIRCLE10, runs[:4]):
        cpu = time.process_time()
        simulate(s, loop="compiled")
        alone.append(time.process_time() - cpu)
    walls: dict[int, list[float]] = {1: [], threads: []}
    cpus: dict[int, list[float]] = {1: [], threads: []}
    for _ in range(reps):
        for t in walls:
            wall, cpu = timed(runs, t)
            walls[t].append(wall)
            cpus[t].append(cpu)
    one, many = min(walls[1]), min(walls[threads])
    per_run = min(cpus[threads]) / len(runs)
    print(f"{label}: {len(runs)} runs, wall 1 thread {one:.2f} s, {threads} threads {many:.2f} s")
    print(f"  {threads} threads / 1 thread: {one / many:.2f}x")
    print(
        f"  CPU per run: in the batch ({threads} threads) {per_run:.3f} s, alone "
        f"{min(alone):.3f} s: {per_run / min(alone):.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=64)
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    args = parser.parse_args()
    common = [*QUIET, f"duration={args.duration}"]
    simulate(batch_scenarios(CIRCLE10, [common])[0], loop="compiled")  # compile, warm up
    gains = [[*common, f"controller.k={5 + k % 10}"] for k in range(args.runs)]
    seeds = [[*common, f"seed={k}"] for k in range(args.runs)]
    bench("gains (one scene)", gains, args.threads, args.reps)
    bench("seeds (a scene each)", seeds, args.threads, args.reps)


if __name__ == "__main__":
    main()
