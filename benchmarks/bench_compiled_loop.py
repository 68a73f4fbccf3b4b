"""The compiled run loop against the reference loop, kinematic mode (``iiwa_coop.run.compiled``).

For circle10, ring100 and crowded8 (its collision avoidance, the damper rows sensed every
period) in kinematic mode (``rnn``, the paper's scheme), and circle10_faults (its six
faults) and rhodonea6 (its switch at 5 s) over their whole 10 s (their windows are in
time, so ``--duration`` leaves them alone): the CPU time per
control period of the simulation loop (``Simulation.run``: sensing, controller, recording,
the kinematic step; the clearance measured afterwards left out), with ``loop="reference"``
and with the compiled loop, interleaved in every repetition on the same scene; and the
whole ``simulate`` (the clearance series included), which is what a sweep's run pays.
Prints the best and the median of the repetitions and their ratios, and the share of
periods the compiled loop ran (the rest, whose QP certificate is unsure, are ended in
Python by daqp).

    python benchmarks/bench_compiled_loop.py [--reps 5] [--duration 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from iiwa_coop.config import load_scenario
from iiwa_coop.results.outputs import DeferredSignals
from iiwa_coop.run.assemble import assemble, build_scene_checked
from iiwa_coop.run.sim import Simulation, simulate

LOOPS = ("reference", "compiled")
QUIET = ["mode=kinematic", "output.video=false", "output.plots=false"]


def loop_cpu_s(s, scene, loop: str) -> tuple[float, int, int]:
    """CPU seconds of one run's loop, its periods, and those the compiled loop ran."""
    sim = Simulation(assemble(s, scene=scene), None, loop)
    started = time.thread_time()
    sim.run(None, time.perf_counter(), DeferredSignals())
    return time.thread_time() - started, sim.n_control, sim.periods_compiled


def whole_cpu_s(s, scene, loop: str) -> float:
    started = time.thread_time()
    rollout = simulate(s, scene=scene, loop=loop)
    if rollout.status != "completed":
        raise RuntimeError(f"{s.name}: {rollout.status} {rollout.message}")
    return time.thread_time() - started


def bench(name: str, duration_s: float | None, reps: int) -> None:
    """The figures of scenario ``name`` over ``duration_s`` (None: its own)."""
    length = [] if duration_s is None else [f"duration={duration_s}"]
    s, _ = load_scenario(f"scenarios/{name}.yaml", [*QUIET, *length])
    scene = build_scene_checked(s)
    for loop in LOOPS:  # compile and load every kernel first
        loop_cpu_s(s, scene, loop)
    per_period = {loop: [] for loop in LOOPS}
    whole = {loop: [] for loop in LOOPS}
    compiled_share = 0.0
    for _ in range(reps):
        for loop in LOOPS:
            cpu_s, periods, compiled = loop_cpu_s(s, scene, loop)
            per_period[loop].append(1e6 * cpu_s / periods)
            whole[loop].append(whole_cpu_s(s, scene, loop))
            compiled_share = max(compiled_share, compiled / periods)
    ref, fast = per_period["reference"], per_period["compiled"]
    print(f"{name}, kinematic, {s.duration:g} s, {reps} repetitions (CPU time)")
    print(f"  periods the compiled loop ran: {100 * compiled_share:.1f} %")
    for label, (a, b) in {
        "loop, us per period": (ref, fast),
        "whole simulate, s": (whole["reference"], whole["compiled"]),
    }.items():
        print(
            f"  {label}: reference {min(a):.4g} (median {np.median(a):.4g}), compiled "
            f"{min(b):.4g} (median {np.median(b):.4g}); reference / compiled "
            f"{min(a) / min(b):.2f} best, {np.median(a) / np.median(b):.2f} median"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--duration", type=float, default=3.0, help="simulated s per run")
    args = parser.parse_args()
    for name in ("circle10", "ring100", "crowded8"):
        bench(name, args.duration, args.reps)
    for name in ("circle10_faults", "rhodonea6"):
        bench(name, None, args.reps)


if __name__ == "__main__":
    main()
