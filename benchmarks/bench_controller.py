"""Cost of the controller's hot path per control period, against MuJoCo's step.

For N = 10 and N = 100 arms (circle10's parameters; N = 100 on a ring with 30% leaders,
arms 1, 4, 7, 11, 14, 17, ...) the physics loop of ``iiwa_coop.run.sim.simulate`` is run by
hand and each phase is timed per period: sensing (``flange_jacobians`` and
``flange_positions``), ``CooperativeController.command`` and ``mj_step1 + mj_step2``. The
same loop with ``controller.method: hold`` gives the floor. Every figure is the median over
``--reps`` repetitions of the mean over ``--periods`` periods, measured in one process.

Then the end-to-end figure: wall time of ``simulate`` per simulated second of
circle10 physics with ``rnn`` over the same with ``hold`` (median of ``--reps`` alternating
runs; and the realtime factor). ``--parts`` adds the parts of ``command``, timed in place.

Run: ``python benchmarks/bench_controller.py [--periods 500] [--reps 5] [--arms 10 100]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import mujoco
import numpy as np

import iiwa_coop.control.controller as controller_module
from iiwa_coop.config import Scenario, initial_joints_rad, load_scenario
from iiwa_coop.control.controller import Sensing
from iiwa_coop.run.assemble import build_controller, build_schedule, build_trajectory, scene_config
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import build_scene

CIRCLE10 = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"


def scenario(n_arms: int, method: str, extra: list[str] = ()) -> Scenario:
    """circle10 as it is for N = 10; a ring with 30% leaders for other N."""
    sets = [f"controller.method={method}", "output.video=false", "output.plots=false", *extra]
    if n_arms != 10:
        leaders = [i + 1 for i in range(n_arms) if i % 10 in (0, 3, 6)]
        sets += [
            f"arms.count={n_arms}",
            "topology.edges=null",
            "topology.graph=ring",
            f"topology.leaders={leaders}",
        ]
    s, _ = load_scenario(CIRCLE10, sets)
    return s


def time_loop(
    s: Scenario, periods: int, reps: int, timer: PartTimer | None = None
) -> dict[str, float]:
    """Median over reps of the mean time per period (s) of sense, command and mj_step;
    with ``timer``, the parts of command are accumulated there (over all timed periods)."""
    scene = build_scene(scene_config(s))
    trajectory = build_trajectory(s)
    controller = build_controller(s, build_schedule(s), trajectory)
    model, data = scene.model, scene.make_data()
    scene.set_arm_joints(data, initial_joints_rad(s))
    jac = np.zeros((scene.n_arms, 3, 7))
    clock = time.perf_counter

    def sense() -> Sensing:
        scene.flange_jacobians(data, out=jac)
        return Sensing(data.qpos[scene.qpos_adr], scene.flange_positions(data), jac)

    controller.reset(sense())
    if timer is not None:
        instrument(controller, timer)
    step = 0
    totals = {"sense": [], "command": [], "mj_step": []}
    for rep in range(reps + 1):  # the first repetition warms up (compiles, caches)
        t_sense = t_cmd = t_step = 0.0
        for _ in range(periods):
            t_s = step * s.control_dt
            t0 = clock()
            mujoco.mj_step1(model, data)
            t1 = clock()
            sensing = sense()
            t2 = clock()
            cmd = controller.command(t_s, sensing, s.control_dt)
            t3 = clock()
            data.ctrl[scene.actuator_ids] = cmd
            mujoco.mj_step2(model, data)
            t4 = clock()
            t_step += (t1 - t0) + (t4 - t3)
            t_sense += t2 - t1
            t_cmd += t3 - t2
            step += 1
        if not rep and timer is not None:
            timer.total_s = dict.fromkeys(timer.total_s, 0.0)
        if rep:
            totals["sense"].append(t_sense / periods)
            totals["command"].append(t_cmd / periods)
            totals["mj_step"].append(t_step / periods)
    return {k: float(np.median(v)) for k, v in totals.items()}


class PartTimer:
    """Wraps callables to accumulate their time; what the controller calls, timed in place."""

    def __init__(self) -> None:
        self.total_s: dict[str, float] = {}

    def wrap(self, name: str, fn):
        self.total_s[name] = 0.0
        clock = time.perf_counter

        def timed(*args, **kwargs):
            t0 = clock()
            out = fn(*args, **kwargs)
            self.total_s[name] += clock() - t0
            return out

        return timed


MODULE_PARTS = ("rnn_period", "_task_kernel", "_finish_kernel")


def instrument(controller, timer: PartTimer) -> None:
    """Time the parts of ``CooperativeController.command`` (module functions it calls, and
    its trajectory, network, solver and observer methods); undone by ``uninstrument``."""
    for name in MODULE_PARTS:
        setattr(controller_module, name, timer.wrap(name, getattr(controller_module, name)))
    for owner, name in (
        (controller.trajectory, "velocity"),
        (controller.trajectory, "displacement"),
        (controller.network, "exchange"),
        (controller.solver, "solve"),
    ):
        fn = getattr(owner, name)
        object.__setattr__(owner, name, timer.wrap(f"{type(owner).__name__}.{name}", fn))


def wall_per_sim_second(scenarios: dict[str, Scenario], reps: int) -> dict[str, float]:
    """Median wall time of ``simulate`` per simulated second, for each scenario (built on
    one scene; the runs alternate so that a change in the machine's load hits them alike)."""
    first = next(iter(scenarios.values()))
    scene = build_scene(scene_config(first))
    walls: dict[str, list[float]] = {name: [] for name in scenarios}
    for _ in range(reps):
        for name, s in scenarios.items():
            rollout = simulate(s, scene=scene)
            if rollout.status != "completed":
                raise RuntimeError(f"{name}: {rollout.status}: {rollout.message}")
            walls[name].append(rollout.wall_time_s / s.duration)
    return {name: float(np.median(w)) for name, w in walls.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=500)
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--arms", type=int, nargs="+", default=[10, 100])
    parser.add_argument("--duration", type=float, default=2.0, help="simulate(): seconds")
    parser.add_argument("--parts", action="store_true", help="also time command's parts")
    args = parser.parse_args()
    us = 1e6
    print(f"per control period, median of {args.reps} x {args.periods} periods, microseconds")
    header = f"{'N':>4} {'method':>6} {'sense':>8} {'command':>8} {'mj_step':>8}"
    print(header + f" {'ctrl/arm':>9} {'(sense+cmd)/mj_step':>20}")
    for n_arms in args.arms:
        for method in ("rnn", "hold"):
            t = time_loop(scenario(n_arms, method), args.periods, args.reps)
            ctrl = t["sense"] + t["command"]
            print(
                f"{n_arms:4d} {method:>6} {t['sense'] * us:8.1f} {t['command'] * us:8.1f}"
                f" {t['mj_step'] * us:8.1f} {ctrl / n_arms * us:9.2f}"
                f" {ctrl / t['mj_step']:20.2f}"
            )
    extra = [f"duration={args.duration}"]
    runs = {m: scenario(10, m, extra) for m in ("rnn", "hold")}
    walls = wall_per_sim_second(runs, args.reps)
    rnn, hold = walls["rnn"], walls["hold"]
    print(
        f"circle10 physics, simulate() over {args.duration:g} s: rnn {rnn:.3f} s, hold"
        f" {hold:.3f} s per simulated second; rnn/hold = {rnn / hold:.2f};"
        f" realtime factor (rnn) {1.0 / rnn:.1f}"
    )
    if args.parts:
        print("parts of command (rnn), timed in place with wrappers (~0.2 us each added):")
        for n_arms in args.arms:
            timer = PartTimer()
            originals = {name: getattr(controller_module, name) for name in MODULE_PARTS}
            t = time_loop(scenario(n_arms, "rnn"), args.periods, args.reps, timer)
            for name, fn in originals.items():
                setattr(controller_module, name, fn)
            n_timed = args.periods * args.reps
            parts = {k: v / n_timed for k, v in timer.total_s.items() if v > 0.0}
            parts["rest of command"] = t["command"] - sum(parts.values())
            print(f"  N = {n_arms}: " + ", ".join(f"{k} {v * us:.1f}" for k, v in parts.items()))


if __name__ == "__main__":
    main()
