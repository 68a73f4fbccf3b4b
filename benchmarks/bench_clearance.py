"""Clearance and contacts: what they cost next to the run they belong to, in one process.

For each scenario (physics mode, a short run): the loop's wall time per control period
(the run's own ``wall_time_s`` less its start-up, over its periods), the clearance
measurement's time per recorded period (:func:`~iiwa_coop.run.sim.record_clearance` over
the same rows, again), and their ratio; then ``mj_step`` of the scenario's scene with
contacts on and with ``physics.contacts: none``, at the run's recorded states (each state
set, then one step; interleaved in rounds, the median of the rounds), and their ratio.

    python benchmarks/bench_clearance.py [--duration 0.5] [--scenarios circle10 tray6 ring100]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import mujoco

from iiwa_coop.config import apply_override, parse_scenario, read_yaml
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.run.sim import record_clearance, recorded_qpos, simulate
from iiwa_coop.world.scene import build_scene

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
ROUNDS = 5


def measure(name: str, duration_s: float) -> dict:
    raw = read_yaml(SCENARIOS / f"{name}.yaml")
    for item in (f"duration={duration_s}", "mode=physics", "output.video=false"):
        apply_override(raw, item)
    s, _ = parse_scenario(raw)
    rollout = simulate(s)
    period_s = (rollout.wall_time_s - rollout.startup_s) / max(1, rollout.control_steps - 1)
    rows = len(rollout.series["t"])
    started = time.perf_counter()
    record_clearance(rollout, rollout.scene)
    clearance_s = (time.perf_counter() - started) / rows
    qpos = recorded_qpos(rollout, rollout.scene)[:: max(1, rows // 100)]
    scenes = {on: build_scene(replace(scene_config(s), contacts=on)) for on in (True, False)}
    step_s: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(ROUNDS):
        for on, scene in scenes.items():
            data = scene.make_data()
            started = time.perf_counter()
            for q in qpos:
                data.qpos[:] = q
                data.qvel[:] = 0.0
                mujoco.mj_step(scene.model, data)
            step_s[on].append((time.perf_counter() - started) / len(qpos))
    on_s, off_s = statistics.median(step_s[True]), statistics.median(step_s[False])
    return {
        "scenario": name,
        "arms": s.arms.count,
        "loop_period_ms": 1e3 * period_s,
        "clearance_per_recorded_period_ms": 1e3 * clearance_s,
        "clearance_over_period": clearance_s / period_s,
        "mj_step_contacts_on_ms": 1e3 * on_s,
        "mj_step_contacts_off_ms": 1e3 * off_s,
        "mj_step_on_over_off": on_s / off_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=0.5)
    parser.add_argument("--scenarios", nargs="+", default=["circle10", "tray6", "ring100"])
    args = parser.parse_args()
    for name in args.scenarios:
        print(json.dumps(measure(name, args.duration)))


if __name__ == "__main__":
    main()
