"""Long run: rhodonea6 in physics mode for 60 s (six turns of its 10 s path, the topology
switching once at 5 s), error bounds turn by turn, and memory.

Each ``output.record_every`` value runs in its own process, so each peak RSS
(``ru_maxrss``) is that run's alone. Per turn of the path (10 s), it reports the largest
tracking error |d_i - d_0|, formation spread, observer error |vhat_i - v_d|, payload
stretch and weld force. A run that does not drift shows the same bounds every turn.

Run: ``python benchmarks/bench_long_run.py [--duration 60] [--every 10 1]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from iiwa_coop.config import apply_override, parse_scenario, read_yaml
from iiwa_coop.results.metrics import displacement, max_pairwise_spread, stretch, tracking_error
from iiwa_coop.run.sim import simulate

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
TURN_S = 10.0


def child(duration_s: float, every: int) -> dict:
    """One run in this process; returns its numbers (JSON-able)."""
    raw = read_yaml(SCENARIOS / "rhodonea6.yaml")
    for item in (f"duration={duration_s}", f"output.record_every={every}"):
        apply_override(raw, item)
    s, _ = parse_scenario(raw)
    rss_before_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    started = time.perf_counter()
    rollout = simulate(s)
    wall_s = time.perf_counter() - started
    series = rollout.series
    t = series["t"]
    obs = np.linalg.norm(series["vhat"] - series["v_d"][:, None, :], axis=-1).max(axis=1)
    per_time = {
        "tracking_m": tracking_error(series).max(axis=1),
        "formation_m": max_pairwise_spread(displacement(series)),
        "observer_m_s": obs,
        "stretch_m": stretch(series),
        "weld_force_n": series["weld_force"].max(axis=1),
    }
    turns = []
    for start in np.arange(0.0, duration_s, TURN_S):
        # the first 2 s are the start-up transient; each turn after it is measured whole
        window = (t >= max(start, 2.0)) & (t < start + TURN_S)
        turns.append({k: float(v[window].max()) for k, v in per_time.items()})
    recorded_bytes = sum(v.nbytes for v in series.values())
    return {
        "record_every": every,
        "status": rollout.status,
        "simulated_s": rollout.control_steps * s.control_dt,
        "wall_s": wall_s,
        "realtime_factor": rollout.control_steps * s.control_dt / wall_s,
        "rows": len(t),
        "recorded_mib": recorded_bytes / 2**20,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_before_run_mib": rss_before_kib / 1024,
        "turns": turns,
        "infeasible_steps": int(series["infeasible"].any(axis=1).sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--every", type=int, nargs="+", default=[10, 1])
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.duration, args.child)))
        return
    for every in args.every:
        out = subprocess.run(
            [sys.executable, __file__, "--duration", str(args.duration), "--child", str(every)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        report(json.loads(out.strip().splitlines()[-1]))


def report(r: dict) -> None:
    print(
        f"record_every = {r['record_every']}: {r['status']}, {r['simulated_s']:.0f} s simulated "
        f"in {r['wall_s']:.1f} s (x{r['realtime_factor']:.2f} realtime), {r['rows']} rows "
        f"({r['recorded_mib']:.1f} MiB recorded), peak RSS {r['peak_rss_mib']:.0f} MiB "
        f"({r['rss_before_run_mib']:.0f} MiB before the run), "
        f"infeasible steps {r['infeasible_steps']}"
    )
    keys = list(r["turns"][0])
    print("  turn  " + "  ".join(f"{k:>13}" for k in keys))
    for k, turn in enumerate(r["turns"]):
        print(f"  {k + 1:4d}  " + "  ".join(f"{turn[key]:13.3e}" for key in keys))


if __name__ == "__main__":
    main()
