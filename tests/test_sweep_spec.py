"""Sweep files without Ray: expansion into runs, key-path checks, statistics of the report."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys

import numpy as np
import pytest
import yaml

from iiwa_coop.cli import main
from iiwa_coop.config import load_scenario
from iiwa_coop.errors import ConfigError
from iiwa_coop.run.runner import run_scenario
from iiwa_coop.sweep.report import ecdf, wilson_interval
from iiwa_coop.sweep.spec import SUMMARY_METRICS, estimate_cost_s, format_value, load_sweep
from tests.conftest import HANG_S, ROOT, SCENARIOS

CIRCLE10 = SCENARIOS / "circle10.yaml"


def _sweep_file(tmp_path, body: dict, name: str = "sweep.yaml"):
    body = {"name": "t", "base": str(CIRCLE10)} | body
    path = tmp_path / name
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    return path


def test_grid_samples_and_seeds_expand_in_order(tmp_path):
    path = _sweep_file(tmp_path, {
        "set": {"mode": "kinematic", "duration": 0.5},
        "grid": {"controller.k": [0, 10, 20], "observer.k1": [3, 5]},
        "samples": [{"arms.actuator_kv": 50}, {"payload.mass": 3.0}],
        "seeds": [4, 7],
    })  # fmt: skip
    sweep = load_sweep(path)
    assert len(sweep.runs) == 3 * 2 * 2 * 2
    assert [r.id for r in sweep.runs[:3]] == ["0000", "0001", "0002"]
    first, last = sweep.runs[0], sweep.runs[-1]
    assert first.overrides == (
        "mode=kinematic", "duration=0.5", "controller.k=0", "observer.k1=3",
        "arms.actuator_kv=50", "seed=4",
    )  # fmt: skip
    assert last.point == {"controller.k": 20, "observer.k1": 5, "payload.mass": 3.0}
    assert last.seed == 7
    assert sweep.varied_keys == ["controller.k", "observer.k1", "arms.actuator_kv", "payload.mass"]


def test_a_base_is_found_relative_to_the_sweep_file(tmp_path):
    (tmp_path / "scen").mkdir()
    (tmp_path / "scen" / "c.yaml").write_text(CIRCLE10.read_text())
    (tmp_path / "sw").mkdir()
    path = _sweep_file(tmp_path / "sw", {"base": "../scen/c.yaml", "seeds": 2})
    assert load_sweep(path).base_path == (tmp_path / "scen" / "c.yaml").resolve()


def test_a_run_is_the_base_with_its_overrides_as_iiwa_coop_run_reads_them(tmp_path):
    """The sweep's scenario of a run equals load_scenario(base, overrides): the same model."""
    from iiwa_coop.sweep.spec import scenario_of

    path = _sweep_file(tmp_path, {"grid": {"trajectory.radius": [0.05]}, "seeds": [3]})
    sweep = load_sweep(path)
    (run,) = sweep.runs
    mine, _ = scenario_of(sweep.base_raw, run.overrides)
    theirs, _ = load_scenario(CIRCLE10, list(run.overrides))
    assert mine == theirs and mine.seed == 3 and mine.trajectory.radius == 0.05


def test_fault_keys_build_the_faults_list_and_zero_leaves_a_fault_out(tmp_path):
    path = _sweep_file(tmp_path, {
        "base": str(SCENARIOS / "circle10_faults.yaml"),
        "grid": {"faults.packet_loss.probability": [0, 0.3], "faults.delay.steps": [0, 2]},
    })  # fmt: skip
    sweep = load_sweep(path)
    base_faults = yaml.safe_load((SCENARIOS / "circle10_faults.yaml").read_text())["faults"]
    kinds = [f["type"] for f in base_faults]
    for run in sweep.runs:
        scenario, _ = load_scenario(sweep.base_path, list(run.overrides))
        got = {f.type: f for f in scenario.faults}
        loss, steps = run.point.values()
        assert ("packet_loss" in got) == (loss > 0) and ("delay" in got) == (steps > 0)
        if loss:
            assert got["packet_loss"].probability == loss
        if steps:
            assert got["delay"].steps == steps and got["delay"].start == 4.0  # the base's window
        others = [f.type for f in scenario.faults if f.type not in ("packet_loss", "delay")]
        assert others == [k for k in kinds if k not in ("packet_loss", "delay")]


def test_random_draws_are_seeded_and_inside_their_ranges(tmp_path):
    body = {"random": {"n": 50, "seed": 3, "keys": {
        "controller.k": {"uniform": [0, 40]},
        "arms.actuator_kv": {"log_uniform": [30, 1000]},
        "controller.method": {"choice": ["rnn", "pinv"]},
        "output.fps": {"integers": [10, 12]},
    }}}  # fmt: skip
    a = load_sweep(_sweep_file(tmp_path, body, "a.yaml"))
    b = load_sweep(_sweep_file(tmp_path, body, "b.yaml"))
    assert [r.point for r in a.runs] == [r.point for r in b.runs]
    k = np.array([r.point["controller.k"] for r in a.runs])
    kv = np.array([r.point["arms.actuator_kv"] for r in a.runs])
    assert k.min() >= 0 and k.max() <= 40 and k.std() > 5
    assert kv.min() >= 30 and kv.max() <= 1000 and np.median(kv) < 400  # log-uniform: ~173
    assert {r.point["controller.method"] for r in a.runs} == {"rnn", "pinv"}
    assert {r.point["output.fps"] for r in a.runs} == {10, 11, 12}


@pytest.mark.parametrize(
    "value", [0.1, 1.0e-5, 20, "kinematic", "yes", "1.0", [1, 2], {"type": "delay", "steps": 3}]
)
def test_values_read_back_the_same_through_set(value):
    raw: dict = {}
    from iiwa_coop.config import apply_override

    apply_override(raw, f"a.b={format_value(value)}")
    assert raw["a"]["b"] == value and type(raw["a"]["b"]) is type(value)


BAD = [
    ({"grid": {"controller.kk": [1, 2]}},
     "error: grid.controller.kk: got 1; unknown key; did you mean 'k'? valid keys: method, "
     "params, k, alpha, eps, rnn_step, redundancy, centring_gain, infeasible, "
     "least_squares_leak, task, k_r"),
    ({"grid": {"controller.k": []}},
     "error: grid.controller.k: got []; expected a non-empty list of values"),
    ({"seeds": -1}, "error: seeds: got -1; expected a count >= 1 or a list of seeds >= 0"),
    ({"base": "nowhere.yaml"}, "error: base: got 'nowhere.yaml'; expected a scenario file"),
    ({"success": {"tracking_err": {"le": 1}}},
     "error: success.tracking_err: got {'le': 1}; unknown metric; did you mean "
     "'tracking_error_max_m'? see summary.json"),
    ({"grid": {"controller.k": [-1]}},
     "error: controller.k (run 0000: controller.k=-1): got -1; expected a number >= 0"),
    ({"set": {"arms.count.x": 3}}, "error: set.arms.count.x: got 3; arms.count is not a section"),
    ({"grid": {"faults.delay.step": [1]}},
     "error: grid.faults.delay.step: got 1; unknown key; valid keys: steps, from, to"),
    ({"keep": "some"}, "error: keep: got 'some'; expected 'summary', 'timeseries' or 'all'"),
]  # fmt: skip


@pytest.mark.parametrize(("body", "line"), BAD)
def test_a_bad_sweep_file_exits_2_with_one_line_and_leaves_nothing(tmp_path, capsys, body, line):
    path = _sweep_file(tmp_path, body)
    out_dir = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out_dir), "--workers", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(line), err
    assert not out_dir.exists()


@pytest.mark.e2e
def test_a_bad_sweep_file_through_the_command_has_no_traceback(tmp_path):
    path = _sweep_file(tmp_path, {"grid": {"controller.kk": [1]}})
    proc = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "sweep", str(path), "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=HANG_S, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()


def test_summary_metrics_name_every_key_of_a_real_summary():
    """The list that success criteria and metrics are checked against is the real one."""
    keys = set()
    for mode in ("kinematic", "physics"):
        overrides = [f"mode={mode}", "duration=0.02", "output.video=false", "output.plots=false"]
        keys |= run_scenario(CIRCLE10, overrides, write=False).metrics.keys()
    keys.add("message")  # only when a run stopped early
    assert keys == set(SUMMARY_METRICS)


def test_wilson_interval_against_scipy_and_its_definition():
    """scipy's binomtest gives Wilson's score interval too; each bound p solves
    (k/n - p)^2 = z^2 p (1 - p) / n."""
    from scipy.stats import binomtest

    z = 1.959963984540054
    for k, n in ((0, 10), (5, 10), (3, 17), (180, 200), (1, 400), (400, 400)):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert np.allclose(wilson_interval(k, n), (ci.low, ci.high), rtol=1e-9, atol=1e-12)
        for p in wilson_interval(k, n):
            assert math.isclose((k / n - p) ** 2, z * z * p * (1 - p) / n, abs_tol=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_ecdf_steps_through_each_value():
    x, f = ecdf(np.array([3.0, 1.0, 2.0, 2.0]))
    assert x.tolist() == [1.0, 2.0, 2.0, 3.0] and f.tolist() == [0.25, 0.5, 0.75, 1.0]


def test_the_shipped_sweeps_are_valid():
    counts = {
        "seeds200": 400,
        "network": 80,
        "gains": 48,
        "scale": 36,
        "convergence": 1000,
        "convergence_rhodonea6": 600,
    }
    for name, count in counts.items():
        sweep = load_sweep(ROOT / "sweeps" / f"{name}.yaml")
        assert len(sweep.runs) == count, name
        assert json.dumps([r.as_dict() for r in sweep.runs])  # storable in sweep.yaml


def test_numbers_read_as_in_scenario_files_and_set_adds_to_every_run(tmp_path):
    """``1e-5`` (YAML 1.2 style) is a number in the sweep file and in ``--set``, as in
    scenario files; ``--set`` items join the file's ``set``."""
    path = tmp_path / "s.yaml"
    path.write_text(f"name: s\nbase: {CIRCLE10}\ngrid: {{controller.eps: [1e-5]}}\n")
    (run,) = load_sweep(path, ["duration=2e-1"]).runs
    assert run.point == {"controller.eps": 1.0e-5}
    scenario, _ = load_scenario(CIRCLE10, list(run.overrides))
    assert scenario.controller.eps == 1.0e-5 and scenario.duration == 0.2


def test_a_seed_dependent_check_is_left_to_the_runs_only_with_several_seeds(tmp_path):
    """Initial joints 1.45 + 0.2 randn leave +-1.5 rad for most seeds: with seeds, those runs
    are recorded as invalid by their tasks; with the base seed alone it is bad input."""
    bad = {"arms.initial_joints.mean": 1.45, "arms.initial_joints.std": 0.2}
    assert len(load_sweep(_sweep_file(tmp_path, {"set": bad, "seeds": 3}, "a.yaml")).runs) == 3
    with pytest.raises(ConfigError, match=r"^arms.initial_joints \(arm \d+, joint \d+\) \(run"):
        load_sweep(_sweep_file(tmp_path, {"set": bad}, "b.yaml"))


def test_an_address_where_nothing_listens_exits_2_at_once(tmp_path, capsys):
    path = _sweep_file(tmp_path, {"seeds": 1})
    with socket.socket() as probe:  # a port that was free a moment ago
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    args = ["sweep", str(path), "--address", f"127.0.0.1:{port}", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"error: --address: got '127.0.0.1:{port}'; expected a running Ray")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("address", "parsed"),
    [("[::1]:9", ("::1", 9)), ("127.0.0.1:6379", ("127.0.0.1", 6379)), ("head:1", ("head", 1)),
     ("::1:9", None), ("head", None), ("head:0", None), ("head:65536", None), (":9", None),
     ("[::1]", None)],
)  # fmt: skip
def test_an_address_is_host_port_or_bracketed_ipv6(address, parsed):
    from iiwa_coop.sweep.execute import split_address

    if parsed is None:
        with pytest.raises(ConfigError, match=r"^--address: got .*expected auto, HOST:PORT"):
            split_address(address)
    else:
        assert split_address(address) == parsed


def test_an_ipv6_address_where_nothing_listens_exits_2_at_once(tmp_path, capsys):
    path = _sweep_file(tmp_path, {"seeds": 1})
    with socket.socket(socket.AF_INET6) as probe:
        probe.bind(("::1", 0))
        port = probe.getsockname()[1]
    args = ["sweep", str(path), "--address", f"[::1]:{port}", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"error: --address: got '[::1]:{port}'; expected a running Ray")
    assert "refused" in line.lower(), line


def test_the_cost_estimate_counts_avoidance_and_the_reachable_start():
    """sweeps/clearance200.yaml as measured on 2 local workers: 400 runs, medians of 2.6 s
    a run without avoidance and 6.3 s with it (task wall time, the reachable start's search
    included), 29.7 CPU-min in all. The estimate said 9.0 CPU-min before it counted the
    avoidance and the search; it must come within 30 % of the measure."""
    sweep = load_sweep(ROOT / "sweeps" / "clearance200.yaml")
    measured_s = 200 * 2.6 + 200 * 6.3
    assert abs(estimate_cost_s(sweep) / measured_s - 1.0) < 0.3  # 29.3 CPU-min


def test_a_sweep_long_enough_to_win_the_compile_back_takes_the_compiled_loop(tmp_path):
    """seeds200 (400 runs of 10 000 periods) compiles the compiled loop on its workers;
    a sweep of two 0.1 s runs takes it only from numba's cache (``auto``)."""
    from iiwa_coop.sweep.execute import _loop_for

    seeds200 = load_sweep(ROOT / "sweeps" / "seeds200.yaml")
    assert _loop_for(seeds200, len(seeds200.runs)) == "compiled"
    assert _loop_for(seeds200, 2) == "auto"
