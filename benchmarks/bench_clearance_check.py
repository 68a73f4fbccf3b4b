"""The clearance check of ``iiwa-coop validate`` against real runs.

Reads a finished sweep's ``results.jsonl`` (for example ``sweeps/clearance200.yaml``), and
for each run without ``controller.avoidance`` runs the check (``reach.check_reach``) on the
same scenario: does it predict a pair of arms, or an arm and the payload, within
``physics.safety_distance``? The run's own ``arm_clearance_min_m`` and
``arm_payload_clearance_min_m`` (MuJoCo's distance query on the recorded state) are the
truth. Prints the agreement, and the seeds where the two disagree.

    python benchmarks/bench_clearance_check.py sweeps/clearance200-<stamp>/results.jsonl
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from iiwa_coop.config import load_scenario
from iiwa_coop.run.reach import check_reach


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a sweep's results.jsonl")
    parser.add_argument("--limit", type=int, default=None, help="the first N runs only")
    args = parser.parse_args()
    sweep = args.results.parent
    base = (sweep / "sweep.yaml").resolve()
    rows = [json.loads(line) for line in args.results.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if r["overrides"].get("controller.avoidance") is None]
    rows = sorted(rows, key=lambda r: r["seed"])[: args.limit]
    table = {(True, True): [], (True, False): [], (False, True): [], (False, False): []}
    base_path = _base_scenario(base)
    for row in rows:
        s = load_scenario(base_path, row["set"])[0]
        report = check_reach(s)
        metrics = row["metrics"]
        safety = s.physics.safety_distance
        truth = min(metrics["arm_clearance_min_m"], metrics["arm_payload_clearance_min_m"]) < safety
        predicted = bool(report.encounters)
        table[(predicted, truth)].append(row["seed"])
        print(
            f"seed {row['seed']}: check {'within' if predicted else 'clear'}, run "
            f"{'within' if truth else 'clear'} (arm-arm {metrics['arm_clearance_min_m']:.4f} m, "
            f"arm-payload {metrics['arm_payload_clearance_min_m']:.4f} m)",
            flush=True,
        )
    agree = len(table[(True, True)]) + len(table[(False, False)])
    print(
        f"{len(rows)} runs: agreement {agree} of {len(rows)}; both within "
        f"{len(table[(True, True)])}, both clear {len(table[(False, False)])}; check within but "
        f"run clear: seeds {table[(True, False)]}; check clear but run within: seeds "
        f"{table[(False, True)]}"
    )


def _base_scenario(sweep_yaml: Path) -> Path:
    """The base scenario that a sweep's ``sweep.yaml`` names (relative to the sweep file)."""
    import yaml

    spec = yaml.safe_load(sweep_yaml.read_text())
    return (sweep_yaml.parent / spec["base"]).resolve()


if __name__ == "__main__":
    main()
