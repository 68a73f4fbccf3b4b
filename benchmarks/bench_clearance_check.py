"""The clearance check of ``iiwa-coop validate`` against real runs.

Reads a finished sweep's ``results.jsonl`` (for example ``sweeps/clearance200.yaml``), and
for each run without ``controller.avoidance`` runs the check (``reach.check_reach``) on the
same scenario. For each kind of pair (two arms, an arm and the payload, an arm and a
pedestal): does the check predict one within ``physics.safety_distance``? The run's own
``arm_clearance_min_m``, ``arm_payload_clearance_min_m`` and
``arm_pedestal_clearance_min_m`` (MuJoCo's distance query on the recorded state) are the
truth. Prints, per kind, the agreement and the seeds where the two disagree.

    python benchmarks/bench_clearance_check.py sweeps/clearance200-<stamp>/results.jsonl
"""

from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import yaml

from iiwa_coop.config.load import apply_override, parse_scenario
from iiwa_coop.run.reach import Encounter, check_reach

KINDS = {"arm": "", "payload": "payload_", "pedestal": "pedestal_"}
"""Each kind of pair, and its key in summary.json: ``arm_<key>clearance_min_m``."""


def kind_of(encounter: Encounter) -> str:
    """The kind of pair of one of the check's encounters (a key of :data:`KINDS`)."""
    return "payload" if encounter.other == "the payload" else encounter.other.split()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a sweep's results.jsonl")
    parser.add_argument("--limit", type=int, default=None, help="the first N runs only")
    args = parser.parse_args()
    base = yaml.safe_load((args.results.parent / "sweep.yaml").read_text())["base_scenario"]
    rows = [json.loads(line) for line in args.results.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if r["overrides"].get("controller.avoidance") is None]
    rows = sorted(rows, key=lambda r: r["seed"])[: args.limit]
    table = {kind: {(p, t): [] for p in (True, False) for t in (True, False)} for kind in KINDS}
    for row in rows:
        raw = copy.deepcopy(base)
        for item in row["set"]:
            apply_override(raw, item)
        s = parse_scenario(raw)[0]
        predicted = {kind_of(e) for e in check_reach(s).encounters}
        line = []
        for kind, key in KINDS.items():
            least_m = row["metrics"][f"arm_{key}clearance_min_m"]
            truth = least_m < s.physics.safety_distance
            table[kind][(kind in predicted, truth)].append(row["seed"])
            line.append(
                f"{kind}: check {'within' if kind in predicted else 'clear'}, run "
                f"{1e3 * least_m:.1f} mm"
            )
        print(f"seed {row['seed']}: " + "; ".join(line), flush=True)
    for kind, cells in table.items():
        agree = len(cells[(True, True)]) + len(cells[(False, False)])
        print(
            f"{kind}: agreement {agree} of {len(rows)}; both within {len(cells[(True, True)])}, "
            f"both clear {len(cells[(False, False)])}; check within but run clear: seeds "
            f"{cells[(True, False)]}; check clear but run within: seeds {cells[(False, True)]}"
        )


if __name__ == "__main__":
    main()
