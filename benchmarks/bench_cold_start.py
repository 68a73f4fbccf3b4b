"""The cold start of this checkout against another tree's, side by side.

``run.py`` (d)'s cold start (circle10 physics, 2 control periods, an empty numba cache) in
two processes at once, this tree's and the other's, each pinned to a CPU of its own; then
again with the CPUs swapped. Both see the same load at the same time, so their ratio holds
where one tree's timings move by a third from hour to hour. Each process reports its CPU
seconds and numba's compile time per kernel, less that of the kernels it compiled inside
it (numba's ``numba:compile`` events)::

    git worktree add /tmp/before <commit> --detach
    python benchmarks/bench_cold_start.py /tmp/before            # two pairs
    python benchmarks/bench_cold_start.py /tmp/before --kernels 15

The other tree is imported by ``PYTHONPATH``, with this environment's packages. Needs two
CPUs (Linux's affinity).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

COLD_START = """
import collections, json, time
from numba.core import event
recording = event.install_recorder("numba:compile")
events = recording.__enter__()
from iiwa_coop.config import load_scenario
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import build_scene
s = load_scenario("scenarios/circle10.yaml", ["duration=0.002", "mode=physics"])[0]
rollout = simulate(s, scene=build_scene(scene_config(s)))
cpu_s = time.process_time()
recording.__exit__(None, None, None)
assert rollout.status == "completed", rollout.message
own, stack = collections.Counter(), []
for stamp, ev in events.buffer:
    if ev.is_start:
        kernel = (ev.data or {}).get("dispatcher")
        stack.append([kernel.py_func.__qualname__ if kernel else "?", stamp, 0.0])
        continue
    name, began, inner = stack.pop()
    own[name] += stamp - began - inner
    if stack:
        stack[-1][2] += stamp - began
print(json.dumps({"cpu_s": cpu_s, "kernels_s": own}))
"""


def _start(tree: Path, cpu: int, cache: str) -> subprocess.Popen:
    """The cold start of ``tree`` on ``cpu``, numba's cache in ``cache`` (empty)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(tree)}
    return subprocess.Popen(
        [sys.executable, "-c", COLD_START],
        cwd=tree,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        preexec_fn=lambda: os.sched_setaffinity(0, {cpu}),
    )


def _pair(trees: tuple[Path, Path], cpus: tuple[int, int]) -> list[dict]:
    """Both trees' cold starts at once, ``trees[k]`` on ``cpus[k]``."""
    with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
        running = [_start(trees[k], cpus[k], cache) for k, cache in enumerate((a, b))]
        outs = [p.communicate()[0] for p in running]
    if any(p.returncode for p in running):
        raise SystemExit(f"a cold start failed: exit codes {[p.returncode for p in running]}")
    return [json.loads(out.strip().splitlines()[-1]) for out in outs]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("other", type=Path, help="the tree to compare with (a worktree)")
    parser.add_argument("--pairs", type=int, default=2, help="pairs of runs (default 2)")
    parser.add_argument("--kernels", type=int, default=10, help="kernels to list (default 10)")
    args = parser.parse_args()
    cpus = sorted(os.sched_getaffinity(0))[:2]
    if len(cpus) < 2:
        raise SystemExit("needs two CPUs")
    trees = (args.other.resolve(), HERE)
    kernels: list[collections.Counter] = [collections.Counter(), collections.Counter()]
    print("CPU s of the cold start: other, this, this / other")
    for k in range(args.pairs):
        order = (cpus[0], cpus[1]) if k % 2 == 0 else (cpus[1], cpus[0])
        other, this = _pair(trees, order)
        before, now = other["cpu_s"], this["cpu_s"]
        print(f"  {before:6.1f}  {now:6.1f}  {now / before:.3f}")
        for total, run in zip(kernels, (other, this), strict=True):
            total.update(run["kernels_s"])
    names = sorted(set(kernels[0]) | set(kernels[1]), key=lambda n: kernels[1][n] - kernels[0][n])
    shown = names[: args.kernels // 2] + names[-(args.kernels - args.kernels // 2) :]
    print("compile s per kernel (mean of the pairs): other, this, the change")
    for name in dict.fromkeys(shown):
        a, b = kernels[0][name] / args.pairs, kernels[1][name] / args.pairs
        print(f"  {a:6.2f}  {b:6.2f}  {b - a:+6.2f}  {name}")


if __name__ == "__main__":
    main()
