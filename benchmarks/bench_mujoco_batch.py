"""Physics only, K circle10 simulations at once: MuJoCo's own batch
(``mujoco.batch.Batch``, new in MuJoCo 4.2) against the way iiwa-coop steps many
simulations (``run_batch``, the vector environment): one ``MjData`` each, stepped by a
compiled loop that calls ``mj_step`` through MuJoCo's C API (:mod:`iiwa_coop.world.capi`),
without Python's lock, one thread per share of the simulations.

Every simulation starts at the scene's ``home`` key and holds still (zero velocity
targets, the home load torques): the physics a ``hold`` run steps. Per repetition,
interleaved, the wall time of ``--steps`` steps of all ``--sims`` simulations:

- ``Batch.step()`` once a step, as a controller that reads the state every control period
  must call it (circle10 takes one physics step a period), on 1 and on T threads;
- ``Batch.step(nstep=steps)``, once: the batch's own floor, no Python between steps;
- both again with ``persistent=True`` (one ``MjData`` per simulation, kept between calls,
  as the C API loop keeps them);
- the C API loop, on 1 and on T threads (T = the CPUs this process may use).

Reported: steps per wall second (a step of one simulation counts one), best of the
repetitions; and whether every path ends on the same ``qpos``, to the bit (MuJoCo promises
the batch's to equal a loop over one ``MjData`` per simulation).

    python benchmarks/bench_mujoco_batch.py [--sims 64] [--steps 200] [--reps 3]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import threading
import time
from collections.abc import Callable

import mujoco
import numpy as np

from iiwa_coop.config import load_scenario
from iiwa_coop.jit import njit
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.world.capi import call_model_data, function_addresses
from iiwa_coop.world.scene import build_scene

try:
    import mujoco.batch
except ImportError:  # pyproject allows MuJoCo 4.0; the batch came with 4.2
    raise SystemExit(f"mujoco.batch needs MuJoCo 4.2 or later, not {mujoco.__version__}") from None

CIRCLE10 = "scenarios/circle10.yaml"


@njit(nogil=True)
def step_each(mj_step: int, model: int, datas: np.ndarray, n_steps: int) -> None:
    """``n_steps`` calls of ``mj_step`` on each ``mjData`` at the addresses ``datas``, one
    simulation after the other (as a batch's thread runs its runs)."""
    for data in datas:
        for _ in range(n_steps):
            call_model_data(mj_step, model, data)


def c_api_loop(
    model: mujoco.MjModel, datas: list[mujoco.MjData], n_steps: int, n_threads: int
) -> tuple[float, np.ndarray]:
    """Wall seconds of ``n_steps`` steps of every simulation, its share of ``datas`` on each
    of ``n_threads`` threads; and the simulations' ``qpos`` after them."""
    mj_step = function_addresses()["mj_step"]
    addresses = np.array([d._address for d in datas], dtype=np.intp)
    threads = [
        threading.Thread(target=step_each, args=(mj_step, model._address, share, n_steps))
        for share in np.array_split(addresses, n_threads)
    ]
    wall = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return time.perf_counter() - wall, np.array([d.qpos for d in datas])


def batch_loop(batch: mujoco.batch.Batch, n_steps: int, per_step: bool) -> tuple[float, np.ndarray]:
    """Wall seconds of ``n_steps`` steps of every simulation of ``batch``: one call a step
    (``per_step``), or one call of ``n_steps``; and the simulations' ``qpos`` after them."""
    wall = time.perf_counter()
    if per_step:
        for _ in range(n_steps):
            batch.step()
    else:
        batch.step(nstep=n_steps)
    return time.perf_counter() - wall, batch.bind("qpos").copy()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sims", type=int, default=64)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    s = load_scenario(CIRCLE10, ["mode=physics"])[0]
    scene = build_scene(scene_config(s))
    model, home = scene.model, scene.model.key("home").id
    counts = sorted({1, len(os.sched_getaffinity(0))})
    batches = {
        (t, kept): mujoco.batch.Batch(model, nsim=args.sims, nthread=t, persistent=kept)
        for t in counts
        for kept in (False, True)
    }
    datas = [scene.make_data() for _ in range(args.sims)]
    c_api_loop(model, datas[:1], 1, 1)  # compiles the loop
    paths: dict[str, Callable[[], tuple[float, np.ndarray]]] = {}
    for t in counts:
        on = f"{t} thread{'s' * (t > 1)}"
        for kept, kind in ((False, "batch"), (True, "persistent batch")):
            paths[f"{kind}, a call a step, {on}"] = functools.partial(
                batch_loop, batches[t, kept], args.steps, True
            )
            paths[f"{kind}, one call, {on}"] = functools.partial(
                batch_loop, batches[t, kept], args.steps, False
            )
        paths[f"C API loop, {on}"] = functools.partial(c_api_loop, model, datas, args.steps, t)
    walls: dict[str, list[float]] = {name: [] for name in paths}
    ends = []
    for _ in range(args.reps):
        for name, path in paths.items():
            for data in datas:
                mujoco.mj_resetDataKeyframe(model, data, home)
                mujoco.mj_forward(model, data)
            for batch in batches.values():
                batch.reset(keyframe=home)
            wall, qpos = path()
            walls[name].append(wall)
            ends.append(qpos)
    out = {
        "sims": args.sims,
        "steps": args.steps,
        "steps_per_s": {name: args.sims * args.steps / min(w) for name, w in walls.items()},
        "same_qpos_to_the_bit": all(np.array_equal(ends[0], end) for end in ends),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
