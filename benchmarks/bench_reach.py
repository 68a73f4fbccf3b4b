"""The reachability check against real runs, and what the reachable start gives.

For seeds 0..N-1 of a scenario (default circle10, kinematic, 10 s), this runs the scenario
in-process (runner.run_scenario, nothing written) and records per seed: infeasible_steps,
tracking_error_max_m (over t >= settle_time) and, per arm, the first infeasible period; and
the check (reach.check_reach) with its windows, worst miss and time. Rows go to a JSON-lines
cache (one per seed and start), so an interrupted sweep resumes where it stopped.

    python benchmarks/bench_reach.py --seeds 200                   # the paper's random start
    python benchmarks/bench_reach.py --seeds 200 --start reachable # arms.initial_joints.reachable

Then it prints: of the seeds the check flags, how many went infeasible; of those it clears,
how many stayed feasible; the agreement; and how many seeds keep infeasible_steps at 0 and
tracking within 1e-4 m over t >= settle_time.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from iiwa_coop.config import load_scenario
from iiwa_coop.run import reach
from iiwa_coop.run.reach import check_reach
from iiwa_coop.run.runner import run_scenario

PAPER_LEVEL_M = 1e-4


def load(scenario_path: str, seed: int, start: str):
    overrides = [f"seed={seed}", "mode=kinematic", "output.video=false", "output.plots=false"]
    if start == "reachable":
        overrides.append("arms.initial_joints.reachable=true")
    return load_scenario(scenario_path, overrides)[0]


def check(s) -> dict:
    """The check's answer per arm, and its time (s)."""
    t0 = time.perf_counter()
    report = check_reach(s)
    return {
        "check_s": time.perf_counter() - t0,
        "flagged": {a.arm: [a.windows_s, a.worst_miss_m] for a in report.unreachable},
        "margin_rad": [a.margin_rad for a in report.arms],
        "clearance_m_s": [a.speed_clearance_m_s for a in report.arms],
        "velocity_from_s": [a.velocity_from_s for a in report.arms],
    }


def measure(scenario_path: str, seed: int, start: str) -> dict:
    t0 = time.perf_counter()
    s = load(scenario_path, seed, start)
    load_s = time.perf_counter() - t0
    answer = check(s)
    result = run_scenario(s, write=False)
    series, metrics = result.rollout.series, result.metrics
    infeasible = series["infeasible"]
    first = {
        int(i) + 1: float(series["t"][np.argmax(infeasible[:, i])])
        for i in np.flatnonzero(infeasible.any(axis=0))
    }
    return {
        "seed": seed,
        "start": start,
        "infeasible_steps": metrics["infeasible_steps"],
        "tracking_error_max_m": metrics["tracking_error_max_m"],
        "status": result.rollout.status,
        "first_infeasible_s": first,
        "load_s": load_s,
    } | answer


def summarise(rows: list[dict]) -> str:
    flagged = [r for r in rows if r["flagged"]]
    cleared = [r for r in rows if not r["flagged"]]
    went = sum(r["infeasible_steps"] > 0 for r in flagged)
    stayed = sum(r["infeasible_steps"] == 0 for r in cleared)
    good = sum(
        r["infeasible_steps"] == 0 and r["tracking_error_max_m"] <= PAPER_LEVEL_M for r in rows
    )
    arm_match = sum(
        {int(a) for a in r["flagged"]} == {int(a) for a in r["first_infeasible_s"]} for r in flagged
    )
    check_s = np.array([r["check_s"] for r in rows])
    return "\n".join(
        [
            f"seeds: {len(rows)}",
            f"flagged by the check: {len(flagged)}, of which infeasible in the run: {went}"
            f" (same arms: {arm_match})",
            f"cleared by the check: {len(cleared)}, of which feasible in the run: {stayed}",
            f"agreement: {went + stayed}/{len(rows)} = {100 * (went + stayed) / len(rows):.1f} %",
            f"infeasible_steps == 0 and tracking <= 1e-4 m (t >= settle): {good}/{len(rows)}",
            f"check time: median {np.median(check_s):.3f} s, max {check_s.max():.3f} s",
        ]
    )


def timing(scenario_path: str, seeds: range, start: str, repeats: int = 5) -> str:
    """Median seconds of load_scenario alone and of check_reach (what validate adds), in
    this process after one warm-up (imports and numba's kernels warm, no cached scene)."""
    check_reach(load_scenario(scenario_path, ["seed=0"])[0])
    load_s, check_s = [], []
    for seed in seeds:
        for _ in range(repeats):
            t0 = time.perf_counter()
            s = load(scenario_path, seed, start)
            t1 = time.perf_counter()
            reach.clear_caches()  # the scene is built again, as in a fresh validate
            check_reach(s)
            load_s.append(t1 - t0)
            check_s.append(time.perf_counter() - t1)
    load_med, check = float(np.median(load_s)), float(np.median(check_s))
    return (
        f"{scenario_path} ({start} start): load {load_med:.3f} s, reachability check {check:.3f} s "
        f"(median of {len(check_s)}; check / load = {check / load_med:.1f})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="scenarios/circle10.yaml")
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--first", type=int, default=0)
    parser.add_argument("--start", choices=("paper", "reachable"), default="paper")
    parser.add_argument("--cache", type=Path, default=Path("runs/reach_runs.jsonl"))
    parser.add_argument("--timing", action="store_true", help="time the check, run nothing")
    parser.add_argument("--recheck", action="store_true", help="redo the check on cached runs")
    args = parser.parse_args()
    if args.timing:
        print(timing(args.scenario, range(args.first, args.first + args.seeds), args.start))
        return
    done = {}
    if args.cache.exists():
        for line in args.cache.read_text().splitlines():
            row = json.loads(line)
            if row.get("scenario", args.scenario) == args.scenario:
                done[(row["seed"], row["start"])] = row
    if args.recheck:  # the runs as cached, the check as it is now
        for (seed, start), row in done.items():
            row.update(check(load(args.scenario, seed, start)))
        args.cache.write_text("".join(json.dumps(row) + "\n" for row in done.values()))
    for seed in range(args.first, args.first + args.seeds):
        if (seed, args.start) in done:
            continue
        row = measure(args.scenario, seed, args.start) | {"scenario": args.scenario}
        done[(seed, args.start)] = row
        with args.cache.open("a") as out:
            out.write(json.dumps(row) + "\n")
        print(
            f"seed {seed}: infeasible_steps {row['infeasible_steps']}, tracking "
            f"{row['tracking_error_max_m']:.2e} m, flagged arms {list(row['flagged'])}",
            flush=True,
        )
    rows = [
        done[(seed, args.start)]
        for seed in range(args.first, args.first + args.seeds)
        if (seed, args.start) in done
    ]
    print(summarise(rows))


if __name__ == "__main__":
    main()
