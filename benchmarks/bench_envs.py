"""A step of each environment against a period of ``iiwa-coop run``, at N = 10 (circle10).

In one process, blocks of ``--block`` periods of each take turns, ``--reps`` times: the
run's loop (``Simulation.advance``: sensing, the paper's controller, recording, physics), a step
of the Gymnasium environment and a step of the PettingZoo environment, each timed in
this thread's CPU seconds (``time.thread_time``: on a shared machine the time other
processes take does not count) (the same two halves
of the loop, plus building the observations, the network's delivery of the agents'
messages, and the reward). The agents' actions come from the paper's controller, computed
outside the timed step: the ratio is what the door costs on top of a policy. Reported:
the median seconds per period of each and the ratios (the target: <= 1.3), and,
for reference, each env step plus the controller's own command.

Run: ``python benchmarks/bench_envs.py [--mode physics] [--reps 15] [--block 200]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from iiwa_coop.config import apply_override, parse_scenario, read_yaml
from iiwa_coop.control.controller import Controller, Sensing
from iiwa_coop.envs import CoopTransportEnv, CoopTransportParallelEnv
from iiwa_coop.run.assemble import assemble, build_controller
from iiwa_coop.run.sim import Simulation

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"
# This thread's CPU seconds: time other processes take on a shared machine does not count.
CLOCK = time.thread_time


class Run:
    """The run's loop, period by period."""

    def __init__(self, overrides: list[str]) -> None:
        raw = read_yaml(SCENARIO)
        for item in overrides:
            apply_override(raw, item)
        self.loop = Simulation(assemble(parse_scenario(raw)[0]))
        self.step = 0

    def block(self, n: int) -> tuple[float, float]:
        clock, total = CLOCK, 0.0
        for _ in range(n):
            t0 = clock()
            self.loop.advance(self.step, True)
            total += clock() - t0
            self.step += 1
        return total / n, total / n


class Gym:
    """The Gymnasium env, the paper's controller choosing its actions."""

    def __init__(self, overrides: dict) -> None:
        self.env = CoopTransportEnv(SCENARIO, **overrides)
        self.obs, self.info = self.env.reset()
        self.controller = _controller(self.env.episode)
        self.controller.reset(Sensing(self.obs["q"], self.obs["ee_pos"], self.obs["jac"]))

    def block(self, n: int) -> tuple[float, float]:
        clock, env_s, command_s = CLOCK, 0.0, 0.0
        dt = self.env.scenario.control_dt
        for _ in range(n):
            t0 = clock()
            sensing = Sensing(self.obs["q"], self.obs["ee_pos"], self.obs["jac"])
            action = self.controller.command(self.info["t_s"], sensing, dt)
            t1 = clock()
            self.obs, _, _, _, self.info = self.env.step(action)
            env_s += clock() - t1
            command_s += t1 - t0
        return env_s / n, (env_s + command_s) / n


class Parallel:
    """The PettingZoo env; the actions from the paper's (stacked) controller on the agents'
    own sensing, the messages zeros (for timing only: the per-arm reference is tested in
    tests/test_envs_parallel.py)."""

    def __init__(self, overrides: dict) -> None:
        self.env = CoopTransportParallelEnv(SCENARIO, **overrides)
        self.obs, infos = self.env.reset()
        self.t_s = infos["arm_1"]["t_s"]
        self.controller = _controller(self.env.episode)
        self.controller.reset(self._sensing())
        self.message = np.zeros(self.env.message_size)

    def _sensing(self) -> Sensing:
        agents = self.env.possible_agents
        return Sensing(
            *(np.array([self.obs[a][k] for a in agents]) for k in ("q", "ee_pos", "jac"))
        )

    def block(self, n: int) -> tuple[float, float]:
        clock, env_s, command_s = CLOCK, 0.0, 0.0
        dt = self.env.scenario.control_dt
        agents = self.env.possible_agents
        for _ in range(n):
            t0 = clock()
            cmd = self.controller.command(self.t_s, self._sensing(), dt)
            actions = {
                a: {"joint_velocity": cmd[i], "message": self.message} for i, a in enumerate(agents)
            }
            t1 = clock()
            self.obs, _, _, _, infos = self.env.step(actions)
            env_s += clock() - t1
            command_s += t1 - t0
            self.t_s = infos["arm_1"]["t_s"]
        return env_s / n, (env_s + command_s) / n


def _controller(episode) -> Controller:
    loop = episode.loop
    return build_controller(episode.s, loop.schedule, loop.trajectory, loop.faults)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", default="physics", choices=["physics", "kinematic"])
    parser.add_argument("--reps", type=int, default=15)
    parser.add_argument("--block", type=int, default=200)
    args = parser.parse_args()
    duration_s = (args.reps + 2) * args.block * 1e-3
    overrides = {"duration": duration_s, "mode": args.mode}
    subjects = {
        "run": Run([f"{k}={v}" for k, v in overrides.items()]),
        "gym": Gym(overrides),
        "parallel": Parallel(overrides),
    }
    for subject in subjects.values():
        subject.block(args.block)  # warm: compiled kernels, caches
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in subjects}
    for _ in range(args.reps):
        for name, subject in subjects.items():
            times[name].append(subject.block(args.block))
    median = {k: np.median(np.array(v), axis=0) for k, v in times.items()}
    run_s = float(median["run"][0])
    out = {
        "mode": args.mode,
        "arms": 10,
        "run_period_s": run_s,
        "gym_step_s": float(median["gym"][0]),
        "parallel_step_s": float(median["parallel"][0]),
        "gym_step_over_run_period": float(median["gym"][0]) / run_s,
        "parallel_step_over_run_period": float(median["parallel"][0]) / run_s,
        "gym_step_and_controller_over_run_period": float(median["gym"][1]) / run_s,
        "parallel_step_and_controller_over_run_period": float(median["parallel"][1]) / run_s,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
