"""Scenario schema: defaults, overrides, and one clear error per bad key."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from iiwa_coop.config import (
    apply_override,
    initial_joints_rad,
    load_scenario,
    parse_scenario,
    scenario_to_yaml,
)
from iiwa_coop.errors import ConfigError
from iiwa_coop.world.arm import HARDWARE_JOINT_LIMITS_RAD
from tests.conftest import SCENARIOS, load_raw


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_scenarios_parse(path):
    scenario, warnings = load_scenario(path)
    assert scenario.name == path.stem
    assert warnings == []


def test_circle10_holds_the_papers_parameters():
    s, _ = load_scenario(SCENARIOS / "circle10.yaml")
    assert (s.arms.count, s.controller.eps, s.controller.alpha) == (10, 5e-5, 7)
    assert (s.observer.k1, s.observer.k2, s.observer.k3) == (5, 20, 20)
    assert s.arms.joint_limits == [-1.5, 1.5] and s.arms.velocity_limits == [-0.7, 0.7]
    assert s.topology.leaders == [3, 5, 8, 10]
    assert s.settle_time_s == 5.0


def test_initial_joints_follow_the_papers_distribution():
    raw = load_raw("circle10")
    raw["arms"]["count"] = 200
    raw["arms"]["joint_limits"] = [-2.0, 2.0]
    raw["topology"] = {"graph": "ring", "leaders": [1]}
    s, _ = parse_scenario(raw)
    q0 = initial_joints_rad(s)
    assert q0.shape == (200, 7)
    assert abs(q0.mean() - 1.0) < 0.01 and abs(q0.std() - 0.1) < 0.005
    assert np.array_equal(q0, initial_joints_rad(s))  # seeded


def test_override_parses_yaml_values():
    raw = load_raw("circle10")
    apply_override(raw, "controller.k=20")
    apply_override(raw, "arms.count=12")
    apply_override(
        raw,
        "topology.edges=[[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 7], [7, 8], "
        "[8, 9], [9, 10], [10, 11], [11, 12]]",
    )
    apply_override(raw, "output.video=false")
    s, _ = parse_scenario(raw)
    assert s.controller.k == 20 and s.arms.count == 12 and s.output.video is False


def test_resolved_yaml_round_trips():
    s, _ = load_scenario(SCENARIOS / "rhodonea6.yaml")
    again, _ = parse_scenario(yaml.safe_load(scenario_to_yaml(s)))
    assert again == s.model_copy(update={"settle_time": s.settle_time_s})


def _error(raw) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_scenario(raw)
    return info.value


@pytest.mark.parametrize(
    ("override", "key", "fragment"),
    [
        ("controller.kk=3", "controller.kk", "did you mean 'k'"),
        ("duration=0", "duration", "> 0"),
        ("duration=-1", "duration", "> 0"),
        ("duration=.nan", "duration", "finite"),
        ("duration=.inf", "duration", "finite"),
        ("timestep=0", "timestep", "> 0"),
        ("controller.eps=-1e-5", "controller.eps", "> 0"),
        ("observer.k1=0", "observer.k1", "> 0"),
        ("observer.k2=.nan", "observer.k2", "finite"),
        ("observer.k3=-2", "observer.k3", "> 0"),
        ("control_dt=0.0015", "control_dt", "whole multiple"),
        ("arms.count=1", "arms.count", ">= 2"),
        ("arms.count=100000", "arms.count", "<= 200"),
        ("arms.count=2.5", "arms.count", "integer"),
        ("payload.mass=0", "payload.mass", ">= 1e-06"),
        ("payload.grasp=glue", "payload.grasp", "'rigid'"),
        ("payload.shape=box", "payload.size", "[x, y, z]"),
        ("arms.placement_jitter=-0.1", "arms.placement_jitter", ">= 0"),
        ("arms.actuator_kv=0", "arms.actuator_kv", "> 0"),
        ("seed=-1", "seed", ">= 0"),
        ("duration=ten", "duration", "number"),
        ("controller.method=magic", "controller.method", "'rnn'"),
        ("trajectory.type=spiral", "trajectory.type", "circle"),
        ("arms.joint_limits=[1, -1]", "arms.joint_limits", "min < max"),
        ("arms.velocity_limits=[0.7, 0.7]", "arms.velocity_limits", "min < max"),
        ("topology.leaders=[3, 5, 11]", "topology.leaders[2]", ""),
        ("topology.edges=[[1, 1], [1, 2]]", "topology.edges[0]", ""),
        ("arms.joint_limits=[-0.5, 0.5]", "arms.initial_joints", "joint_limits"),
    ],
)
def test_bad_values_name_key_value_and_valid(override, key, fragment):
    raw = load_raw("circle10")
    apply_override(raw, override)
    err = _error(raw)
    assert err.key.startswith(key), err
    assert fragment in str(err)
    assert "\n" not in str(err)


def test_component_without_leader_names_its_arms():
    raw = load_raw("circle10")
    apply_override(raw, "arms.count=4")
    apply_override(raw, "topology={edges: [[1, 2], [3, 4]], leaders: [1]}")
    err = _error(raw)
    assert err.key == "topology.leaders" and "arms [3, 4] form a connected component" in str(err)


def test_arms_beyond_the_edge_list_are_named_together():
    raw = load_raw("circle10")
    apply_override(raw, "arms.count=13")
    err = _error(raw)
    assert err.key == "topology.edges"
    assert "arms [11, 12, 13] are in no edge" in str(err) and "over arms 1 to 10" in str(err)


def test_missing_required_key():
    raw = load_raw("circle10")
    del raw["arms"]["count"]
    err = _error(raw)
    assert err.key == "arms.count" and "required" in str(err)


def test_initial_joints_beyond_hardware_range():
    raw = load_raw("circle10")
    raw["arms"]["joint_limits"] = [-3.0, 3.0]
    raw["arms"]["initial_joints"] = {"values": [[0, 2.5, 0, 0, 0, 0, 0]]}
    err = _error(raw)
    assert "hardware" in str(err) and "joint 2" in err.key
    assert math.isclose(HARDWARE_JOINT_LIMITS_RAD[1], np.deg2rad(120))


def test_switch_times_must_increase_inside_the_run():
    raw = load_raw("rhodonea6")
    raw["topology"]["switches"][0]["at"] = 12.0
    assert _error(raw).key == "topology.switches[0].at"


def test_yaml_syntax_error_names_the_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\narms: {count: 3\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert "line" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_scenario(tmp_path / "nope.yaml")
    assert "nope.yaml" in str(info.value)


def test_the_pre_run_bounds_are_the_controllers_bit_for_bit():
    """config's numpy (12c) (no compiled code) against the controller's compiled period
    (qp.py's period_qps_into, from the controller's QP_PARAMS record)."""
    from iiwa_coop.control.bounds import velocity_bounds
    from iiwa_coop.control.qp import period_qps_into, qp_params

    q = np.random.default_rng(0).uniform(-2.0, 2.0, (20, 7))  # inside and outside the range
    for limits, alpha in (((-1.5, 1.5, -0.7, 0.7), 7.0), ((-1.2, 1.3, -0.5, 0.9), 3.3)):
        lo, hi = np.full_like(q, np.nan), np.full_like(q, np.nan)
        u = np.empty((20, 3))
        period_qps_into(
            np.zeros((20, 3)), np.zeros((20, 3)), q, qp_params(limits, alpha, 10.0)[0], u, lo, hi
        )
        got = velocity_bounds(q, *limits, alpha)
        np.testing.assert_array_equal(got[0], lo)
        np.testing.assert_array_equal(got[1], hi)
        # both sides of each max and min are taken: the speed limit and the angle term
        assert (lo == limits[2]).any() and (lo > limits[2]).any()
        assert (hi == limits[3]).any() and (hi < limits[3]).any()


def test_the_resolved_scenario_fills_in_the_settle_time():
    s, _ = load_scenario(SCENARIOS / "circle10.yaml", ["duration=4"])
    resolved = yaml.safe_load(scenario_to_yaml(s))
    assert resolved["settle_time"] == 2.0
    again, _ = parse_scenario(resolved)
    assert again.settle_time_s == s.settle_time_s


def test_the_short_forms_the_readme_writes():
    """One list of 7 angles for every arm; ``orientation: hold`` as a word; a link down or
    a stuck joint without ``from``/``to`` (from 0 to the end, as for every fault)."""
    flat = [0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    s, _ = load_scenario(SCENARIOS / "circle10.yaml", [f"arms.initial_joints={{values: {flat}}}"])
    np.testing.assert_array_equal(s.arms.initial_joints.draw(10, 0), np.tile(flat, (10, 1)))
    s, _ = load_scenario(SCENARIOS / "circle10_pose.yaml", ["trajectory.orientation=hold"])
    assert [p.type for p in s.trajectory.orientation] == ["hold"]
    with pytest.raises(ConfigError, match=r"got 'spin'; expected hold, a section \{type: hold"):
        load_scenario(SCENARIOS / "circle10_pose.yaml", ["trajectory.orientation=spin"])
    faults = (
        "[{type: link_down, edge: [1, 2]}, {type: actuator_fault, arm: 4, joint: 1, from: 0.5}]"
    )
    s, _ = load_scenario(SCENARIOS / "circle10.yaml", [f"faults={faults}"])
    assert [f.window_s(s.duration) for f in s.faults] == [(0.0, 10.0), (0.5, 10.0)]


def test_a_merge_key_gives_defaults_the_mapping_overrides(tmp_path):
    """YAML's merge (``<<``): the merged keys, unless the mapping sets them itself."""
    raw = yaml.safe_dump(load_raw("circle10")).replace(
        "controller:\n", "controller:\n  <<: {k: 3, centring_gain: 0.5}\n", 1
    )
    path = tmp_path / "merge.yaml"
    path.write_text(raw)
    s, _ = load_scenario(path)  # circle10 sets k: 10 itself; the merge gives k: 3
    assert (s.controller.k, s.controller.centring_gain) == (10, 0.5)
    path.write_text(
        raw.replace("  <<: {k: 3, centring_gain: 0.5}\n", "  <<: {k: 3}\n  k: 4\n  k: 5\n")
    )
    with pytest.raises(ConfigError, match="duplicate key: 'k'"):
        load_scenario(path)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("duration: 1:30", "sexagesimal"),
        ("seed: 010", "leading zero"),
        ("duration: 1:30.5", "sexagesimal"),
        ("seed: " + "9" * 4001, "at most 4000 digits"),
    ],
)
def test_yaml_1_1_numbers_are_refused_naming_the_line(tmp_path, text, fragment):
    key = text.split(":")[0]
    lines = [
        f"{k}: {v}" for k, v in load_raw("circle10").items() if k in ("name", "seed", "duration")
    ]
    lines = [text if line.startswith(f"{key}:") else line for line in lines]
    path = tmp_path / "s.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert err.value.key == f"{path} line {lines.index(text) + 1}" and fragment in str(err.value)
    assert load_scenario(SCENARIOS / "circle10.yaml", ["seed=0x10"])[0].seed == 16  # hex stays
