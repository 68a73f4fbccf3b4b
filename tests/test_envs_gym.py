"""The Gymnasium environment: the API checker, seeding, the paper's controller through the
joint-velocity door equal to ``iiwa-coop run``, the task door equal to the exact QP (12)."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.controller import Sensing
from iiwa_coop.control.qp import solve_exact
from iiwa_coop.envs import ENV_ID, CoopTransportEnv
from iiwa_coop.errors import ConfigError, UsageError
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.assemble import build_controller
from tests.conftest import HANG_S
from tests.test_envs_reference import CASE_IDS, CASES, assert_same_run, run_rollout

CIRCLE10 = "scenarios/circle10.yaml"
SMALL = {
    "duration": 0.05,
    "arms__count": 3,
    "topology__edges": [[1, 2], [2, 3]],
    "topology__leaders": [1],
}


@pytest.mark.e2e
@pytest.mark.parametrize("action_space", ["joint_velocity", "task"])
def test_check_env_passes(action_space):
    env = CoopTransportEnv(CIRCLE10, action_space=action_space, render_mode="rgb_array", **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings too (bounds, dtypes, seeding)
        warnings.filterwarnings("ignore", message=".*environment not having a spec.*")
        check_env(env)


@pytest.mark.e2e
def test_registered_and_made_by_id():
    env = gym.make(ENV_ID, scenario=CIRCLE10, **SMALL)
    obs, _ = env.reset(seed=3)
    assert obs["q"].shape == (3, 7)
    assert env.unwrapped.scenario.seed == 3
    script = (
        "import gymnasium, sys; "
        f"env = gymnasium.make('iiwa_coop.envs:{ENV_ID}', scenario={CIRCLE10!r}, duration=0.01); "
        "print(type(env.unwrapped).__name__)"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=HANG_S
    )
    assert out.stdout.strip() == "CoopTransportEnv", out.stderr[-1000:]


def _trajectory(env: CoopTransportEnv, seed: int | None, actions: np.ndarray) -> list:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for action in actions:
        obs, reward, *_ = env.step(action)
        out += [obs, reward]
    return out


def _same(a: list, b: list) -> bool:
    """Two trajectories equal to the bit (observations' arrays and rewards)."""

    def flat(items: list) -> list:
        return [v for x in items for v in (x.values() if isinstance(x, dict) else [x])]

    return all(np.array_equal(u, v) for u, v in zip(flat(a), flat(b), strict=True))


def test_reset_with_a_seed_repeats_bit_for_bit():
    env = CoopTransportEnv(CIRCLE10, **SMALL)
    actions = np.random.default_rng(0).uniform(-0.7, 0.7, (20, 3, 7))
    first = _trajectory(env, 5, actions)
    _trajectory(env, 6, actions)  # another seed in between
    again = _trajectory(env, 5, actions)
    assert _same(first, again)
    fresh = _trajectory(CoopTransportEnv(CIRCLE10, **SMALL), 5, actions)
    assert _same(first, fresh)
    other = _trajectory(env, 6, actions)
    assert not np.array_equal(first[0]["q"], other[0]["q"])  # the seed draws the start


def test_the_scenario_seed_by_default_then_drawn_ones():
    env = CoopTransportEnv(CIRCLE10, seed=4, **SMALL)
    env.reset()
    assert env.scenario.seed == 4  # the scenario's own seed, as `iiwa-coop run`
    env.reset(seed=9)
    env.reset()
    drawn = env.scenario.seed
    env2 = CoopTransportEnv(CIRCLE10, **SMALL)
    env2.reset(seed=9)
    env2.reset()
    assert env2.scenario.seed == drawn != 9


def _drive_with_the_paper_controller(env: CoopTransportEnv) -> Rollout:
    """The compiled CooperativeController (all arms), fed each step the observation's
    joints, flanges and Jacobians, its command the action."""
    obs, info = env.reset()
    episode = env.episode
    assert episode is not None
    loop = episode.loop
    controller = build_controller(episode.s, loop.schedule, loop.trajectory, loop.faults)
    controller.reset(Sensing(obs["q"], obs["ee_pos"], obs["jac"]))
    done = False
    while not done:
        sensing = Sensing(obs["q"], obs["ee_pos"], obs["jac"])
        action = controller.command(info["t_s"], sensing, episode.s.control_dt)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    assert truncated and not terminated
    return episode.rollout()


@pytest.mark.parametrize(("mode", "extra"), CASES, ids=CASE_IDS)
def test_the_paper_controller_through_the_door_equals_the_run(mode, extra):
    overrides = {"duration": 0.3, "mode": mode} | extra
    env = _drive_with_the_paper_controller(CoopTransportEnv(CIRCLE10, **overrides))
    assert_same_run(env, run_rollout(overrides), mode)


def test_the_task_door_solves_the_qp_of_eq_12():
    """A task velocity held for a few periods: the joint velocities the env applies are the
    exact optimum of (12) (daqp) at the state the period started from, up to the network
    (16)'s lag behind a QP that moves with the joints (measured 5e-7 rad/s and 1.5e-7 m/s
    after 10 periods; the same QP held still, it converges)."""
    env = CoopTransportEnv(CIRCLE10, action_space="task", mode="kinematic", **SMALL)
    obs, _ = env.reset()
    u = np.tile([0.02, -0.01, 0.005], (3, 1))
    s = env.scenario
    for _ in range(10):
        q, jac = obs["q"], obs["jac"]
        obs, *_ = env.step(u)
    lo, hi = velocity_bounds(q, *s.arms.joint_limits, *s.arms.velocity_limits, s.controller.alpha)
    applied = obs["qvel"]  # kinematic: the last targets
    for i in range(3):
        x, _ = solve_exact(jac[i], u[i], lo[i], hi[i])
        assert x is not None
        np.testing.assert_allclose(applied[i], x, rtol=0, atol=2e-6)
        np.testing.assert_allclose(jac[i] @ applied[i], u[i], rtol=0, atol=5e-7)


def test_a_nan_action_terminates_with_the_reason():
    env = CoopTransportEnv(CIRCLE10, **SMALL)
    env.reset()
    action = np.zeros((3, 7))
    action[1, 4] = np.nan
    _, _, terminated, truncated, info = env.step(action)
    assert terminated and not truncated
    assert "NaN in the command of arm 2 joint 5" in info["message"]
    with pytest.raises(Exception, match="reset"):
        env.step(np.zeros((3, 7)))


def test_truncated_at_the_duration():
    env = CoopTransportEnv(CIRCLE10, **SMALL)
    env.reset()
    flags = [env.step(np.zeros((3, 7)))[3] for _ in range(50)]
    assert flags == [False] * 49 + [True]  # 0.05 s at 1 ms


def test_default_reward_is_minus_the_documented_terms():
    env = CoopTransportEnv(CIRCLE10, **SMALL)
    env.reset()
    _, reward, _, _, info = env.step(np.full((3, 7), 0.3))
    terms = info["terms"]
    tracking, excess = terms["tracking_error_m"].mean(), terms["joint_excess_rad"].sum()
    expected = tracking + terms["stretch_m"] + excess
    assert reward == -expected and expected > 0
    env2 = CoopTransportEnv(CIRCLE10, reward=lambda t: -10.0 * t.stretch_m, **SMALL)
    env2.reset()
    _, reward2, *_ = env2.step(np.full((3, 7), 0.3))
    assert reward2 == -10.0 * terms["stretch_m"]


@pytest.mark.e2e
def test_renders_the_state_now():
    env = CoopTransportEnv(CIRCLE10, render_mode="rgb_array", **SMALL)
    env.reset()
    first = env.render()
    for _ in range(30):
        env.step(np.full((3, 7), 0.7))
    later = env.render()
    env.close()
    assert first.shape == (480, 640, 3) and first.dtype == np.uint8
    assert first.std() > 10  # a scene, not a blank frame
    assert np.abs(first.astype(int) - later.astype(int)).sum() > 0  # the arms moved


def test_a_diverging_state_terminates_with_where():
    """10^30 kg on the welds: the joints pass 50 rad/s in the first period (as the run)."""
    env = CoopTransportEnv(CIRCLE10, payload__mass=1e30, **SMALL)
    env.reset()
    _, _, terminated, truncated, info = env.step(np.zeros((3, 7)))
    assert terminated and not truncated
    assert "state exploded: arm" in info["message"], info["message"]
    assert env.episode.rollout().status == "diverged"


def test_a_bad_override_names_its_key():
    with pytest.raises(ConfigError, match=r"controller\.k"):
        CoopTransportEnv(CIRCLE10, controller__k=-1.0)
    with pytest.raises(ConfigError, match="action_space"):
        CoopTransportEnv(CIRCLE10, action_space="torque")


def test_a_wrong_action_is_one_usage_error_and_the_episode_goes_on():
    """A policy's output with its batch axis, or a scalar: one UsageError naming the shape
    expected, before anything is written, so the next right step still runs."""
    env = CoopTransportEnv(CIRCLE10, mode="kinematic", **SMALL)
    with pytest.raises(UsageError, match=r"step: got 'before reset\(\)'"):
        env.step(np.zeros((3, 7)))
    env.reset()
    for bad in (np.zeros((1, 3, 7)), 0.0, "fast"):
        with pytest.raises(UsageError, match=r"^action: got .*; expected .*shape \(3, 7\)"):
            env.step(bad)
    _, _, terminated, _, info = env.step(np.zeros((3, 7)))
    assert not terminated and info["step"] == 1
    assert env.episode.rollout().status == "running"  # 1 of 50 periods


def test_a_numpy_override_and_a_pose_scenario():
    env = CoopTransportEnv(CIRCLE10, **{**SMALL, "arms__count": np.int64(3)})
    assert env.scenario.arms.count == 3
    env = CoopTransportEnv(CIRCLE10, duration=np.float64(0.05), controller__k=np.int32(5))
    assert env.scenario.controller.k == 5.0 and env.scenario.duration == 0.05
    with pytest.raises(ConfigError, match=r"^controller\.task: got 'pose'; position"):
        CoopTransportEnv("scenarios/tray6.yaml")


def test_the_task_door_takes_the_scenarios_redundancy_and_a_nan_ends_it():
    """``controller.redundancy: centring`` moves the joints differently from the paper's
    minimum norm, the same task met (12a) up to the network's lag (measured 1.5e-7 m/s
    min_norm, 1.9e-5 centring after 20 periods); a non-finite task velocity terminates."""
    runs = {}
    for redundancy in ("min_norm", "centring"):
        env = CoopTransportEnv(
            CIRCLE10, action_space="task", mode="kinematic", controller__redundancy=redundancy,
            controller__centring_gain=2.0, **SMALL,
        )  # fmt: skip
        obs, _ = env.reset()
        u = np.tile([0.02, -0.01, 0.005], (3, 1))
        for _ in range(20):
            jac = obs["jac"]
            obs, *_ = env.step(u)
        np.testing.assert_allclose(np.einsum("nij,nj->ni", jac, obs["qvel"]), u, atol=5e-5)
        runs[redundancy] = obs["q"]
    assert np.abs(runs["centring"] - runs["min_norm"]).max() > 1e-6
    u[2, 1] = np.inf
    _, _, terminated, _, info = env.step(u)
    assert terminated and info["message"] == "a non-finite task velocity for arm 3"


def test_in_kinematic_mode_an_exploding_target_terminates_and_fps_is_a_step():
    env = CoopTransportEnv(CIRCLE10, mode="kinematic", **SMALL)
    assert env.metadata["render_fps"] == 1000  # one frame a step plays in real time
    assert env.observation_space["q"].high.max() == np.inf  # no hard stops
    env.reset()
    action = np.zeros((3, 7))
    action[0, 3] = 100.0
    _, _, terminated, _, info = env.step(action)
    assert terminated and info["message"].startswith(
        "t = 0.0000 s: state exploded: arm 1 joint 4 commanded 100.0 rad/s"
    ), info["message"]


def test_an_unknown_camera_is_refused_at_reset_when_rendering():
    env = CoopTransportEnv(CIRCLE10, render_mode="rgb_array", output__camera="nope", **SMALL)
    with pytest.raises(ConfigError, match=r"^output\.camera: got 'nope'; expected one of auto"):
        env.reset()
    CoopTransportEnv(CIRCLE10, output__camera="nope", **SMALL).reset()  # not rendering: fine
