"""Import cost of the data-only modules, in fresh interpreters (the median of repetitions,
interleaved so that the machine's load hits every module alike).

``iiwa_coop.config`` and ``iiwa_coop.results.metrics`` must load neither MuJoCo nor numba (the
tests check that); this reports how long they take next to ``numpy`` alone (the floor) and
to ``iiwa_coop.run.sim`` (everything a run needs).

    python benchmarks/bench_imports.py [--reps 7]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

MODULES = (
    "numpy",
    "iiwa_coop.config",
    "iiwa_coop.results.metrics",
    "iiwa_coop.cli",
    "iiwa_coop.run.sim",
)
PROBE = (
    "import json, sys, time; t = time.perf_counter(); import {module}; "
    "dt = time.perf_counter() - t; "
    "print(json.dumps([dt, [m for m in ('mujoco', 'numba') if m in sys.modules]]))"
)


def import_s(module: str) -> tuple[float, list[str]]:
    """Seconds to import ``module`` in a fresh interpreter, and the heavy modules it loaded."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(module=module)],
        capture_output=True,
        text=True,
        check=True,
    )
    seconds, heavy = json.loads(out.stdout)
    return seconds, heavy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=7)
    args = parser.parse_args()
    times: dict[str, list[float]] = {m: [] for m in MODULES}
    heavy: dict[str, list[str]] = {}
    for _ in range(args.reps):
        for module in MODULES:
            seconds, heavy[module] = import_s(module)
            times[module].append(seconds)
    floor = statistics.median(times["numpy"])
    print(f"{'module':<20} {'median s':>9} {'x numpy':>8}  loads")
    for module in MODULES:
        median = statistics.median(times[module])
        loads = ", ".join(heavy[module]) or "neither mujoco nor numba"
        print(f"{module:<20} {median:9.3f} {median / floor:8.1f}  {loads}")


if __name__ == "__main__":
    main()
