"""What a controller pays for going through the per-arm interface, at N = 10 (circle10).

In one process, blocks of ``--block`` periods of ``iiwa-coop run``'s loop (``Simulation.advance``)
take turns, ``--reps`` times, under four controllers: the built-in ``rnn`` (the paper's
scheme, compiled, all arms at once), ``iiwa_coop.arms.paper_arm:PaperArmController`` (the same
scheme per arm through the interface, equal to the bit), a per-arm controller that sends 9
numbers and returns zeros (the interface's own cost: views, the network's delivery,
inboxes, telemetry) and the built-in ``hold`` (the loop without a controller). Reported: the
median seconds per period and the ratios to ``rnn`` and to ``hold``.

Run: ``python benchmarks/bench_arm_interface.py [--mode physics] [--reps 9] [--block 200]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from iiwa_coop.arms.interface import ArmView, Inbox
from iiwa_coop.arms.plugins import allow_plugins
from iiwa_coop.config import apply_override, parse_scenario, read_yaml
from iiwa_coop.run.assemble import assemble
from iiwa_coop.run.sim import Simulation

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"
METHODS = {
    "rnn": "rnn",
    "paper_arm": "iiwa_coop.arms.paper_arm:PaperArmController",
    "interface_only": "bench_arm_interface:Idle",
    "hold": "hold",
}


class Idle:
    """Sends 9 numbers (as the paper's arm does) and asks for no motion."""

    message_size = 9

    def reset(self, view: ArmView) -> None:
        del view

    def send(self, view: ArmView) -> np.ndarray:
        return np.zeros(9)

    def act(self, view: ArmView, inbox: Inbox) -> np.ndarray:
        return np.zeros(7)


class Run:
    def __init__(self, overrides: list[str]) -> None:
        raw = read_yaml(SCENARIO)
        for item in overrides:
            apply_override(raw, item)
        self.loop = Simulation(assemble(parse_scenario(raw)[0]))
        self.step = 0

    def block(self, n: int) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            self.loop.advance(self.step, True)
            self.step += 1
        return (time.perf_counter() - t0) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", default="physics", choices=["physics", "kinematic"])
    parser.add_argument("--reps", type=int, default=9)
    parser.add_argument("--block", type=int, default=200)
    args = parser.parse_args()
    duration_s = (args.reps + 2) * args.block * 1e-3
    base = [f"mode={args.mode}", f"duration={duration_s}", "output.video=false"]
    allow_plugins(["bench_arm_interface"])  # this file's Idle, imported from outside the root
    runs = {k: Run([*base, f"controller.method={m}"]) for k, m in METHODS.items()}
    for run in runs.values():
        run.block(args.block)  # warm: compiled kernels, caches
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.reps):
        for name, run in runs.items():
            times[name].append(run.block(args.block))
    median = {k: float(np.median(v)) for k, v in times.items()}
    out = {
        "mode": args.mode,
        "arms": 10,
        "period_s": median,
        "over_rnn": {k: v / median["rnn"] for k, v in median.items()},
        "over_hold": {k: v / median["hold"] for k, v in median.items()},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
