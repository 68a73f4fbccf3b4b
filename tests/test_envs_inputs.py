"""What the environments refuse, and how: one UsageError / ConfigError naming the argument,
never a raw exception, never a value coerced in silence. The PettingZoo step's fast path
(every agent acting, in order) checks what the agent-by-agent path checks."""

from __future__ import annotations

import numpy as np
import pytest

from iiwa_coop.arms.plugins import MAX_MESSAGE_SIZE
from iiwa_coop.envs import CoopTransportEnv, CoopTransportParallelEnv
from iiwa_coop.errors import ConfigError, UsageError

CIRCLE10 = "scenarios/circle10.yaml"
SMALL = {
    "duration": 0.05,
    "mode": "kinematic",
    "arms__count": 3,
    "topology__edges": [[1, 2], [2, 3], [3, 1]],
    "topology__leaders": [1],
}


def _actions(env, order=None, **per_agent) -> dict:
    """Zero actions for every agent (in ``order``), with ``per_agent[key](i)`` in place."""
    out = {}
    for agent in order or env.possible_agents:
        i = env.possible_agents.index(agent)
        action = {"joint_velocity": np.zeros(7), "message": np.zeros(env.message_size)}
        action |= {key: make(i) for key, make in per_agent.items()}
        out[agent] = action
    return out


BAD_ACTIONS = {
    "a (1,) message from every agent": {"message": lambda i: np.ones(1)},
    "scalar messages": {"message": lambda i: float(i + 1)},
    "an extra key": {"torque": lambda i: 1},
    "complex messages": {"message": lambda i: np.zeros(3, complex)},
    "string joint velocities": {"joint_velocity": lambda i: ["0.01"] * 7},
    "boolean joint velocities": {"joint_velocity": lambda i: np.zeros(7, bool)},
    "ragged messages": {"message": lambda i: np.zeros(3 if i else 2)},
}


@pytest.mark.parametrize("case", list(BAD_ACTIONS))
def test_the_fast_path_refuses_what_the_agent_by_agent_path_refuses(case):
    env = CoopTransportParallelEnv(CIRCLE10, message_size=3, **SMALL)
    env.reset(seed=1)
    reverse = env.possible_agents[::-1]  # not in order: agent by agent
    errors = []
    for order in (None, reverse):
        with pytest.raises(UsageError, match=r"^actions\['arm_\d'\]") as caught:
            env.step(_actions(env, order, **BAD_ACTIONS[case]))
        errors.append(str(caught.value))
    assert errors[0] == errors[1].replace("arm_3", "arm_1")  # the first wrong agent named
    _, _, _, _, infos = env.step(_actions(env))  # nothing was run: the episode goes on
    assert infos["arm_1"]["step"] == 1


def test_one_wrong_agent_is_named_as_when_all_are_wrong():
    env = CoopTransportParallelEnv(CIRCLE10, message_size=3, **SMALL)
    env.reset(seed=1)
    with pytest.raises(UsageError, match=r"actions\['arm_2'\]\['message'\]: got 'shape \(1,\)'"):
        env.step(_actions(env, message=lambda i: np.ones(1 if i == 1 else 3)))


def test_both_paths_send_and_command_the_same_bit_for_bit():
    rng = np.random.default_rng(3)
    moves, messages = rng.uniform(-0.5, 0.5, (4, 3, 7)), rng.normal(size=(4, 3, 3))
    runs = []
    for order in (None, ["arm_3", "arm_1", "arm_2"]):
        env = CoopTransportParallelEnv(CIRCLE10, message_size=3, **SMALL)
        env.reset(seed=2)
        seen = []
        for move, message in zip(moves, messages, strict=True):
            actions = _actions(
                env, order, joint_velocity=move.__getitem__, message=message.__getitem__
            )
            obs, *_ = env.step(actions)
            seen.append(obs)
        runs.append(seen)
    for fast, slow in zip(*runs, strict=True):
        for agent in fast:
            assert all(np.array_equal(fast[agent][k], slow[agent][k]) for k in fast[agent])
    senders = [env.possible_agents.index(a) for a in env.neighbours("arm_1")]
    assert sorted(senders) == [1, 2]
    # the last observation is of the period after the last step: it hears that step's messages
    assert np.array_equal(runs[0][-1]["arm_1"]["heard_message"], messages[-1, senders])


def test_message_size_is_bounded():
    for bad in (MAX_MESSAGE_SIZE + 1, 10**9, -1, 2.0, True):
        with pytest.raises(ConfigError, match=rf"^message_size: .*0\.\.{MAX_MESSAGE_SIZE}"):
            CoopTransportParallelEnv(CIRCLE10, message_size=bad, **SMALL)
    env = CoopTransportParallelEnv(CIRCLE10, message_size=MAX_MESSAGE_SIZE, **SMALL)
    assert env.action_space("arm_1")["message"].shape == (MAX_MESSAGE_SIZE,)


@pytest.mark.parametrize("make", [CoopTransportEnv, CoopTransportParallelEnv])
def test_a_bad_seed_is_a_usage_error(make):
    env = make(CIRCLE10, **SMALL)
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(UsageError, match=r"^reset\(seed=\.\.\.\): .*an integer >= 0"):
            env.reset(seed=bad)
    env.reset(seed=np.int64(3))
    assert env.scenario.seed == 3


def test_a_parallel_step_takes_a_dict_of_agents():
    env = CoopTransportParallelEnv(CIRCLE10, **SMALL)
    env.reset(seed=1)
    for bad in ([np.zeros(7)] * 3, None, "go"):
        with pytest.raises(UsageError, match=r"^actions: got 'a \w+'; expected a dict"):
            env.step(bad)


@pytest.mark.parametrize(
    "bad", [None, np.zeros((3, 7), complex), np.full((3, 7), "0.01"), np.zeros((3, 7), bool)]
)
def test_a_gym_action_of_no_real_numbers_is_refused_not_coerced(bad):
    env = CoopTransportEnv(CIRCLE10, **SMALL)
    env.reset(seed=1)
    with pytest.raises(UsageError, match=r"^action: got 'dtype [<\w]+'; expected real numbers"):
        env.step(bad)
    _, _, _, _, info = env.step([[0] * 7] * 3)  # integers are real numbers
    assert info["step"] == 1


@pytest.mark.parametrize("make", [CoopTransportEnv, CoopTransportParallelEnv])
@pytest.mark.parametrize("value", [object(), b"3", {1, 2}])
def test_an_override_that_is_no_yaml_value_names_its_key(make, value):
    with pytest.raises(ConfigError, match=r"^controller\.k: got 'type \w+'; a YAML value"):
        make(CIRCLE10, controller__k=value, **SMALL)


def test_a_closed_environment_refuses_to_step():
    gym_env = CoopTransportEnv(CIRCLE10, **SMALL)
    gym_env.reset(seed=1)
    gym_env.close()
    with pytest.raises(UsageError, match="closed"):
        gym_env.step(np.zeros((3, 7)))
    with pytest.raises(UsageError, match="closed"):
        gym_env.reset()
    env = CoopTransportParallelEnv(CIRCLE10, **SMALL)
    env.reset(seed=1)
    env.close()
    with pytest.raises(UsageError, match="closed"):
        env.step(_actions(env))


def test_a_nan_reward_is_refused():
    gym_env = CoopTransportEnv(CIRCLE10, reward=lambda terms: float("nan"), **SMALL)
    gym_env.reset(seed=1)
    with pytest.raises(UsageError, match=r"^reward\(terms\): got nan; expected finite"):
        gym_env.step(np.zeros((3, 7)))
    env = CoopTransportParallelEnv(CIRCLE10, reward=lambda terms: np.full(3, np.inf), **SMALL)
    env.reset(seed=1)
    with pytest.raises(UsageError, match=r"^reward\(terms\): got \[inf, inf, inf\]"):
        env.step(_actions(env))
    env = CoopTransportParallelEnv(CIRCLE10, reward=lambda terms: 1.0, **SMALL)
    env.reset(seed=1)
    with pytest.raises(UsageError, match=r"^reward\(terms\): .*shape \(3,\)"):
        env.step(_actions(env))
