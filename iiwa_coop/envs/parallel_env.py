"""The PettingZoo environment (Parallel API): one agent per arm, ``arm_1 ... arm_N``,
talking only through the scenario's network.

A step is one control period, run by the same code as ``iiwa-coop run``
(:mod:`iiwa_coop.envs.episode`). Each agent acts with a ``Dict``: its own
``joint_velocity`` (7,) rad/s, in the Box of ``arms.velocity_limits``, and a ``message``
(``message_size``,) that its neighbours receive in the next period, through the network
model of :mod:`iiwa_coop.comms.network` (the topology in force, its switches, and the scenario's
communication faults: links down, packet loss, delays; a lost message leaves the last one
received in place). Every message also carries the sender's own flange displacement
``d_j = r_j(t) - r_j(0)`` measured in the period it arrives for (as in the paper, where an
arm broadcasts ``d_j`` each period with its estimate): a policy chooses its vector one
period ahead, the displacement is the sensor's.

Agent i observes (a ``Dict``, float64 unless said) only its own arm and what reaches it:

- ``q``, ``qvel`` (7,), ``ee_pos`` (3,), ``jac`` (3, 7): its joints, flange and Jacobian,
  as measured (sensor faults included; ``qvel`` the last target in kinematic mode), and
  ``disp`` (3,) its own ``d_i``;
- ``heard_mask`` (K,) int8, ``heard_message`` (K, M), ``heard_disp`` (K, 3), ``heard_age``
  (K,) int64: one slot per arm that may ever send to it (the union of the schedule's
  graphs, in the order of ``neighbours(agent)``; K the largest such count), 1 in
  ``heard_mask`` where a message was delivered this period, with its vector, its sender's
  displacement and its age in periods (0: sent for this period; more under a delay or
  after losses). Empty slots are zeros: graphs and faults change what arrives, never the
  shapes;
- ``restart`` (1,) int8: a message on a link also heard last period changed age (held
  after a loss, or a delay starting or ending), the network's signal to the receiver;
- ``leader`` (1,) int8 and ``command`` (9,): while the agent hears the command node now
  (the leaders of the topology in force, less those lost to ``leader_loss``),
  ``(d_0, v_d, a_d)``: the desired displacement, its velocity and the command node's rate
  ``(v_d - v_d_prev) / dt``; zeros otherwise;
- ``topology`` (1,) int64: which graph of the scenario's schedule is in force (the
  timetable of switches is known to every arm).

The arrays are new every step, except the network's flags (``heard_mask``, ``heard_age``,
``restart``, ``leader``, ``topology``): those are read-only and made anew only when they
change, so that an observation kept stays as it was either way.

Rewards (:func:`default_rewards`, from the state the step reached, metres and radians):
every agent gets the shared team term ``-(mean_i |d_i - d_0| + stretch)`` plus its own
``-(|d_i - d_0| + joint-angle excess_i)``. ``reward=`` takes any callable of
:class:`~iiwa_coop.envs.episode.RewardTerms` to an (N,) array instead.

A divergence (MuJoCo warning, NaN, exploding speed, non-finite action) terminates every
agent, ``duration`` truncates every agent; the agents then leave ``agents``. The last
observation's own state is the final one; what it heard (``heard_*``, ``restart``,
``leader``, ``command``) is the last period's, as no period follows to be heard in. Seeds work as
in :class:`~iiwa_coop.envs.gym_env.CoopTransportEnv`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from iiwa_coop.arms.plugins import MAX_MESSAGE_SIZE
from iiwa_coop.comms.network import InboxLayout
from iiwa_coop.config import Scenario
from iiwa_coop.envs.episode import EnvLifecycle, RewardTerms, checked_rewards, checked_seed, info_of
from iiwa_coop.envs.gym_env import (
    WORLD_BOUND_M,
    checked_action,
    float_box,
    joint_bound_rad,
    real_array,
    steps_per_second,
)
from iiwa_coop.errors import ConfigError, UsageError
from iiwa_coop.jit import njit
from iiwa_coop.run.assemble import build_schedule
from iiwa_coop.run.sim import MAX_JOINT_SPEED_RAD_S
from iiwa_coop.world.arm import ARM_DOF

DEFAULT_MESSAGE_SIZE = 6  # the paper's vhat_j and rate_j; d_j travels with every message
ACTION_KEYS = {"joint_velocity", "message"}
Obs = dict[str, np.ndarray]
Action = dict[str, np.ndarray]


def default_rewards(terms: RewardTerms) -> np.ndarray:
    """(N,): the team's ``-(mean tracking error + stretch)`` plus each arm's
    ``-(tracking error + joint-angle excess)``."""
    tracking = terms.tracking_error_m
    team = sum(tracking.tolist()) / len(tracking) + terms.stretch_m
    return -(team + terms.tracking_error_m + terms.joint_excess_rad)


class CoopTransportParallelEnv(EnvLifecycle, ParallelEnv[str, Obs, Action]):
    """N arms carrying one payload, one agent each (module docstring). ``scenario`` and
    ``overrides`` as for :class:`~iiwa_coop.envs.gym_env.CoopTransportEnv`."""

    metadata: dict[str, Any] = {  # noqa: RUF012 (PettingZoo's class attribute)
        "name": "iiwa_coop_coop_transport_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 30,
    }

    def __init__(
        self,
        scenario: str | os.PathLike[str] | Scenario,
        *,
        message_size: int = DEFAULT_MESSAGE_SIZE,
        reward: Callable[[RewardTerms], np.ndarray] = default_rewards,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        size_ok = isinstance(message_size, int) and not isinstance(message_size, bool)
        if not (size_ok and 0 <= message_size <= MAX_MESSAGE_SIZE):
            raise ConfigError("message_size", message_size, f"an integer in 0..{MAX_MESSAGE_SIZE}")
        s = self._begin(scenario, overrides, render_mode)
        self.message_size, self.reward_of = message_size, reward
        self.metadata = {**self.metadata, "render_fps": steps_per_second(s)}
        self.n_arms = s.arms.count
        self.possible_agents = [f"arm_{i + 1}" for i in range(self.n_arms)]
        self._index = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        schedule = build_schedule(s)
        self.slots = InboxLayout(schedule.message_pairs, self.n_arms)
        self.n_slots = max(1, self.slots.width)  # K, at least one (every shape non-empty)
        self.n_topologies = len(schedule.topologies)
        self._rng: np.random.Generator | None = None  # seeded by the first seeded reset
        # one space object per agent, as PettingZoo requires (kept here, not in a cache
        # that would keep the environment alive)
        spaces_of = [self._spaces(s) for _ in self.possible_agents]
        self._observation_spaces = [observation for observation, _ in spaces_of]
        self._action_spaces = [action for _, action in spaces_of]

    # ---------------------------------------------------------------------- spaces

    def observation_space(self, agent: str) -> spaces.Dict:
        return self._observation_spaces[self._arm(agent)]

    def action_space(self, agent: str) -> spaces.Dict:
        return self._action_spaces[self._arm(agent)]

    def _spaces(self, s: Scenario) -> tuple[spaces.Dict, spaces.Dict]:
        """An agent's observation and action spaces (module docstring)."""
        k, m = self.n_slots, self.message_size
        flag = spaces.Box(0, 1, (1,), np.int8)
        observation = spaces.Dict(
            {
                "q": float_box((ARM_DOF,), joint_bound_rad(s)),
                "qvel": float_box((ARM_DOF,), MAX_JOINT_SPEED_RAD_S),
                "ee_pos": float_box((3,), WORLD_BOUND_M),
                "jac": float_box((3, ARM_DOF), WORLD_BOUND_M),
                "disp": float_box((3,), WORLD_BOUND_M),
                "heard_mask": spaces.Box(0, 1, (k,), np.int8),
                "heard_message": float_box((k, m), np.inf),
                "heard_disp": float_box((k, 3), WORLD_BOUND_M),
                "heard_age": spaces.Box(0, np.iinfo(np.int64).max, (k,), np.int64),
                "restart": flag,
                "leader": flag,
                "command": float_box((9,), WORLD_BOUND_M),
                "topology": spaces.Box(0, self.n_topologies - 1, (1,), np.int64),
            }
        )
        v_min, v_max = s.arms.velocity_limits
        action = spaces.Dict(
            {
                "joint_velocity": spaces.Box(v_min, v_max, (ARM_DOF,), np.float64),
                "message": float_box((m,), np.inf),
            }
        )
        return observation, action

    def neighbours(self, agent: str) -> list[str]:
        """The agents whose messages can reach ``agent``, in its slots' order."""
        return [self.possible_agents[j] for j in self.slots.senders[self._arm(agent)]]

    def _arm(self, agent: str) -> int:
        i = self._index.get(agent)
        if i is None:
            raise UsageError("agent", agent, f"one of {self.possible_agents}")
        return i

    # ---------------------------------------------------------------------- episode

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Obs], dict[str, dict[str, Any]]]:
        self._open()
        seed = checked_seed(seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        episode = self._new_episode(seed, self._rng, "agent_per_arm")
        assert episode.loop.network is not None  # the plan's, for the agents' messages
        self.network = episode.loop.network
        self.agents = list(self.possible_agents)
        self._new_mail()
        self._exchange()
        info = info_of(episode)
        return self._observations(), {a: dict(info) for a in self.agents}

    def _new_mail(self) -> None:
        """The messages sent, by the period they are for, deep enough for any delay; what
        each slot holds; the tags that name a message to the network."""
        n, k, m = self.n_arms, self.n_slots, self.message_size
        faults = self._live().loop.faults
        self._depth = (0 if faults is None else faults.max_delay_steps) + 2
        self._sent = np.zeros((self._depth, n, m))  # [period % depth, sender]: zeros at 0
        self._held_msg = np.zeros((n, k, m))
        self._held_step = np.full((n, k), -1, np.int64)
        self._heard_disp = np.zeros((n, k, 3))
        self._mask = np.zeros((n, k), np.int8)
        self._age = np.zeros((n, k), np.int64)
        self._restart = np.zeros((n, 1), np.int8)
        self._leaders = np.zeros((n, 1), np.int8)
        self._topology = np.zeros((n, 1), np.int64)
        self._command = np.zeros((n, 9))  # (d_0, v_d, a_d) for leaders, zeros otherwise
        self._regular = np.zeros(n, np.bool_)  # no message changed age (no network faults)
        self._tags = np.zeros((n, 3))
        self._tags[:, 0] = np.arange(n)
        self._no_rate = np.zeros((n, 3))  # the network's rate slot, unused here
        self._v_d_prev = np.zeros(3)  # the command node's v_d of the last period
        self._steady: list[Obs] = []  # per agent, the network's flags (_renew_steady)

    def _exchange(self) -> None:
        """The network's delivery for the period now: each message is named by its tag
        (sender, period it is for), its vector looked up in what was sent, its ``d_j`` the
        network's own (so held and delayed messages carry the displacement they left
        with)."""
        episode = self._live()
        step = episode.step
        self._tags[:, 1] = step
        self._disp = episode.seen.ee_pos - episode.ee_pos0
        heard = self.network.exchange(episode.t_s, self._tags, self._disp, self._no_rate)
        d_0, v_d = episode.loop.trajectory.at_step(step)
        irregular = self._regular if heard.irregular is None else heard.irregular
        changed = _heard_into(
            heard.src, heard.dst, heard.sent_vhat, heard.sent_disp, self.slots.index, step,
            self._sent, irregular, heard.leaders, heard.topology_index, d_0, v_d,
            self._v_d_prev, episode.s.control_dt, self._held_msg, self._held_step,
            self._heard_disp, self._mask, self._age, self._restart, self._leaders,
            self._topology, self._command,
        )  # fmt: skip
        if changed or step == 0:
            self._renew_steady()

    def step(
        self, actions: dict[str, Action]
    ) -> tuple[
        dict[str, Obs],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        episode = self._live()
        if not self.agents:
            raise UsageError("step", "after the episode ended", "reset() first")
        diverged = episode.advance(self._joint_velocities(actions, episode.step))
        if not episode.done:  # the period after the last one is never run, nor heard in
            self._exchange()
        else:
            self._disp = episode.seen.ee_pos - episode.ee_pos0
        rewards = checked_rewards(self.reward_of(episode.terms()), (self.n_arms,), episode)
        obs = self._observations()
        info = info_of(episode)
        agents = self.agents
        out = (
            obs,
            dict(zip(agents, rewards.tolist(), strict=True)),
            dict.fromkeys(agents, diverged),
            dict.fromkeys(agents, episode.truncated),
            dict.fromkeys(agents, info),  # one dict, the same for every agent
        )
        if episode.done:
            self.agents = []
        return out

    def _joint_velocities(self, actions: dict[str, Action], step: int) -> np.ndarray:
        """The agents' (N, 7) joint velocities; their messages into what was sent for the
        next period. An agent that does not act sends zeros and commands zeros. When every
        agent acts, in order, with the right keys, its arrays are stacked at once, with the
        checks that :meth:`_checked_actions` makes agent by agent (which names the first
        wrong one)."""
        if not isinstance(actions, Mapping):
            got = f"a {type(actions).__name__}"
            raise UsageError("actions", got, "a dict of agent name -> action dict")
        sent = self._sent[(step + 1) % self._depth]
        if list(actions) == self.possible_agents and all(map(self._keys_ok, actions.values())):
            n, m = self.n_arms, self.message_size
            moves = real_array([a["joint_velocity"] for a in actions.values()])
            messages = real_array([a["message"] for a in actions.values()]) if m else sent
            if _shaped(moves, (n, ARM_DOF)) and _shaped(messages, (n, m)):
                sent[:] = messages
                return moves.astype(np.float64)  # type: ignore[union-attr]
        return self._checked_actions(actions, sent)

    def _keys_ok(self, action: Any) -> bool:
        """An action dict with ``joint_velocity``, ``message`` where ``message_size`` > 0
        (optional otherwise), and nothing else."""
        keys = {"joint_velocity", "message"} if self.message_size else {"joint_velocity"}
        return isinstance(action, Mapping) and keys <= set(action) <= ACTION_KEYS

    def _checked_actions(self, actions: Mapping[str, Action], sent: np.ndarray) -> np.ndarray:
        joint_vel = np.zeros((self.n_arms, ARM_DOF))
        sent[:] = 0.0
        for agent, action in actions.items():
            i = self._arm(agent)
            name = f"actions[{agent!r}]"
            if not self._keys_ok(action):
                got = sorted(action) if isinstance(action, Mapping) else type(action).__name__
                keys = "joint_velocity, message" if self.message_size else "joint_velocity"
                raise UsageError(name, got, f"a dict of {keys}")
            joint_vel[i] = checked_action(
                f"{name}['joint_velocity']", action["joint_velocity"], (ARM_DOF,)
            )
            if self.message_size:
                sent[i] = checked_action(
                    f"{name}['message']", action["message"], (self.message_size,)
                )
        return joint_vel

    def _observations(self) -> dict[str, Obs]:
        """Each agent's observation: its rows of arrays made anew each step, and of the
        network's flags made anew only when they change, read-only (:meth:`_renew_steady`):
        an observation kept stays as it was."""
        episode = self._live()
        seen = episode.seen
        q, qvel, ee_pos, jac, disp, message, heard_disp, command = (
            list(rows)
            for rows in (
                seen.q.copy(),
                episode.joint_speeds(),
                seen.ee_pos.copy(),
                seen.jac.copy(),
                self._disp.copy(),
                self._held_msg.copy(),
                self._heard_disp.copy(),
                self._command.copy(),
            )
        )
        steady = self._steady
        return {
            agent: {
                "q": q[i],
                "qvel": qvel[i],
                "ee_pos": ee_pos[i],
                "jac": jac[i],
                "disp": disp[i],
                "heard_message": message[i],
                "heard_disp": heard_disp[i],
                "command": command[i],
                **steady[i],
            }
            for i, agent in enumerate(self.agents)
        }

    def _renew_steady(self) -> None:
        """Each agent's ``heard_mask``, ``heard_age``, ``restart``, ``leader`` and
        ``topology``: rows of read-only copies, made anew after a change."""
        flags: dict[str, np.ndarray] = {
            "heard_mask": self._mask,
            "heard_age": self._age,
            "restart": self._restart,
            "leader": self._leaders,
            "topology": self._topology,
        }
        rows = {key: _read_only(value.copy()) for key, value in flags.items()}
        self._steady = [{key: value[i] for key, value in rows.items()} for i in range(self.n_arms)]


@njit(cache=True)
def _heard_into(
    src, dst, tags, disps, slot_index, step, sent, irregular, leaders, topology_index, d_0,
    v_d, v_d_prev, dt_s, held_msg, held_step, heard_disp, mask, age, restart, leader,
    topology, command,
):  # fmt: skip
    """What each agent hears in period ``step``: the delivered messages into its slots
    (:func:`_fill_slots`), then its flags and the command (:func:`_period_signals`).
    Returns whether a flag of :meth:`CoopTransportParallelEnv._renew_steady` changed."""
    slots = _fill_slots(
        src, dst, tags, disps, slot_index, step, sent, held_msg, held_step, heard_disp, mask, age
    )
    flags = _period_signals(
        irregular, leaders, topology_index, d_0, v_d, v_d_prev, step == 0, dt_s,
        restart, leader, topology, command,
    )  # fmt: skip
    return slots or flags


@njit(cache=True)
def _fill_slots(
    src, dst, tags, disps, slot_index, step, sent, held_msg, held_step, heard_disp, mask, age
):  # fmt: skip
    """The delivered messages (a :class:`~iiwa_coop.comms.network.Delivery`: message p carries
    row ``src[p]`` of ``tags`` and ``disps``) into the receivers' slots: message p (tag:
    sender, period it is for) fills slot ``slot_index[sender, dst[p]]``; its vector is
    looked up in ``sent`` (by period, modulo the ring's depth) when it is new to the slot,
    else the one held is kept. Slots with no message this period are emptied (zeros,
    held_step -1). Returns whether ``mask`` or ``age`` changed."""
    depth = sent.shape[0]
    changed = False
    for p in range(dst.size):
        row = src[p]
        sender, sent_for = int(tags[row, 0]), int(tags[row, 1])
        i = dst[p]
        k = slot_index[sender, i]
        if held_step[i, k] != sent_for:
            held_msg[i, k] = sent[sent_for % depth, sender]
            held_step[i, k] = sent_for
        heard_disp[i, k] = disps[row]
        changed |= mask[i, k] == 0 or age[i, k] != step - sent_for
        age[i, k] = step - sent_for
        mask[i, k] = 2  # delivered now; 1 again below
    for i in range(mask.shape[0]):
        for k in range(mask.shape[1]):
            if mask[i, k] == 2:
                mask[i, k] = 1
            else:
                changed |= mask[i, k] == 1
                mask[i, k] = 0
                held_step[i, k] = -1
                held_msg[i, k] = 0.0
                heard_disp[i, k] = 0.0
                age[i, k] = 0
    return changed


@njit(cache=True)
def _period_signals(
    irregular, leaders, topology_index, d_0, v_d, v_d_prev, first, dt_s,
    restart, leader, topology, command,
):  # fmt: skip
    """Per arm: the network's restart flag, whether it is a leader, the graph in force,
    and, for leaders, the command node's ``(d_0, v_d, a_d)`` with ``a_d = (v_d - v_d_prev)
    / dt`` (zeros in the first period; :func:`iiwa_coop.control.controller.command_rate`), zeros
    for the others. Keeps ``v_d`` in ``v_d_prev`` for the next period. Returns whether
    ``restart``, ``leader`` or ``topology`` changed."""
    changed = False
    for i in range(leader.shape[0]):
        restart_i = 1 if irregular.size and irregular[i] else 0
        leader_i = 1 if leaders[i] else 0
        changed |= restart[i, 0] != restart_i or leader[i, 0] != leader_i
        changed |= topology[i, 0] != topology_index
        restart[i, 0], leader[i, 0], topology[i, 0] = restart_i, leader_i, topology_index
        for r in range(3):
            if leaders[i]:
                command[i, r] = d_0[r]
                command[i, 3 + r] = v_d[r]
                command[i, 6 + r] = 0.0 if first else (v_d[r] - v_d_prev[r]) / dt_s
            else:
                command[i, r] = command[i, 3 + r] = command[i, 6 + r] = 0.0
    v_d_prev[:] = v_d
    return changed


def _shaped(a: np.ndarray | None, shape: tuple[int, ...]) -> bool:
    return a is not None and a.shape == shape


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a
