"""The PettingZoo environment: the API and seed checkers, what each agent observes (its own
arm and what the network delivers to it, nothing else), and the messages through faults."""

from __future__ import annotations

import gc
import warnings
import weakref

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from iiwa_coop.envs import CoopTransportParallelEnv
from iiwa_coop.errors import UsageError

CIRCLE10 = "scenarios/circle10.yaml"
SMALL = {
    "duration": 0.05,
    "arms__count": 3,
    "topology__edges": [[1, 2], [2, 3]],
    "topology__leaders": [1],
}
RING4 = {
    "duration": 0.03,
    "mode": "kinematic",
    "arms__count": 4,
    "topology__edges": [[1, 2], [2, 3], [3, 4], [4, 1]],
    "topology__leaders": [1, 3],
}


def test_parallel_api_test_passes():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(CoopTransportParallelEnv(CIRCLE10, **SMALL), num_cycles=100)


def test_parallel_seed_test_passes():
    parallel_seed_test(lambda: CoopTransportParallelEnv(CIRCLE10, **SMALL))


def _actions(env, rng: np.random.Generator) -> dict:
    return {
        a: {"joint_velocity": rng.uniform(-0.5, 0.5, 7), "message": rng.normal(size=6)}
        for a in env.possible_agents
    }


def _episode(env, seed, steps, change=None) -> list[dict]:
    """Observations of ``steps`` steps of fixed random actions; ``change(k, actions)``
    edits step k's actions."""
    rng = np.random.default_rng(7)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        actions = _actions(env, rng)
        if change is not None:
            change(k, actions)
        obs, *_ = env.step(actions)
        out.append(obs)
    return out


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_reset_with_a_seed_repeats_bit_for_bit():
    env = CoopTransportParallelEnv(CIRCLE10, **SMALL)
    first = _episode(env, 3, 20)
    _episode(env, 4, 5)
    again = _episode(env, 3, 20)
    assert all(_equal(x[a], y[a]) for x, y in zip(first, again, strict=True) for a in x)
    other = _episode(env, 4, 1)
    assert not np.array_equal(first[0]["arm_1"]["q"], other[0]["arm_1"]["q"])


def test_an_agent_observes_its_neighbours_and_nothing_else():
    """circle10 in kinematic mode (no payload coupling the arms' states): arm 5 is not a
    neighbour of arm 1 (arm 1 hears arms 2 and 10). Changing arm 5's joint velocities and
    messages leaves arm 1's observations unchanged to the bit; changing arm 2's message
    changes what arm 1 hears from arm 2 one period later, and nothing else."""
    overrides = {"duration": 0.02, "mode": "kinematic"}
    env = CoopTransportParallelEnv(CIRCLE10, **overrides)
    assert env.neighbours("arm_1") == ["arm_2", "arm_10"]
    base = _episode(env, 1, 20)

    def non_neighbour(k, actions):
        actions["arm_5"] = {"joint_velocity": np.full(7, 0.6), "message": np.full(6, 1e3)}

    changed = _episode(env, 1, 20, non_neighbour)
    assert all(_equal(x["arm_1"], y["arm_1"]) for x, y in zip(base, changed, strict=True))
    assert not _equal(base[3]["arm_4"], changed[3]["arm_4"])  # arm 5's neighbour hears it

    def neighbour_message(k, actions):
        if k == 4:
            actions["arm_2"]["message"] = actions["arm_2"]["message"] + 1.0

    told = _episode(env, 1, 20, neighbour_message)
    for k, (x, y) in enumerate(zip(base, told, strict=True)):
        differs = {
            key for key in x["arm_1"] if not np.array_equal(x["arm_1"][key], y["arm_1"][key])
        }
        assert differs == ({"heard_message"} if k == 5 else set()), k
    np.testing.assert_array_equal(
        told[5]["arm_1"]["heard_message"][0] - base[5]["arm_1"]["heard_message"][0], 1.0
    )


def _tagged(env, steps, seed=0) -> list[dict]:
    """An episode where each agent sends (sender number, period it is sent for, 0...)."""
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(steps):
        actions = {
            a: {
                "joint_velocity": np.full(7, 0.1 * (i + 1)),
                "message": np.r_[i + 1, k + 1, 0, 0, 0, 0],
            }
            for i, a in enumerate(env.possible_agents)
        }
        obs, *_ = env.step(actions)
        out.append(obs)
    return out


def test_without_faults_a_message_arrives_the_next_period_with_the_senders_displacement():
    env = CoopTransportParallelEnv(CIRCLE10, **RING4)
    episode = _tagged(env, 25)
    assert env.neighbours("arm_1") == ["arm_2", "arm_4"]
    for n, obs in enumerate(episode[:-1]):
        me = obs["arm_1"]
        np.testing.assert_array_equal(me["heard_mask"], [1, 1])
        np.testing.assert_array_equal(me["heard_age"], [0, 0])
        expected = [[2, n], [4, n]] if n else [[0, 0], [0, 0]]  # nothing sent for period 0
        np.testing.assert_array_equal(me["heard_message"][:, :2], expected)
        np.testing.assert_array_equal(me["heard_disp"][0], obs["arm_2"]["disp"])
        np.testing.assert_array_equal(me["heard_disp"][1], obs["arm_4"]["disp"])
        assert me["leader"][0] == 1 and obs["arm_2"]["leader"][0] == 0
        assert np.any(me["command"][3:6]) and not np.any(obs["arm_2"]["command"])


def test_faults_delay_cut_and_lose_messages_and_leaders():
    faults = [
        {"type": "delay", "steps": 3, "from": 0.01, "to": 0.02},
        {"type": "link_down", "edge": [1, 4], "from": 0.005, "to": 0.015},
        {"type": "leader_loss", "arm": 1, "at": 0.02},
        {"type": "packet_loss", "probability": 0.3, "from": 0.022},
    ]
    env = CoopTransportParallelEnv(CIRCLE10, **(RING4 | {"faults": faults}))
    episode = _tagged(env, 30)
    disp = [obs["arm_2"]["disp"] for obs in episode]
    ages = []
    for n, obs in enumerate(episode[:-1]):  # the last one heard nothing new (docstring)
        me = obs["arm_1"]
        down = 5 <= n < 15
        assert me["heard_mask"][1] == (0 if down else 1), n
        if down:
            assert not me["heard_message"][1].any() and me["heard_age"][1] == 0
        age = int(me["heard_age"][0])
        ages.append(age)
        if 10 <= n < 20:  # a 3-period delay from t = 0.01 s: the value sent 3 periods ago
            assert age == 3, n
        if n < 10:
            assert age == 0, n
        sent_for = n - age
        assert me["heard_message"][0, 1] == sent_for  # the vector sent for that period
        np.testing.assert_array_equal(me["heard_disp"][0], disp[sent_for])  # and its d_j
        assert me["leader"][0] == (1 if n < 20 else 0)
        assert np.any(me["command"]) == (n < 20)
    assert max(ages[23:]) >= 1  # packet loss: held messages grow old
    assert any(int(obs["arm_1"]["restart"][0]) for obs in episode[10:])


def test_the_network_flags_are_read_only_and_made_anew_only_when_they_change():
    """The flags (heard_mask, heard_age, restart, leader, topology) are shared from step to
    step while they hold and replaced when they change (a link down from 5 ms to 15 ms),
    read-only so that no observation kept can be changed through another."""
    faults = [{"type": "link_down", "edge": [1, 4], "from": 0.005, "to": 0.015}]
    episode = _tagged(CoopTransportParallelEnv(CIRCLE10, **(RING4 | {"faults": faults})), 20)
    mask = [obs["arm_1"]["heard_mask"] for obs in episode]
    assert all(mask[n] is mask[1] for n in range(1, 5))
    assert mask[5] is not mask[4] and mask[5].tolist() == [1, 0] and mask[4].tolist() == [1, 1]
    assert all(mask[n] is mask[5] for n in range(5, 15)) and mask[15].tolist() == [1, 1]
    assert episode[1]["arm_1"]["q"] is not episode[2]["arm_1"]["q"]  # the state: every step
    for key in ("heard_mask", "heard_age", "restart", "leader", "topology"):
        with pytest.raises(ValueError, match="read-only"):
            episode[3]["arm_2"][key][0] = 1


@pytest.mark.parametrize("size", [0, 11])
def test_the_declared_message_size_is_the_shape(size):
    env = CoopTransportParallelEnv(CIRCLE10, message_size=size, **SMALL)
    obs, _ = env.reset()
    assert obs["arm_2"]["heard_message"].shape == (2, size)
    assert env.action_space("arm_2")["message"].shape == (size,)
    assert env.observation_space("arm_2").contains(obs["arm_2"])


def test_default_rewards_are_the_team_term_plus_each_arms_own():
    env = CoopTransportParallelEnv(CIRCLE10, **SMALL)
    env.reset()
    actions = {a: env.action_space(a).sample() for a in env.possible_agents}
    _, rewards, *_ = env.step(actions)
    terms = env.episode.terms()
    team = terms.tracking_error_m.mean() + terms.stretch_m
    for i, agent in enumerate(env.possible_agents):
        own = terms.tracking_error_m[i] + terms.joint_excess_rad[i]
        assert rewards[agent] == pytest.approx(-(team + own), rel=1e-12, abs=0)
    assert len(set(rewards.values())) == 3  # the per-arm terms differ


def test_an_agent_that_does_not_act_commands_and_sends_zeros():
    env = CoopTransportParallelEnv(CIRCLE10, **RING4)
    obs, _ = env.reset()
    q0 = obs["arm_2"]["q"]
    actions = {
        a: {"joint_velocity": np.full(7, 0.2), "message": np.ones(6)}
        for a in env.possible_agents
        if a != "arm_2"
    }
    obs, *_ = env.step(actions)
    np.testing.assert_array_equal(obs["arm_2"]["q"], q0)  # kinematic: zero velocity
    np.testing.assert_array_equal(obs["arm_1"]["heard_message"][0], np.zeros(6))  # from arm 2
    np.testing.assert_array_equal(obs["arm_1"]["heard_message"][1], np.ones(6))  # from arm 4


def test_a_diverging_state_terminates_every_agent():
    env = CoopTransportParallelEnv(CIRCLE10, payload__mass=1e30, **SMALL)
    env.reset()
    actions = {a: env.action_space(a).sample() for a in env.possible_agents}
    _, _, terminations, truncations, infos = env.step(actions)
    assert all(terminations.values()) and not any(truncations.values())
    assert "state exploded" in infos["arm_1"]["message"] and env.agents == []


def test_a_wrong_action_names_its_agent_and_the_episode_goes_on():
    """A joint velocity with a batch axis, a message of the wrong size, a missing key, an
    array for a dict: one UsageError naming the agent, before anything is written."""
    env = CoopTransportParallelEnv(CIRCLE10, **RING4)
    env.reset(seed=0)
    right = {a: {"joint_velocity": np.zeros(7), "message": np.zeros(6)} for a in env.agents}
    bad_actions = [
        ({"joint_velocity": np.zeros((1, 7)), "message": np.zeros(6)}, r"\['joint_velocity'\]"),
        ({"joint_velocity": np.zeros(7), "message": np.zeros(5)}, r"\['message'\]: got 'shape"),
        ({"joint_velocity": np.zeros(7)}, r"got \['joint_velocity'\]; expected a dict of"),
        (np.zeros(7), r"got 'ndarray'"),
    ]
    for bad, match in bad_actions:
        with pytest.raises(UsageError, match=r"^actions\['arm_3'\]" + ".*" + match):
            env.step(right | {"arm_3": bad})
    with pytest.raises(UsageError, match=r"^agent: got 'arm_9'"):
        env.observation_space("arm_9")
    _, _, terminations, _, infos = env.step(right)
    assert not any(terminations.values()) and infos["arm_1"]["step"] == 1


def test_an_environment_let_go_is_freed():
    """Its per-agent spaces live on the environment, not in a cache that would keep it
    (with its MuJoCo data and recorder) alive."""
    env = CoopTransportParallelEnv(CIRCLE10, **RING4)
    env.reset(seed=0)
    assert env.observation_space("arm_2") is env.observation_space("arm_2")
    gone = weakref.ref(env)
    del env
    gc.collect()
    assert gone() is None
