"""Cost of ``controller.task: pose`` per control period against ``task: position``.

The same scenario (``scenarios/circle10_pose.yaml``, kinematic, N = 10; and tray6, N = 6)
runs with each task through its own :class:`iiwa_coop.sim.Loop`, whose timing hook adds up
the seconds spent in ``controller.command`` every period. The two loops take turns in
blocks of ``--block`` periods (after a warm-up of each: compiling and caches), so that a
slow spell of the machine falls on both; each pair of blocks gives one ratio, pose over
position, and the figures are the medians over ``--rounds`` pairs, in one process, with
the ratio's spread. Issue 14 asks for at most 1.5.

Run: ``python benchmarks/bench_pose.py [--block 100] [--rounds 40]``.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from iiwa_coop.config import load_scenario
from iiwa_coop.sim import Loop

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
TASKS = ("position", "pose")


class TimedLoop:
    """A kinematic loop of scenario ``name`` with ``controller.task: task`` that advances
    block by block, timing ``controller.command``."""

    def __init__(self, name: str, task: str) -> None:
        sets = ["mode=kinematic", "output.video=false", f"controller.task={task}"]
        s, _ = load_scenario(SCENARIOS / name, sets)
        self.times: dict[str, float] = {}
        self.loop = Loop(s, None, part_times=self.times)
        self.step = 0

    def block_s(self, periods: int) -> float:
        """Mean seconds per period in ``controller.command`` over the next ``periods``."""
        before = self.times["command"]
        for _ in range(periods):
            self.loop.advance(self.step)
            self.step += 1
        return (self.times["command"] - before) / periods


def compare(name: str, block: int, rounds: int) -> dict[str, float]:
    loops = {task: TimedLoop(name, task) for task in TASKS}
    for loop in loops.values():
        loop.block_s(200)
    costs: dict[str, list[float]] = {task: [] for task in TASKS}
    ratios = []
    for _ in range(rounds):
        for task, loop in loops.items():
            costs[task].append(loop.block_s(block))
        ratios.append(costs["pose"][-1] / costs["position"][-1])
    return {
        "position_us": 1e6 * statistics.median(costs["position"]),
        "pose_us": 1e6 * statistics.median(costs["pose"]),
        "ratio": statistics.median(ratios),
        "ratio_q1": statistics.quantiles(ratios, n=4)[0],
        "ratio_q3": statistics.quantiles(ratios, n=4)[2],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--block", type=int, default=100, help="periods per block")
    parser.add_argument("--rounds", type=int, default=40, help="pairs of blocks")
    args = parser.parse_args()
    print(f"{'scenario':<20} {'position (us)':>14} {'pose (us)':>10} {'ratio':>6}  quartiles")
    for name in ("circle10_pose.yaml", "tray6.yaml"):
        row = compare(name, args.block, args.rounds)
        print(
            f"{name:<20} {row['position_us']:>14.1f} {row['pose_us']:>10.1f} {row['ratio']:>6.2f}"
            f"  [{row['ratio_q1']:.2f}, {row['ratio_q3']:.2f}]"
        )


if __name__ == "__main__":
    main()
