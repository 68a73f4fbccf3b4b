"""The clearance check of ``iiwa-coop validate`` against real runs.

Reads a finished sweep's ``results.jsonl`` (for example ``sweeps/clearance200.yaml``), and
for each run without ``controller.avoidance`` runs the check (``reach.check_reach``) on the
same scenario: does it predict a pair of arms, or an arm and the payload or a pedestal, within
``physics.safety_distance``? The run's own ``arm_clearance_min_m``,
``arm_payload_clearance_min_m`` and ``arm_pedestal_clearance_min_m`` (MuJoCo's distance
query on the recorded state) are the truth. Prints the agreement, and the seeds where the
two disagree.

    python benchmarks/bench_clearance_check.py sweeps/clearance200-<stamp>/results.jsonl
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import yaml

from iiwa_coop.config.load import apply_override, parse_scenario
from iiwa_coop.run.reach import check_reach

CLEARANCE_KINDS = ("", "payload_", "pedestal_")  # arm_<kind>clearance_min_m in summary.json


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a sweep's results.jsonl")
    parser.add_argument("--limit", type=int, default=None, help="the first N runs only")
    args = parser.parse_args()
    base = yaml.safe_load((args.results.parent / "sweep.yaml").read_text())["base_scenario"]
    rows = [json.loads(line) for line in args.results.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if r["overrides"].get("controller.avoidance") is None]
    rows = sorted(rows, key=lambda r: r["seed"])[: args.limit]
    table = {(True, True): [], (True, False): [], (False, True): [], (False, False): []}
    for row in rows:
        raw = copy.deepcopy(base)
        for item in row["set"]:
            apply_override(raw, item)
        s = parse_scenario(raw)[0]
        report = check_reach(s)
        metrics = row["metrics"]
        safety = s.physics.safety_distance
        least_m = min(metrics[f"arm_{kind}clearance_min_m"] for kind in CLEARANCE_KINDS)
        truth = least_m < safety
        predicted = bool(report.encounters)
        table[(predicted, truth)].append(row["seed"])
        print(
            f"seed {row['seed']}: check {'within' if predicted else 'clear'}, run "
            f"{'within' if truth else 'clear'} (least {1e3 * least_m:.1f} mm)",
            flush=True,
        )
    agree = len(table[(True, True)]) + len(table[(False, False)])
    print(
        f"{len(rows)} runs: agreement {agree} of {len(rows)}; both within "
        f"{len(table[(True, True)])}, both clear {len(table[(False, False)])}; check within but "
        f"run clear: seeds {table[(True, False)]}; check clear but run within: seeds "
        f"{table[(False, True)]}"
    )


if __name__ == "__main__":
    main()
