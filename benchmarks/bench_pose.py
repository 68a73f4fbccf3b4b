"""Cost of ``controller.task: pose`` per control period against ``task: position``.

The same scenario (``scenarios/circle10_pose.yaml``, kinematic, N = 10; and tray6, N = 6)
is run with each task through :class:`iiwa_coop.sim.Loop`, whose timing hook adds up the
seconds spent in ``controller.command`` every period. Each figure is the median over
``--reps`` repetitions (alternating the two tasks, after one warm-up each) of the mean
over ``--periods`` periods; the ratio is pose over position, in one process. Issue 14 asks
for at most 1.5.

Run: ``python benchmarks/bench_pose.py [--periods 2000] [--reps 5]``.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from iiwa_coop.config import load_scenario
from iiwa_coop.sim import Loop

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def command_cost_s(name: str, task: str, periods: int) -> float:
    """Mean seconds per period in ``controller.command`` over ``periods`` kinematic
    periods of scenario ``name`` with ``controller.task: task``."""
    sets = ["mode=kinematic", "output.video=false", f"controller.task={task}"]
    s, _ = load_scenario(SCENARIOS / name, sets)
    times: dict[str, float] = {}
    loop = Loop(s, None, part_times=times)
    for step in range(periods):
        loop.advance(step)
    return times["command"] / periods


def compare(name: str, periods: int, reps: int) -> dict[str, float]:
    costs: dict[str, list[float]] = {"position": [], "pose": []}
    for task in costs:  # warm-up: compiling and caches
        command_cost_s(name, task, min(periods, 200))
    for _ in range(reps):
        for task, values in costs.items():
            values.append(command_cost_s(name, task, periods))
    position = statistics.median(costs["position"])
    pose = statistics.median(costs["pose"])
    return {"position_us": 1e6 * position, "pose_us": 1e6 * pose, "ratio": pose / position}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=2000)
    parser.add_argument("--reps", type=int, default=5)
    args = parser.parse_args()
    print(f"{'scenario':<20} {'position (us)':>14} {'pose (us)':>10} {'ratio':>6}")
    for name in ("circle10_pose.yaml", "tray6.yaml"):
        row = compare(name, args.periods, args.reps)
        print(
            f"{name:<20} {row['position_us']:>14.1f} {row['pose_us']:>10.1f} {row['ratio']:>6.2f}"
        )


if __name__ == "__main__":
    main()
