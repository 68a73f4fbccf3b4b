"""``compare``: one scenario, several methods, one table and two figures."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from iiwa_coop.cli import main
from iiwa_coop.config import parse_scenario
from iiwa_coop.errors import ConfigError
from iiwa_coop.results.report import LIST_NOTE
from iiwa_coop.run.compare import (
    TERMINAL_WIDTH,
    axis_scales_m,
    compare_methods,
    internal_wrench_figure,
    markdown_table,
    normalised_axis_error,
    parse_methods,
    parse_tasks,
    terminal_table,
    with_method,
)
from tests.conftest import SCENARIOS, load_raw

METHODS = ["rnn", "no_feedback", "hold"]


def _short(duration_s: float = 1.0, mode: str = "kinematic"):
    raw = load_raw("circle10")
    raw["duration"], raw["mode"] = duration_s, mode
    return parse_scenario(raw)[0]


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    return compare_methods(_short(), METHODS, tmp_path_factory.mktemp("cmp") / "out")


@pytest.mark.e2e
def test_compare_writes_table_and_figures(result):
    for key in ("csv", "table", "summary", "fig3", "tracking"):
        path = result.files[key]
        assert path.is_file() and path.stat().st_size > 0, key
    assert (result.folder / "scenario.yaml").is_file()
    for key in ("fig3", "tracking"):
        assert result.files[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert result.files["table"].read_text().strip() == result.table
    assert not result.stopped


@pytest.mark.e2e
def test_table_has_every_metric_per_method(result):
    lines = result.table.splitlines()
    assert lines[0] == "| metric | rnn | no_feedback | hold |"
    keys = {line.split("|")[1].strip() for line in lines[2:]}
    for summary in result.metrics.values():
        assert set(summary) <= keys
    assert "wall_time_s" in keys and "tracking_error_max_m" in keys
    rows = list(csv.DictReader(result.files["csv"].open()))
    assert [r["method"] for r in rows] == METHODS
    for row, method in zip(rows, METHODS, strict=True):
        assert float(row["tracking_error_max_m"]) == result.metrics[method]["tracking_error_max_m"]


def test_the_printed_table_fits_160_columns_with_lists_as_min_median_max():
    """Eight compared runs, a 10 x 3 list and per-arm lists: every line within 160
    characters, every run and metric still there, lists as min / median / max."""
    lever = np.arange(30.0).reshape(10, 3) / 7.0
    summary = {
        "status": "completed",
        "joint_velocity_measured_excess_max_rad_s": -0.123456789,
        "weld_force_static_n": [9.81 + k / 3.0 for k in range(10)],
        "grasp_lever_m": lever.tolist(),
        "message": "x" * 300,
    }
    names = [f"{m}/{t}" for t in ("position", "pose") for m in ("rnn", "no_feedback", "pinv", "qp")]
    printed = terminal_table({name: summary for name in names})
    lines = printed.splitlines()
    assert max(len(line) for line in lines) <= TERMINAL_WIDTH
    for name in names:
        assert any(f" {name} |" in line for line in lines)
    lever_rows = [line for line in lines if line.startswith("| grasp_lever_m ")]
    assert len(lever_rows) > 1  # the runs came in several blocks
    median = np.median(lever)
    assert f" 0 / {median:.3g} / {lever.max():.3g} (n=30) |" in lever_rows[0]
    assert lines[-1] == LIST_NOTE


@pytest.mark.e2e
def test_methods_share_seed_and_start(result):
    q0 = [r.series["q"][0] for r in result.rollouts.values()]
    for q in q0[1:]:
        np.testing.assert_array_equal(q, q0[0])
    ranked = [result.metrics[m]["tracking_error_max_m"] for m in METHODS]
    assert ranked[0] < ranked[1] < ranked[2]  # feedback < no feedback < standing still


def test_normalised_axis_error_closed_form():
    t = np.linspace(0.0, 1.0, 11)
    r_d = np.stack([0.2 * t, 0.05 * t, np.zeros_like(t)], axis=1)  # z flat
    ee = np.zeros((11, 2, 3)) + r_d[:, None, :]
    ee[:, 1] += np.array([0.01, -0.002, 0.004]) * t[:, None]  # arm 2 drifts
    err = normalised_axis_error({"ee_pos": ee, "r_d": r_d})
    np.testing.assert_allclose(axis_scales_m(r_d), [0.2, 0.05, 1.0])  # z: absolute, in m
    np.testing.assert_allclose(err, np.array([0.01 / 0.2, 0.002 / 0.05, 0.004]) * t[:, None])


def test_markdown_table_blank_for_missing():
    table = markdown_table({"a": {"x": 1.5, "y": None}, "b": {"x": 2e-7, "z": "ok"}})
    assert table.splitlines()[2:] == ["| x | 1.5 | 2.000e-07 |", "| y |  |  |", "| z |  | ok |"]


def test_unknown_method_is_a_config_error():
    with pytest.raises(ConfigError, match=r"--methods: got 'rrn'; expected one of hold, rnn"):
        parse_methods("rnn,rrn")
    with pytest.raises(ConfigError, match="--methods"):
        parse_methods(" , ")
    assert parse_methods("qp, rnn,qp") == ["qp", "rnn"]


def test_with_method_changes_only_the_method():
    s = _short()
    t = with_method(s, "pinv")
    assert t.controller.method == "pinv"
    assert t.model_dump() | {"controller": None} == s.model_dump() | {"controller": None}
    assert t.controller.k == s.controller.k


@pytest.mark.e2e
def test_compare_command(tmp_path, write_scenario, capsys):
    raw = load_raw("circle10")
    raw["duration"], raw["mode"] = 0.2, "kinematic"
    path = write_scenario(raw)
    args = ["compare", str(path), "--methods", "rnn,qp", "--set", "controller.k=5", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert (
        re.search(r"^\| metric +\| +rnn \| +qp \|$", out, re.MULTILINE) and "compare folder:" in out
    )
    (folder,) = (tmp_path / "c").iterdir()
    assert folder.name.startswith("circle10-")
    assert "k: 5.0" in (folder / "scenario.yaml").read_text()
    bad = ["compare", str(path), "--methods", "rnn,bogus", "--out", str(tmp_path / "bad")]
    assert main(bad) == 2
    assert "--methods: got 'bogus'" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


@pytest.mark.e2e
def test_compare_draws_the_internal_wrench_in_physics_mode(tmp_path):
    raw = load_raw("circle10")
    raw |= {"duration": 0.3, "payload": {"mass": 2.0, "grasp": "rigid"}}
    result = compare_methods(parse_scenario(raw)[0], ["rnn", "hold"], tmp_path / "out")
    path = result.files["internal"]
    assert path == tmp_path / "out" / "internal_wrench.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig = internal_wrench_figure(result.rollouts)
    force_ax, torque_ax = fig.axes[:2]
    for line, rollout in zip(force_ax.lines, result.rollouts.values(), strict=True):
        internal = rollout.series["internal_wrench"]
        np.testing.assert_array_equal(
            line.get_ydata(), np.linalg.norm(internal[..., :3], axis=-1).max(1)
        )
    assert torque_ax.get_ylabel() == "internal torque, worst arm (N m)"
    assert (
        result.metrics["rnn"]["internal_force_max_n"]
        > result.metrics["hold"]["internal_force_max_n"]
    )


@pytest.mark.e2e
def test_compare_position_against_pose_control_on_rigid_grasps(tmp_path, capsys):
    """circle10_pose with --tasks position,pose: the same method under both tasks; pose
    control squeezes the payload far less (measured over 0.3-0.6 s: about 4 N against 70 N;
    over the shipped 10 s, 0.86 N against 234 N)."""
    raw = load_raw("circle10_pose")
    raw["duration"] = 0.6
    s = parse_scenario(raw)[0]
    result = compare_methods(s, ["rnn"], tmp_path / "out", tasks=["position", "pose"])
    assert list(result.metrics) == ["rnn/position", "rnn/pose"]
    pose, position = result.metrics["rnn/pose"], result.metrics["rnn/position"]
    assert 10.0 * pose["internal_force_max_n"] < position["internal_force_max_n"]
    assert result.files["internal"].is_file()
    rows = list(csv.DictReader(result.files["csv"].open()))
    assert [(r["name"], r["method"], r["task"]) for r in rows] == [
        ("rnn/position", "rnn", "position"),
        ("rnn/pose", "rnn", "pose"),
    ]
    assert json.loads(rows[1]["grasp_lever_m"]) == result.metrics["rnn/pose"]["grasp_lever_m"]
    printed = terminal_table(result.metrics)
    assert max(len(line) for line in printed.splitlines()) <= TERMINAL_WIDTH
    assert parse_tasks(" pose, position ,pose") == ["pose", "position"]
    with pytest.raises(ConfigError, match="--tasks: got 'orientation'"):
        parse_tasks("position,orientation")
    bad = ["compare", str(SCENARIOS / "circle10_pose.yaml"), "--tasks", "full", "--out"]
    assert main([*bad, str(tmp_path / "bad")]) == 2
    assert "--tasks: got 'full'" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
