"""Metrics against closed-form synthetic rollouts."""

from __future__ import annotations

import numpy as np
import pytest

from iiwa_coop.config import parse_scenario
from iiwa_coop.results.metrics import (
    max_pairwise_angle_rad,
    max_pairwise_spread,
    orientation_error,
    quat_multiply,
    stretch,
    summarize,
    tracking_error,
)
from iiwa_coop.results.rollout import Rollout
from tests.conftest import load_raw


def _scenario(mode="kinematic", n=3):
    raw = load_raw("circle10")
    raw["mode"], raw["arms"]["count"], raw["duration"] = mode, n, 1.0
    raw["topology"] = {"graph": "ring", "leaders": [1]}
    return parse_scenario(raw)[0]


def _series(n=3, steps=101, physics=False):
    t = np.linspace(0.0, 1.0, steps)
    r_d = np.stack([0.1 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    base = np.arange(n)[:, None] * np.array([1.0, 0.0, 0.0])
    ee = base[None] + r_d[:, None, :]
    # arm 2 lags by 0.002 * t in y from the start, and turns by 0.001 * t rad about z
    ee[:, 1, 1] += 0.002 * t
    ee_quat = np.tile([np.cos(0.1), np.sin(0.1), 0.0, 0.0], (steps, n, 1))  # 0.2 rad about x
    half = 0.0005 * t
    turn = np.stack([np.cos(half), 0 * t, 0 * t, np.sin(half)], axis=1)
    ee_quat[:, 1] = quat_multiply(turn, ee_quat[:, 1])
    series = {
        "t": t,
        "ee_pos": ee,
        "ee_quat": ee_quat,
        "r_d": r_d,
        "v_d": np.tile([0.1, 0.0, 0.0], (steps, 1)),
        "q": np.full((steps, n, 7), 0.5),
        "joint_vel_cmd": np.full((steps, n, 7), 0.2),
        "vhat": np.tile([0.1, 0.0, 0.003], (steps, n, 1)),
        "equality_residual": np.full((steps, n), 1e-7),
        "infeasible": np.zeros((steps, n), bool),
    }
    if physics:
        series |= {
            "payload_pos": r_d + 1.0,
            "payload_quat": np.tile([0.0, 0.0, 1.0, 0.0], (steps, 1)),
            "weld_violation": np.full((steps, n), 2e-6),
            "weld_force": np.full((steps, n), 3.0),
            "weld_wrench": np.tile([3.0, 0.0, 0.0, 0.0, 0.15, 0.2], (steps, n, 1)),
            "internal_wrench": np.zeros((steps, n, 6)),
            "qvel": np.full((steps, n, 7), 0.1),
        }
    return series


def test_tracking_error_is_the_displacement_mismatch():
    err = tracking_error(_series())
    np.testing.assert_allclose(err[:, 1], 0.002 * np.linspace(0, 1, 101), atol=1e-15)
    np.testing.assert_allclose(err[:, [0, 2]], 0.0, atol=1e-15)


def test_steady_state_metrics_skip_the_transient_before_settle():
    series = _series()
    before = (series["t"] > 0) & (series["t"] < 0.5)  # settle_time: half the 1 s run
    series["ee_pos"][before, 0, 2] += 0.05  # a 5 cm start-up transient of arm 1
    series["equality_residual"][before] = 1.0
    series["vhat"][before] = 9.0
    m = summarize(Rollout(_scenario(), series, control_steps=101))
    assert m["tracking_error_max_m"] == pytest.approx(0.002)
    assert m["equality_residual_max"] == pytest.approx(1e-7)
    assert m["observer_error_max"] == pytest.approx(0.003)


def test_infeasible_steps_count_unrecorded_periods():
    series = _series()
    series["infeasible"][[3, 7], 1] = True
    rollout = Rollout(_scenario(), series, control_steps=101, unrecorded_infeasible_periods=4)
    assert summarize(rollout)["infeasible_steps"] == 6


def test_summary_kinematic():
    m = summarize(Rollout(_scenario(), _series(), control_steps=101, wall_time_s=0.5))
    assert m["tracking_error_max_m"] == pytest.approx(0.002)
    assert m["tracking_error_final_m"] == pytest.approx(0.002)
    assert m["formation_error_max_m"] == pytest.approx(0.002)
    assert m["observer_error_max"] == pytest.approx(0.003)
    assert m["joint_angle_excess_max_rad"] == pytest.approx(0.5 - 1.5)
    assert m["joint_velocity_excess_max_rad_s"] == pytest.approx(0.2 - 0.7)
    assert m["infeasible_steps"] == 0
    assert m["orientation_error_max_rad"] == pytest.approx(0.001, rel=1e-9)
    assert m["orientation_formation_error_max_rad"] == pytest.approx(0.001, rel=1e-9)
    assert "stretch_max_m" not in m


def test_realtime_factor_leaves_out_the_start_up():
    rollout = Rollout(_scenario(), _series(), control_steps=101, wall_time_s=9.0, startup_s=8.0)
    m = summarize(rollout)
    assert m["realtime_factor"] == pytest.approx(100 * 0.001 / 1.0)
    assert (m["wall_time_s"], m["startup_s"]) == (9.0, 8.0)


def test_summary_physics():
    m = summarize(Rollout(_scenario("physics"), _series(physics=True), control_steps=101))
    # arm 2 drifts 2 mm sideways from neighbours 1 m away: the distance grows by sqrt(1 + d^2) - 1
    assert m["stretch_max_m"] == pytest.approx(np.sqrt(1 + 0.002**2) - 1, rel=1e-9)
    assert m["payload_tracking_error_max_m"] == pytest.approx(0.0, abs=1e-15)
    assert m["payload_orientation_error_max_rad"] == 0.0
    assert (m["weld_violation_max_m"], m["weld_force_max_n"]) == (2e-6, 3.0)
    assert m["weld_force_static_n"] == [3.0, 3.0, 3.0]
    assert (m["weld_torque_max_nm"], m["weld_torque_static_nm"]) == (0.25, [0.25] * 3)
    assert (m["internal_force_max_n"], m["internal_torque_max_nm"]) == (0.0, 0.0)
    assert m["payload_weight_n"] == pytest.approx(2.0 * 9.81, rel=1e-15)  # circle10's 2 kg


def test_weld_force_static_is_the_settled_median_per_arm():
    series = _series(physics=True)
    settled = series["t"] >= 0.5  # half the 1 s run: 51 periods
    series["weld_force"][~settled] = 50.0  # a start-up transient, not static
    series["weld_force"][settled] = np.linspace(0.0, 1.0, 51)[:, None] + np.arange(3)
    m = summarize(Rollout(_scenario("physics"), series, control_steps=101))
    assert m["weld_force_static_n"] == pytest.approx([0.5, 1.5, 2.5], abs=1e-15)
    assert m["weld_force_max_n"] == 50.0


def test_internal_wrench_maxima_are_the_settled_largest_norms():
    series = _series(physics=True)
    settled = series["t"] >= 0.5
    series["internal_wrench"][~settled] = 100.0  # a start-up transient is left out
    series["internal_wrench"][settled, 1] = [3.0, 4.0, 0.0, 0.0, 1.0, 0.0]
    series["internal_wrench"][-1, 2] = [0.0, 0.0, 1.0, 0.0, 0.0, -2.0]
    m = summarize(Rollout(_scenario("physics"), series, control_steps=101))
    assert (m["internal_force_max_n"], m["internal_torque_max_nm"]) == (5.0, 2.0)


def test_pairwise_spread_and_stretch_match_brute_force():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(1100, 6, 3))
    brute = np.array(
        [max(np.linalg.norm(p[i] - p[j]) for i in range(6) for j in range(6)) for p in pts]
    )
    np.testing.assert_allclose(max_pairwise_spread(pts), brute)
    d0 = np.linalg.norm(pts[0][:, None] - pts[0][None], axis=-1)
    brute_stretch = [np.abs(np.linalg.norm(p[:, None] - p[None], axis=-1) - d0).max() for p in pts]
    np.testing.assert_allclose(stretch({"ee_pos": pts}), brute_stretch)


def _oscillating_scenario(amplitude_rad: float):
    raw = load_raw("circle10")
    raw["mode"], raw["arms"]["count"], raw["duration"] = "physics", 3, 1.0
    raw["topology"] = {"graph": "ring", "leaders": [1]}
    raw["trajectory"]["orientation"] = {
        "type": "oscillate", "axis": [1.0, 1.0, 0.0], "amplitude": amplitude_rad, "period": 1.0,
    }  # fmt: skip
    return parse_scenario(raw)[0]


def test_orientation_errors_against_an_oscillating_command():
    """Frames that turn exactly as R_d(t) R(0) have no error; frames that do not turn have
    the command's angle, |0.3 sin(2 pi t)| (rad), over t >= 0.5 s: 0.3 at t = 0.75 s."""
    from scipy.spatial.transform import Rotation

    s = _oscillating_scenario(0.3)
    t = np.linspace(0.0, 1.0, 101)
    rot_d = s.trajectory.build().rotation(t)
    start = Rotation.random(3, random_state=4)
    # (T, 3): R_d(t) R_i(0), as a flat stack of rotations (scipy before 1.17 takes no
    # leading dimensions)
    turned = Rotation.from_matrix(np.repeat(rot_d, 3, axis=0)) * Rotation.concatenate(
        [start] * len(t)
    )
    as_wxyz = np.roll(turned.as_quat().reshape(len(t), 3, 4), 1, axis=-1)
    np.testing.assert_allclose(orientation_error(as_wxyz, rot_d), 0.0, atol=1e-12)
    still = np.broadcast_to(as_wxyz[:1], as_wxyz.shape)
    expected = np.abs(0.3 * np.sin(2 * np.pi * t))[:, None]
    np.testing.assert_allclose(orientation_error(still, rot_d), expected.repeat(3, 1), atol=1e-12)
    series = _series(physics=True)
    series |= {"ee_quat": still.copy(), "payload_quat": still[:, 0].copy()}
    m = summarize(Rollout(s, series, control_steps=101))
    assert m["orientation_error_max_rad"] == pytest.approx(0.3, rel=1e-9)
    assert m["payload_orientation_error_max_rad"] == pytest.approx(0.3, rel=1e-9)
    assert m["orientation_formation_error_max_rad"] == pytest.approx(0.0, abs=1e-12)


def test_pairwise_angle_matches_scipy():
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(600 * 5, random_state=8)
    quat = np.roll(rot.as_quat(), 1, axis=1).reshape(600, 5, 4)
    quat[::3] *= -1.0  # q and -q are one rotation
    mats = rot.as_matrix().reshape(600, 5, 3, 3)
    arms = [Rotation.from_matrix(mats[:, i]) for i in range(5)]  # each over the 600 samples
    brute = np.max(
        [(arms[i].inv() * arms[j]).magnitude() for i in range(5) for j in range(5)], axis=0
    )  # every pair, through scipy's own composition
    np.testing.assert_allclose(max_pairwise_angle_rad(quat), brute, atol=1e-12)
