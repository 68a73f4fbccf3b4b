"""Steps per second per core: the vector environment (64 sub-environments, one compiled
call a step) against the single Gymnasium environment, on circle10 (N = 10).

In one process, blocks of ``--block`` steps of each take turns, ``--reps`` times, each
timed in this thread's CPU seconds (``time.thread_time``: on a shared machine the time
other processes take does not count, and one thread is one core). The actions are a
fixed small joint velocity, made outside the timed steps. Reported: the best block of each
as steps per second per core (a vector step counts ``--envs`` steps), and their ratio (the
target: >= 5).

Run: ``python benchmarks/bench_vector_env.py [--mode kinematic] [--envs 64] [--reps 5]
[--block 50]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from iiwa_coop.envs import CoopTransportEnv
from iiwa_coop.envs.vector_env import CoopTransportVectorEnv

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"
CLOCK = time.thread_time
SPEED_RAD_S = 0.05  # the fixed action: every joint at this speed


def single_block(env: CoopTransportEnv, action: np.ndarray, n: int) -> float:
    """Steps per CPU second of ``n`` steps of the single environment."""
    t0 = CLOCK()
    for _ in range(n):
        env.step(action)
    return n / (CLOCK() - t0)


def vector_block(env: CoopTransportVectorEnv, actions: np.ndarray, n: int) -> float:
    """Sub-environment steps per CPU second of ``n`` steps of the vector environment."""
    t0 = CLOCK()
    for _ in range(n):
        env.step(actions)
    return n * env.num_envs / (CLOCK() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", default="physics", choices=["physics", "kinematic"])
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--block", type=int, default=50)
    parser.add_argument("--arms", type=int, default=10, help="fewer: a ring, arm 1 leading")
    args = parser.parse_args()
    periods = (args.reps + 1) * args.block + 1  # no episode ends inside the timed blocks
    overrides: dict = {"duration": periods * 1e-3, "mode": args.mode}
    if args.arms != 10:
        ring = [[i, i % args.arms + 1] for i in range(1, args.arms + 1)]
        overrides |= {
            "arms__count": args.arms,
            "topology__edges": ring[: max(1, args.arms - (args.arms == 2))],
            "topology__leaders": [1],
        }
    single = CoopTransportEnv(SCENARIO, **overrides)
    vector = CoopTransportVectorEnv(args.envs, SCENARIO, **overrides)
    single.reset(seed=0)
    vector.reset(seed=0)
    action = np.full(single.action_space.shape, SPEED_RAD_S)
    actions = np.broadcast_to(action, vector.action_space.shape).copy()
    single_block(single, action, args.block)  # warm: compiled kernels, caches
    vector_block(vector, actions, args.block)
    rates: dict[str, list[float]] = {"single": [], "vector": []}
    for _ in range(args.reps):
        rates["single"].append(single_block(single, action, args.block))
        rates["vector"].append(vector_block(vector, actions, args.block))
    best = {k: max(v) for k, v in rates.items()}
    out = {
        "mode": args.mode,
        "arms": single.scenario.arms.count,
        "envs": args.envs,
        "single_steps_per_s_per_core": best["single"],
        "vector_steps_per_s_per_core": best["vector"],
        "vector_over_single": best["vector"] / best["single"],
        "steps_compiled": vector.steps_compiled,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
