"""Cost of ``controller.task: pose`` per control period against ``task: position``.

The same scenario (``scenarios/circle10_pose.yaml``, kinematic, N = 10; and tray6, N = 6)
runs with each task through its own :class:`iiwa_coop.run.sim.Simulation`, whose timing hook adds up
the seconds spent in ``controller.command`` every period, from period 0 (after a warm-up
on loops of their own: compiling and caches). The two loops take turns in blocks of
``--block`` periods, each going first in turn, so that a slow spell of the machine falls
on both; each pair of blocks gives one ratio, pose over position. Reported: the medians
over ``--rounds`` pairs, the ratio's quartiles, and the ratio of the two total times.
The target is at most 1.5. On a shared machine, pin it: ``taskset -c 1 python ...``.

Run: ``python benchmarks/bench_pose.py [--block 100] [--rounds 40]``.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from iiwa_coop.config import load_scenario
from iiwa_coop.run.assemble import assemble
from iiwa_coop.run.sim import Simulation

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
TASKS = ("position", "pose")


class TimedLoop:
    """A kinematic loop of scenario ``name`` with ``controller.task: task`` that advances
    block by block, timing ``controller.command``."""

    def __init__(self, name: str, task: str) -> None:
        sets = ["mode=kinematic", "output.video=false", f"controller.task={task}"]
        s, _ = load_scenario(SCENARIOS / name, sets)
        self.times: dict[str, float] = {}
        self.loop = Simulation(assemble(s), part_times=self.times)
        self.step = 0

    def block_s(self, periods: int) -> float:
        """Mean seconds per period in ``controller.command`` over the next ``periods``."""
        before = self.times["command"]
        for _ in range(periods):
            self.loop.advance(self.step)
            self.step += 1
        return (self.times["command"] - before) / periods


def compare(name: str, block: int, rounds: int) -> dict[str, float]:
    for task in TASKS:  # warm-up on loops of their own: compiling and caches
        TimedLoop(name, task).block_s(200)
    loops = {task: TimedLoop(name, task) for task in TASKS}
    costs: dict[str, list[float]] = {task: [] for task in TASKS}
    ratios = []
    for k in range(rounds):
        for task in TASKS if k % 2 == 0 else TASKS[::-1]:  # each goes first in turn
            costs[task].append(loops[task].block_s(block))
        ratios.append(costs["pose"][-1] / costs["position"][-1])
    quartiles = statistics.quantiles(ratios, n=4)
    return {
        "position_us": 1e6 * statistics.median(costs["position"]),
        "pose_us": 1e6 * statistics.median(costs["pose"]),
        "ratio": statistics.median(ratios),
        "ratio_q1": quartiles[0],
        "ratio_q3": quartiles[2],
        "ratio_of_totals": sum(costs["pose"]) / sum(costs["position"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--block", type=int, default=100, help="periods per block")
    parser.add_argument("--rounds", type=int, default=40, help="pairs of blocks")
    args = parser.parse_args()
    print(
        f"{'scenario':<20} {'position (us)':>14} {'pose (us)':>10} {'ratio':>6}  quartiles"
        "     of totals"
    )
    for name in ("circle10_pose.yaml", "tray6.yaml"):
        row = compare(name, args.block, args.rounds)
        print(
            f"{name:<20} {row['position_us']:>14.1f} {row['pose_us']:>10.1f} {row['ratio']:>6.2f}"
            f"  [{row['ratio_q1']:.2f}, {row['ratio_q3']:.2f}]  {row['ratio_of_totals']:.2f}"
        )


if __name__ == "__main__":
    main()
