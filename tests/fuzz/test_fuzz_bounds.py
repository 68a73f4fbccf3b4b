"""Bounded work before anything runs, fuzzed: the cost estimate counts the reachability
check's samples (the campaign's two runaway validations among the seeds); the leaderless
check equals a brute-force reference on random fault sets and reads each fault's window a
bounded number of times (1000 link_down windows); sweeps are counted before they are
expanded; repeated warnings come out as one line with their count."""

from __future__ import annotations

import collections
import copy
import math
import random
import re

import numpy as np
import pytest
import yaml

from iiwa_coop.comms.topology import check_graph
from iiwa_coop.config import parse_scenario
from iiwa_coop.config.checks import MAX_REACH_SAMPLES, check_cost, estimate_cost
from iiwa_coop.config.schema import _Fault
from iiwa_coop.errors import ConfigError, CostError
from iiwa_coop.sweep import spec as spec_module
from iiwa_coop.sweep.spec import MAX_RUNS, load_sweep
from tests.conftest import load_raw

SEED = 20261223
CIRCLE_PEAK_M_S = 2 * math.pi * 0.1 / 10.0  # circle10: radius 0.1 m, period 10 s
RUNAWAY = [  # the campaign's validations that ran out of memory or time
    {"duration": 1e6, "timestep": 0.1, "control_dt": 0.1, "output.record_every": 100},
    {"mode": "physics", "duration": 1e5, "output.record_every": 1000},
]


def _circle10(**changes) -> dict:
    raw = load_raw("circle10") | {"mode": "kinematic", "duration": 0.05}
    raw["output"] = {"dir": "out", "video": False, "plots": False}
    for key, value in changes.items():
        node = raw
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return raw


def _cost_cases(rng: random.Random, n: int) -> list[dict]:
    cases = copy.deepcopy(RUNAWAY)
    for _ in range(n):
        control_dt = rng.choice([0.001, 0.01, 0.1])
        cases.append({
            "duration": 10 ** rng.uniform(-1, 7),
            "control_dt": control_dt,
            "timestep": control_dt / rng.choice([1, 2, 5, 10]),
            "output.record_every": rng.choice([1, 10, 100, 1000]),
            "mode": rng.choice(["kinematic", "physics"]),
        })  # fmt: skip
    return cases


def test_the_cost_estimate_counts_the_reachability_samples():
    """Per arm, one sample per min(0.05 s, 1 mm / peak speed) over the duration, plus one:
    the closed form of circle10's peak speed, 2 pi r / T, gives the count to one sample."""
    refused = collections.Counter()
    cases = _cost_cases(random.Random(SEED), 40)
    for k, case in enumerate(cases):
        try:
            s, _ = parse_scenario(_circle10(**case))
        except ConfigError:
            refused["by the scenario checks"] += 1
            continue
        step_s = min(0.05, 1e-3 / CIRCLE_PEAK_M_S)
        truth = s.arms.count * (math.ceil(s.duration / step_s) + 1)
        assert estimate_cost(s)["reach_samples"] == pytest.approx(truth, abs=s.arms.count)
        try:
            check_cost(s)
        except CostError as err:
            refused[str(err.value).split(" ", 1)[1]] += 1  # '6.28e+08 reachability samples'
            continue
        assert truth <= MAX_REACH_SAMPLES * 1.001, case
        if k < len(RUNAWAY):
            pytest.fail(f"the campaign's case {case} passed the cost check")
    print(f"{len(cases)} cost cases: {dict(refused)} refused")
    for case in RUNAWAY:
        with pytest.raises(CostError, match="reachability samples"):
            check_cost(parse_scenario(_circle10(**case))[0])


def _reference(s) -> set[tuple[float, float, tuple[int, ...]]]:
    """Brute force: every interval, every fault, the graph rebuilt from nothing."""
    import networkx as nx

    d = s.duration
    cuts = [f for f in s.faults if f.type in ("link_down", "leader_loss")]
    times = sorted({0.0, *(t for f in cuts for t in f.window_s(d))} - {d})
    found = set()
    for a, b in zip(times, [*times[1:], d], strict=True):
        active = [f for f in cuts if f.window_s(d)[0] <= a < f.window_s(d)[1]]
        if not active:
            continue
        down = {tuple(sorted(f.edge)) for f in active if f.type == "link_down"}
        leaders = set(s.topology.leaders) - {f.arm for f in active if f.type == "leader_loss"}
        graph = nx.Graph()
        graph.add_nodes_from(range(1, s.arms.count + 1))
        graph.add_edges_from(
            e for e in map(tuple, map(sorted, s.edge_list(s.topology))) if e not in down
        )
        found |= {
            (a, b, tuple(sorted(c))) for c in nx.connected_components(graph) if not c & leaders
        }
    return found


_LEADERLESS = re.compile(r"for (\S+) s <= t < (\S+) s arms \[([\d, ]+)\] have no leader")


def _random_faults(rng: random.Random, s_raw: dict) -> list[dict]:
    edges = [list(e) for e in s_raw["topology"]["edges"]]
    faults = []
    for _ in range(rng.randint(1, 12)):
        start = round(rng.uniform(0, 0.9), 3)
        if rng.random() < 0.8:
            end = round(rng.uniform(start + 0.001, 1.0), 3)
            faults.append(
                {"type": "link_down", "edge": rng.choice(edges), "from": start, "to": end}
            )
        else:
            faults.append(
                {
                    "type": "leader_loss",
                    "arm": rng.choice(s_raw["topology"]["leaders"]),
                    "at": start,
                }
            )
    return faults


def test_the_leaderless_check_equals_brute_force_on_random_faults():
    rng = random.Random(SEED)
    base = _circle10(duration=1.0)
    warned = 0
    for _ in range(80):
        raw = copy.deepcopy(base)
        raw["faults"] = _random_faults(rng, raw)
        s, warnings = parse_scenario(raw)
        got = {
            (float(a), float(b), tuple(int(x) for x in arms.split(", ")))
            for line in warnings
            for a, b, arms in _LEADERLESS.findall(line)
        }
        want = {(float(f"{a:g}"), float(f"{b:g}"), c) for a, b, c in _reference(s)}
        assert got == want, raw["faults"]
        warned += bool(got)
    assert warned >= 10  # the generator does cut leaders off


def test_1000_link_down_windows_read_each_window_a_bounded_number_of_times(monkeypatch):
    """The campaign's 60 kB value: 1000 short windows. The check used to compare every fault
    with every other at every interval (about 2e9 comparisons); each window is now read a
    few times, whatever the count."""
    calls = collections.Counter()
    window_s = _Fault.window_s

    def counted(self, duration_s):
        calls["window_s"] += 1
        return window_s(self, duration_s)

    monkeypatch.setattr(_Fault, "window_s", counted)
    raw = _circle10(duration=1.0)
    raw["faults"] = [
        {
            "type": "link_down",
            "edge": [1 + k % 9, 2 + k % 9],
            "from": k * 1e-3,
            "to": k * 1e-3 + 4e-4,
        }
        for k in range(1000)
    ]
    assert len(yaml.safe_dump(raw["faults"])) > 50_000
    parse_scenario(raw)
    assert calls["window_s"] <= 3 * 1000, calls


def _write_sweep(tmp_path, body: dict) -> object:
    (tmp_path / "B.yaml").write_text(yaml.safe_dump(_circle10()))
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"name": "f", "base": "B.yaml", **body}, width=10**9))
    return path


def test_sweeps_are_counted_before_they_are_expanded(tmp_path, monkeypatch):
    rng = random.Random(SEED)
    cases = [  # the campaign's: still growing at 1.6 to 4.9 GB after 60 s
        ({"seeds": 10**7}, "seeds"),
        ({"random": {"n": 10**7, "keys": {"controller.k": {"uniform": [0, 1]}}}}, "random.n"),
        ({"grid": {"controller.k": list(range(1000)), "observer.k1": list(range(1000)),
                   "observer.k2": list(range(1, 1001))}}, "grid"),
    ]  # fmt: skip
    for _ in range(30):
        factors = {
            "grid": rng.randint(1, 400),
            "random.n": rng.randint(1, 400),
            "seeds": rng.randint(1, 400),
        }
        body = {"grid": {"controller.k": [float(k) for k in range(factors["grid"])]}}
        body["random"] = {"n": factors["random.n"], "keys": {"observer.k1": {"uniform": [1, 2]}}}
        body["seeds"] = factors["seeds"]
        if math.prod(factors.values()) > MAX_RUNS:
            cases.append((body, max(factors, key=lambda k: factors[k])))

    def never(*args):
        raise AssertionError("expanded before it was counted")

    for name in ("_grid_points", "_random_draws", "_check_values"):
        monkeypatch.setattr(spec_module, name, never)
    for body, key in cases:
        with pytest.raises(ConfigError) as err:
            load_sweep(_write_sweep(tmp_path, body))
        assert err.value.key == key and f"at most {MAX_RUNS} runs" in str(err.value)
    assert len(cases) >= 10


def _lambda_min_h(raw: dict) -> float:
    n = raw["arms"]["count"]
    adjacency = np.zeros((n, n))
    for i, j in raw["topology"]["edges"]:
        adjacency[i - 1, j - 1] = adjacency[j - 1, i - 1] = 1
    h = np.diag(adjacency.sum(axis=1)) - adjacency
    h[[a - 1 for a in raw["topology"]["leaders"]], [a - 1 for a in raw["topology"]["leaders"]]] += 1
    return float(np.linalg.eigvalsh(h)[0])


def test_gain_warnings_over_a_grid_are_one_line_with_the_count_and_the_ranges(tmp_path):
    rng = random.Random(SEED)
    lam = _lambda_min_h(_circle10())
    for _ in range(3):
        k1 = sorted(rng.sample(range(1, 60), 12))
        k2 = sorted(rng.sample(range(1, 30), 3))
        sweep = load_sweep(_write_sweep(tmp_path, {"grid": {"observer.k1": k1, "observer.k2": k2}}))
        bad = [(a, b) for a in k1 for b in k2 if not a < 4 * b * lam]
        lines = [w for w in sweep.warnings if "lambda_min(H) fails" in w]
        if len(bad) > 1:
            (line,) = lines
            lo, hi = min(a for a, _ in bad), max(a for a, _ in bad)
            assert line.startswith(
                f"{len(bad)} of {len(k1) * len(k2)} points: topology: k1 = {lo}..{hi},"
            )
        else:
            assert len(lines) == len(bad)


def test_duplicate_edges_are_one_line_with_their_count():
    rng = random.Random(SEED)
    ring = [[i, i % 10 + 1] for i in range(1, 11)]
    for n_duplicates in [60_000, *(rng.randint(0, 12) for _ in range(20))]:
        edges = ring + [list(rng.choice(ring))[:: rng.choice([1, -1])] for _ in range(n_duplicates)]
        warnings = check_graph(10, edges, [1], "topology")
        count = sum(n - 1 for n in collections.Counter(tuple(sorted(e)) for e in edges).values())
        assert count == n_duplicates
        if count > 3:
            (line,) = warnings
            assert line.startswith(f"topology.edges: {count} duplicate edges ignored")
        else:
            assert len(warnings) == count
