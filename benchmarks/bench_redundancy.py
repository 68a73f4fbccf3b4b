"""Recovery after an unreachable window: the paper's scheme against
``controller.infeasible: least_squares`` (with either objective), on circle10 kinematic.

For each seed, the time at which the tracking error falls below 1e-4 m for good, measured
from the end of the window in which the failing arm's flange target is out of reach (issue
13's bounded-IK figures: seed 0 arm 10 to 4.6 s, seed 4 arm 1 to 5.75 s, seed 11 arm 2 to
6.75 s, seed 21 arm 1 to 6.0 s), with the largest |lambda| and the infeasible time.

    python benchmarks/bench_redundancy.py            # seeds 0 4 11 21
    python benchmarks/bench_redundancy.py --seeds 0  # one seed
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from iiwa_coop.config import load_scenario
from iiwa_coop.results.metrics import summarize, tracking_error
from iiwa_coop.run.sim import simulate

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"
WINDOW_END_S = {0: 4.6, 4: 5.75, 11: 6.75, 21: 6.0}
VARIANTS = {
    "paper": [],
    "centring+least_squares": [
        "controller.redundancy=centring",
        "controller.infeasible=least_squares",
    ],
    "min_norm+least_squares": ["controller.infeasible=least_squares"],
    "centring+ls, eps 1e-5": [
        "controller.redundancy=centring",
        "controller.infeasible=least_squares",
        "controller.eps=1e-5",
    ],
}
LEVEL_M = 1e-4


def recovery(seed: int, overrides: list[str]) -> dict[str, float]:
    """One run: when the error is below LEVEL_M for good, and the run's summary figures."""
    s = load_scenario(SCENARIO, ["mode=kinematic", f"seed={seed}", *overrides])[0]
    rollout = simulate(s)
    t_s = rollout.series["t"]
    err_m = tracking_error(rollout.series).max(axis=1)
    above = np.flatnonzero(err_m > LEVEL_M)
    summary = summarize(rollout)
    return {
        "below_from_s": float(t_s[above[-1]]) if above.size else 0.0,
        "tracking_error_max_m": summary["tracking_error_max_m"],
        "lambda_abs_max": summary["lambda_abs_max"],
        "infeasible_s": max(summary["infeasible_s_per_arm"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(WINDOW_END_S))
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    args = parser.parse_args()
    for seed in args.seeds:
        end_s = WINDOW_END_S.get(seed, float("nan"))
        for name in args.variants:
            overrides = VARIANTS[name]
            r = recovery(seed, overrides)
            print(
                f"seed {seed:3d} {name:24s} below {LEVEL_M:g} m from {r['below_from_s']:.3f} s "
                f"({r['below_from_s'] - end_s:+.3f} s after the window), "
                f"max over t >= 5 s {r['tracking_error_max_m']:.2e} m, "
                f"|lambda| max {r['lambda_abs_max']:.0f}, infeasible {r['infeasible_s']:.3f} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
