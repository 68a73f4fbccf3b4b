"""The native vector environment: made by ``gymnasium.make_vec``, Gymnasium's own checks,
and every sub-environment equal to the single environment to the bit, with Gymnasium's
``SyncVectorEnv`` over single environments as the truth (seeds, autoreset, info, the
recorded rollouts and MuJoCo's state)."""

from __future__ import annotations

import copy
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from iiwa_coop.envs import ENV_ID, vector_env
from iiwa_coop.envs.vector_env import CoopTransportVectorEnv
from iiwa_coop.envs.vector_kernel import TWIN_FIELDS, kinematics_twin, twin_problem
from iiwa_coop.errors import UsageError

SMALL = {
    "scenario": "scenarios/circle10.yaml",
    "duration": 0.04,  # 40 periods: 45 steps reset every sub-environment once
    "arms__count": 2,
    "topology__edges": [[1, 2]],
    "topology__leaders": [1],
}
NUM_ENVS = 3
STEPS = 45
DATA_FIELDS = (
    "qpos", "qvel", "ctrl", "xpos", "xquat", "xipos", "xanchor", "site_xpos", "site_xmat",
    "geom_xpos", "geom_xmat", "cinert", "cdof", "time",
)  # fmt: skip
# The steps the kernel runs (not each episode's first step, the resets, the actions it
# leaves to Python): sub-environment 0 runs 40 periods, then 4 from step 42; 1 ends at its
# non-finite action of step 3, then runs 40 from step 5; 2 explodes in physics at step 37
# (in the kernel), then runs 7 from step 39, or ends in kinematic mode at its too fast
# action of step 5, then runs 39 from step 7.
COMPILED_STEPS = {"physics": 39 + 3 + 1 + 39 + 36 + 6, "kinematic": 39 + 3 + 1 + 39 + 3 + 38}


def _pair(mode: str, **extra) -> tuple[gym.vector.VectorEnv, gym.vector.VectorEnv]:
    """The vector environment and Gymnasium's SyncVectorEnv of single environments."""
    kwargs = SMALL | {"mode": mode} | extra
    native = gym.make_vec(ENV_ID, NUM_ENVS, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(ENV_ID, NUM_ENVS, vectorization_mode="sync", **kwargs)
    return native, sync


def _actions(mode: str, step: int, rng: np.random.Generator) -> np.ndarray:
    """Random joint velocities; sub-environment 1 a NaN at step 3 (left to Python), and 2
    at step 5 one beyond the kinematic speed limit, or in physics a drive that explodes."""
    actions = rng.uniform(-0.5, 0.5, (NUM_ENVS, 2, 7))
    if step == 3:
        actions[1, 0, 0] = np.nan
    if mode == "kinematic" and step == 5:
        actions[2, 1, 3] = 60.0
    if mode == "physics" and step <= 37:
        actions[2] = 1e3
    return actions


def _same_rollout(native: CoopTransportVectorEnv, sync: gym.vector.SyncVectorEnv, i: int) -> None:
    ours = native.envs[i].episode.rollout()
    theirs = sync.envs[i].unwrapped.episode.rollout()
    assert (ours.status, ours.message, ours.control_steps) == (
        theirs.status,
        theirs.message,
        theirs.control_steps,
    )
    assert ours.series.keys() == theirs.series.keys()
    for key, values in theirs.series.items():
        assert np.array_equal(ours.series[key], values, equal_nan=True), key
    data, their_data = native.envs[i].episode.loop.data, sync.envs[i].unwrapped.episode.loop.data
    for field in DATA_FIELDS:
        assert np.array_equal(getattr(data, field), getattr(their_data, field)), field


@pytest.mark.parametrize("mode", ["physics", "kinematic"])
def test_each_sub_environment_equals_the_single_environment(mode):
    native, sync = _pair(mode)
    unwrapped = native.unwrapped
    assert isinstance(unwrapped, CoopTransportVectorEnv)
    assert data_equivalence(native.reset(seed=4), sync.reset(seed=4), exact=True)
    assert [env.scenario.seed for env in unwrapped.envs] == [4, 5, 6]
    rng = np.random.default_rng(0)
    ended = np.zeros(NUM_ENVS, np.int64)
    for step in range(1, STEPS + 1):
        actions = _actions(mode, step, rng)
        ours, theirs = native.step(actions), sync.step(actions)
        assert data_equivalence(ours, theirs, exact=True), step
        for i in np.flatnonzero(ours[2] | ours[3]):
            _same_rollout(unwrapped, sync, i)
        ended += ours[2] | ours[3]
    assert ended.tolist() == [1, 2, 1]  # truncated; terminated, then truncated; either
    assert {"t_s", "_t_s", "step", "_step", "terms", "_terms"} <= set(ours[4])
    for i in range(NUM_ENVS):
        _same_rollout(unwrapped, sync, i)
    assert unwrapped.steps_compiled == COMPILED_STEPS[mode]


def test_gymnasium_checks_a_custom_reward_and_sparser_rows():
    custom = {"reward": lambda terms: -float(terms.stretch_m), "output__record_every": 3}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # make_vec warns of missing autoreset metadata
        native, sync = _pair("kinematic", **custom)
    assert native.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    single = sync.envs[0].unwrapped
    assert native.single_observation_space == single.observation_space
    assert native.observation_space == batch_space(single.observation_space, NUM_ENVS)
    assert native.action_space == batch_space(single.action_space, NUM_ENVS)
    first, _ = native.reset(seed=2)
    again, _ = native.reset(seed=2)
    assert data_equivalence(first, again, exact=True)
    assert native.observation_space.contains(first)
    sync.reset(seed=2)
    native.action_space.seed(1)
    kept, copied = first, copy.deepcopy(first)
    for _ in range(5):
        actions = native.action_space.sample()
        ours, theirs = native.step(actions), sync.step(actions)
        assert native.observation_space.contains(ours[0])
        assert data_equivalence(ours, theirs, exact=True)
        assert data_equivalence(kept, copied, exact=True)  # a step never writes a kept one
        kept, copied = ours[0], copy.deepcopy(ours[0])
    assert native.unwrapped.steps_compiled == NUM_ENVS * 4  # the reward on the kernel's terms
    for i in range(NUM_ENVS):
        _same_rollout(native.unwrapped, sync, i)  # the rows of periods 0 and 3
    with pytest.raises(UsageError, match="reset_mask"):
        native.reset(options={"reset_mask": np.ones(NUM_ENVS, np.bool_)})
    native.close()
    with pytest.raises(UsageError, match="after close"):
        native.step(actions)


def test_a_scenario_with_faults_steps_through_the_single_environment():
    noise = {"type": "sensor_noise", "std": 1e-4, "from": 0.0, "to": 0.04}
    native, sync = _pair("kinematic", faults=[noise])
    assert data_equivalence(native.reset(seed=1), sync.reset(seed=1), exact=True)
    rng = np.random.default_rng(1)
    for step in range(1, 6):
        actions = _actions("kinematic", step, rng)
        assert data_equivalence(native.step(actions), sync.step(actions), exact=True)
    assert native.unwrapped.steps_compiled == 0  # the kernel covers no faults


def test_the_kinematics_twin_poses_all_but_the_geoms_to_the_bit():
    """``kinematics_twin``: ``mj_kinematics`` on a copy of the model whose bodies own no
    geoms writes every field it writes on the model, to the bit, at random states of the
    shipped circle10 (the payload's free joint moved too), and leaves the geoms' poses;
    ``twin_problem`` says so, and names a twin that poses another field."""
    native = CoopTransportVectorEnv(1, "scenarios/circle10.yaml", mode="kinematic")
    native.reset(seed=0)
    episode = native.envs[0].episode
    model, data = episode.scene.model, episode.loop.data
    twin = kinematics_twin(model)
    assert model.body_geomnum.sum() == model.ngeom > 0  # the model itself is untouched
    assert twin_problem(model, twin, data) is None
    rng = np.random.default_rng(2)
    for _ in range(5):
        full, skipped = copy.copy(data), copy.copy(data)
        full.qpos[:] += rng.uniform(-1.0, 1.0, model.nq)
        skipped.qpos[:] = full.qpos
        mujoco.mj_kinematics(model, full)
        mujoco.mj_kinematics(twin, skipped)
        for name in TWIN_FIELDS:
            assert np.array_equal(getattr(full, name), getattr(skipped, name)), name
        assert np.array_equal(skipped.geom_xpos, data.geom_xpos)  # left as they were
    moved = kinematics_twin(model)
    moved.body_pos[5, 0] += 1e-9
    assert twin_problem(model, moved, data) == "mj_kinematics without the geoms gives another xpos"
    assert twin_problem(model, model, data) == "mj_kinematics without the geoms still poses them"


def test_where_hiding_the_geoms_would_change_the_kinematics_the_kernel_poses_them(monkeypatch):
    """If ``twin_problem`` finds a difference (another MuJoCo), one warning says so, and the
    kernel's own kinematics pose every geom: MuJoCo's state equals the single
    environment's without ``envs`` bringing it up to date."""
    monkeypatch.setattr(vector_env, "twin_problem", lambda model, twin, data: "a stand-in")
    native, sync = _pair("kinematic")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert data_equivalence(native.reset(seed=4), sync.reset(seed=4), exact=True)
        rng = np.random.default_rng(3)
        for step in range(1, 3):
            actions = rng.uniform(-0.5, 0.5, (NUM_ENVS, 2, 7))
            assert data_equivalence(native.step(actions), sync.step(actions), exact=True), step
    said = [str(w.message) for w in caught if "geom" in str(w.message)]
    assert said == ["the vector environment poses every geom: a stand-in"]
    assert native.unwrapped.steps_compiled == NUM_ENVS  # the second step of each
    for ours, theirs in zip(native.unwrapped._envs, sync.envs, strict=True):
        data, their_data = ours.episode.loop.data, theirs.unwrapped.episode.loop.data
        assert np.array_equal(data.geom_xpos, their_data.geom_xpos)
