"""The paper's controller through the PettingZoo door: one per-arm controller per agent
(:class:`iiwa_coop.arms.paper_arm.PaperArmController`), each arm's command computed only from
what its agent observes, gives ``iiwa-coop run``'s tracking error and stretch to the bit,
also through switches and every kind of fault."""

from __future__ import annotations

import json

import numpy as np
import pytest

from iiwa_coop.arms.interface import ArmLimits, ArmView, Command, Inbox
from iiwa_coop.arms.paper_arm import DISP, RATE, VHAT, PaperArmController
from iiwa_coop.envs import CoopTransportParallelEnv
from iiwa_coop.results.metrics import summarize
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.runner import run_scenario

CIRCLE10 = "scenarios/circle10.yaml"
RING = [[i, i % 10 + 1] for i in range(1, 11)]
TROUBLE = {
    "faults": [
        {"type": "packet_loss", "probability": 0.2},
        {"type": "link_down", "edge": [4, 9], "from": 0.05, "to": 0.1},
        {"type": "delay", "steps": 3, "from": 0.1, "to": 0.15},
        {"type": "leader_loss", "arm": 5, "at": 0.2},
        {"type": "sensor_noise", "std": 5e-5, "from": 0.22, "to": 0.25},
        {"type": "actuator_fault", "arm": 2, "joint": 1, "from": 0.25, "to": 0.27},
    ],
    "topology__switches": [{"at": 0.12, "edges": RING, "leaders": [1, 6]}],
}


class PaperAgents:
    """The paper's scheme as PettingZoo agents: agent i's :class:`PaperArmController` gets
    an :class:`ArmView` and an :class:`Inbox` made from agent i's observation alone. Its
    message is ``(vhat_i, rate_i)``, chosen after its command (the observer's next state);
    ``d_i`` travels as every message's displacement, measured in the period it is heard."""

    def __init__(self, env: CoopTransportParallelEnv) -> None:
        s = env.scenario
        c, o = s.controller, s.observer
        self.env, self.dt_s = env, s.control_dt
        self.limits = ArmLimits(*s.arms.joint_limits, *s.arms.velocity_limits)
        params = {
            "k": c.k, "alpha": c.alpha, "eps": c.eps, "rnn_step": c.rnn_step,
            "k1": o.k1, "k2": o.k2, "k3": o.k3, "hold": o.hold,
        }  # fmt: skip
        self.arms = {agent: PaperArmController(**params) for agent in env.possible_agents}
        agents = env.possible_agents
        self.senders = {}
        for agent in agents:
            ids = [agents.index(n) for n in env.neighbours(agent)]
            self.senders[agent] = np.array(ids + [-1] * (env.n_slots - len(ids)))

    def view(self, agent: str, obs: dict, t_s: float) -> ArmView:
        cmd = obs["command"]
        command = Command(cmd[:3], cmd[3:6], cmd[6:]) if obs["leader"][0] else None
        return ArmView(
            self.env.possible_agents.index(agent), t_s, self.dt_s, obs["q"], obs["ee_pos"],
            obs["jac"], self.limits, command, int(obs["topology"][0]),
        )  # fmt: skip

    def inbox(self, agent: str, obs: dict) -> Inbox:
        delivered = obs["heard_mask"].astype(bool)
        messages = np.zeros((len(delivered), PaperArmController.message_size))
        messages[:, VHAT] = obs["heard_message"][:, :3]
        messages[:, DISP] = obs["heard_disp"]
        messages[:, RATE] = obs["heard_message"][:, 3:]
        age = np.where(delivered, obs["heard_age"], -1)
        return Inbox(self.senders[agent], messages, delivered, age)

    def reset(self, observations: dict, t_s: float) -> None:
        for agent, obs in observations.items():
            self.arms[agent].reset(self.view(agent, obs, t_s))

    def act(self, observations: dict, t_s: float) -> dict:
        actions = {}
        for agent, obs in observations.items():
            view = self.view(agent, obs, t_s)
            x = self.arms[agent].act(view, self.inbox(agent, obs))
            sent = self.arms[agent].send(view)  # the observer's state for the next period
            actions[agent] = {"joint_velocity": x, "message": np.r_[sent[VHAT], sent[RATE]]}
        return actions


def _through_the_door(overrides: dict) -> Rollout:
    env = CoopTransportParallelEnv(CIRCLE10, message_size=6, **overrides)
    observations, infos = env.reset()
    agents = PaperAgents(env)
    agents.reset(observations, infos["arm_1"]["t_s"])
    while env.agents:
        actions = agents.act(observations, infos["arm_1"]["t_s"])
        observations, _, terminations, _, infos = env.step(actions)
        assert not any(terminations.values()), infos
    return env.episode.rollout()


def run_rollout(overrides: dict) -> Rollout:
    """``iiwa-coop run`` with these overrides (as ``--set``), not written."""
    items = [f"{k.replace('__', '.')}={json.dumps(v)}" for k, v in overrides.items()]
    return run_scenario(CIRCLE10, items, write=False).rollout


CASES = [("physics", {}), ("kinematic", {}), ("physics", TROUBLE)]
CASE_IDS = ["physics", "kinematic", "physics-faults-switch"]


def assert_same_run(env: Rollout, run: Rollout, mode: str) -> None:
    """The target of 1e-12 on the two figures, and the flanges' whole paths to the bit."""
    env_metrics, run_metrics = summarize(env), summarize(run)
    keys = ["tracking_error_max_m"] + (["stretch_max_m"] if mode == "physics" else [])
    for key in keys:
        gap = abs(env_metrics[key] - run_metrics[key])
        assert gap <= 1e-12, (key, env_metrics[key], run_metrics[key])
    assert env_metrics["tracking_error_max_m"] > 1e-4  # a run that moved
    np.testing.assert_array_equal(env.series["ee_pos"], run.series["ee_pos"])
    np.testing.assert_array_equal(env.series["q"], run.series["q"])


@pytest.mark.parametrize(("mode", "extra"), CASES, ids=CASE_IDS)
def test_the_paper_controller_per_arm_through_the_door_equals_the_run(mode, extra):
    overrides = {"duration": 0.3, "mode": mode} | extra
    assert_same_run(_through_the_door(overrides), run_rollout(overrides), mode)
