"""The native vector environment: K episodes of ``iiwa_coop/CoopTransport-v0`` stepped
together, ``gymnasium.make_vec("iiwa_coop/CoopTransport-v0", num_envs=K, scenario=...)``.

Each sub-environment is a :class:`~iiwa_coop.envs.gym_env.CoopTransportEnv` and equals
one made alone, to the bit, under the same seed and actions: observations, rewards,
``terminated``, ``truncated`` and ``info`` are those of Gymnasium's
:class:`~gymnasium.vector.SyncVectorEnv` over the same environments (tests/test_vector_env.py).
``reset(seed=s)`` seeds sub-environment i with ``s + i``; autoreset is Gymnasium's default,
:attr:`~gymnasium.vector.AutoresetMode.NEXT_STEP`: the step after a sub-environment ended
resets it (``reset()`` without a seed: the next one its generator draws) and returns its
first observation, reward 0, neither terminated nor truncated. ``info`` is Gymnasium's
vector convention, each key with its ``_key`` mask.

One compiled call (:func:`~iiwa_coop.envs.vector_kernel.step_episodes`) steps every
sub-environment it covers: ``action_space="joint_velocity"`` without faults, without
``controller.avoidance``, with MuJoCo's C API usable from compiled code
(:func:`~iiwa_coop.run.compiled.c_api_ready`). The others, the first step of each episode
(which starts its recorder), a step the kernel leaves to Python (a non-finite or, kinematic,
too fast action; a physics row whose welds need the general path) and the ``task`` action
(its recurrent network runs per sub-environment) step through the single environment's
own ``step``, in Python. A custom ``reward=`` is called per sub-environment with its
:class:`~iiwa_coop.envs.episode.RewardTerms`. Every step is recorded as the single
environment records it: ``env.envs[i].episode.rollout()`` is sub-environment i's episode.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from iiwa_coop.config import Scenario
from iiwa_coop.envs.episode import RewardTerms, checked_rewards
from iiwa_coop.envs.gym_env import (
    ActionKind,
    CoopTransportEnv,
    Observation,
    checked_action,
    default_reward,
)
from iiwa_coop.envs.vector_kernel import (
    LEFT,
    SENSING_FAILED,
    Shared,
    empty_batch,
    episode_addresses,
    kinematics_twin,
    path_table,
    shared_of,
    shares,
    step_episodes,
    twin_problem,
)
from iiwa_coop.errors import ConfigError, SimulationError, UsageError
from iiwa_coop.run.compiled import c_api_ready

OBSERVATION_KEYS = ("q", "qvel", "ee_pos", "jac", "payload_pos", "payload_quat", "r_d", "v_d")


class CoopTransportVectorEnv(VectorEnv):
    """``num_envs`` sub-environments of ``scenario`` (module docstring); the other
    arguments are :class:`~iiwa_coop.envs.gym_env.CoopTransportEnv`'s, given to each.

    While the kernel steps a sub-environment, its episode's Python counters (the period,
    the recorder's rows, the last action) lag behind; :attr:`envs` brings them up to date,
    so that what a sub-environment's ``episode`` says is what its own steps would say.
    Step the sub-environments only through this environment."""

    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int,
        scenario: str | os.PathLike[str] | Scenario,
        *,
        action_space: ActionKind = "joint_velocity",
        reward: Callable[[RewardTerms], float] = default_reward,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ConfigError("num_envs", num_envs, "a positive integer")
        self._envs = [
            CoopTransportEnv(
                scenario,
                action_space=action_space,
                reward=reward,
                render_mode=render_mode,
                **overrides,
            )
            for _ in range(num_envs)
        ]
        first = self._envs[0]
        self.num_envs, self.render_mode = num_envs, render_mode
        self.metadata = {**first.metadata, **self.metadata}
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(first.observation_space, num_envs)
        self.action_space = batch_space(first.action_space, num_envs)
        s = first.scenario
        self._dt_s, self._every = s.control_dt, s.output.record_every
        self._joint_limits = (float(s.arms.joint_limits[0]), float(s.arms.joint_limits[1]))
        self._compiled = action_space == "joint_velocity" and c_api_ready()
        self._default_reward = reward is default_reward
        self._out = empty_batch(num_envs, s.arms.count)
        self._steps, self._rows = np.zeros(num_envs, np.int64), np.zeros(num_envs, np.int64)
        self._n_steps = np.zeros(num_envs, np.int64)
        self._load_share_n = np.zeros(num_envs)
        self._joint_vel = np.zeros((num_envs, s.arms.count, 7))  # the last action the kernel ran
        self._shared: Shared | None = None  # what the kernel reads of every episode
        self._addresses = np.zeros((num_envs, 0), np.int64)  # each episode's, as it reads it
        self._kept: list[Any] = [None] * num_envs  # what those addresses point into
        self._hide_geoms: bool | None = None  # the kernel's kinematics (checked once)
        self._path: tuple[np.ndarray, np.ndarray] | None = None
        self._covered = np.zeros(num_envs, np.bool_)  # the kernel's state is current
        self._stale = np.zeros(num_envs, np.bool_)  # the episode's counters lag behind
        self._autoreset = np.zeros(num_envs, np.bool_)
        self._rewards = np.zeros(num_envs)
        self._terminated = np.zeros(num_envs, np.bool_)
        self._truncated = np.zeros(num_envs, np.bool_)
        self._messages: dict[int, str] = {}
        self._everyone = np.ones(num_envs, np.bool_)  # the mask of a key every info has
        self.steps_compiled = 0  # sub-environment steps the kernel ran

    @property
    def envs(self) -> list[CoopTransportEnv]:
        """The sub-environments, their episodes up to date."""
        for i in np.flatnonzero(self._stale):
            self._sync(int(i))
        return self._envs

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Observation, dict[str, Any]]:
        """Every sub-environment reset, i with ``seed + i`` (or ``seed[i]`` of a list);
        ``options`` go to each (a partial reset, ``reset_mask``, is not offered)."""
        if options is not None and "reset_mask" in options:
            raise UsageError("reset(options=...)", "reset_mask", "every sub-environment reset")
        seeds = self._seeds(seed)
        if isinstance(seed, int):
            super().reset(seed=seed)
        self._stale[:] = False
        infos: dict[str, Any] = {}
        for i, env in enumerate(self._envs):
            obs, info = env.reset(seed=seeds[i], options=options)
            self._after_python(i, obs)
            infos = self._add_info(infos, info, i)
        self._autoreset[:] = False
        return self._observation(), infos

    def _seeds(self, seed: int | list[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int) and not isinstance(seed, bool):
            return [seed + i for i in range(self.num_envs)]
        if isinstance(seed, list | tuple) and len(seed) == self.num_envs:
            return list(seed)
        raise UsageError("reset(seed=...)", seed, f"None, an int, or a list of {self.num_envs}")

    def step(
        self, actions: np.ndarray
    ) -> tuple[Observation, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period of every sub-environment (or its reset, the step after it
        ended); ``actions`` (K, *single action shape*)."""
        if self.closed:
            raise UsageError("step", "after close()", "a new vector environment")
        shape = self.action_space.shape or ()
        if not (type(actions) is np.ndarray and actions.dtype == np.float64):
            actions = checked_action("actions", actions, shape)
        elif actions.shape != shape:
            raise UsageError("actions", f"shape {actions.shape}", f"shape {shape}")
        actions = np.ascontiguousarray(actions)
        resetting = self._autoreset.copy()
        self._messages = {}
        ran = self._run_kernel(actions, resetting)
        stepped_python = {}
        for i in np.flatnonzero(~ran).tolist():
            env = self._envs[i]
            if resetting[i]:
                self._stale[i] = False  # the episode that ended is left as it was
                obs, info = env.reset()
                self._rewards[i], self._terminated[i], self._truncated[i] = 0.0, False, False
            else:
                self._sync(i)
                obs, reward, terminated, truncated, info = env.step(actions[i])
                self._rewards[i], self._terminated[i], self._truncated[i] = (
                    reward, terminated, truncated
                )  # fmt: skip
                stepped_python[i] = info["terms"]
            if "message" in info:
                self._messages[i] = info["message"]
            self._after_python(i, obs)
        self._autoreset = self._terminated | self._truncated
        return (
            self._observation(),
            self._rewards.copy(),
            self._terminated.copy(),
            self._truncated.copy(),
            self._info(~resetting, stepped_python),
        )

    def _run_kernel(self, actions: np.ndarray, resetting: np.ndarray) -> np.ndarray:
        """The compiled step of every sub-environment it covers now, and what follows it
        for those it ran (their rewards, ends, last actions); returns which ran."""
        run = self._covered & ~resetting
        if not run.any():
            return run
        out = self._out
        out.how[:] = LEFT
        assert self._shared is not None and self._path is not None
        step_episodes(
            self._shared, self._addresses, self._load_share_n, run, actions, self._steps,
            self._rows, self._every, self._dt_s, *self._path, self._joint_limits, out,
        )  # fmt: skip
        ran = run & (out.how != LEFT)
        self.steps_compiled += int(np.count_nonzero(ran))
        np.copyto(self._joint_vel, actions, where=ran[:, None, None])
        self._stale |= ran
        self._terminated &= ~ran
        np.copyto(self._truncated, self._steps >= self._n_steps, where=ran)
        for i in np.flatnonzero(ran & (out.how == SENSING_FAILED)).tolist():
            self._messages_on_failure(i)
        if self._default_reward:
            np.copyto(self._rewards, out.reward, where=ran)
        else:
            for i in np.flatnonzero(ran).tolist():
                self._rewards[i] = self._custom_reward(i)
        self._covered &= ~(ran & (self._terminated | self._truncated))
        return ran

    def _messages_on_failure(self, i: int) -> None:
        """Sub-environment ``i``'s sensing failed after the kernel's step: the loop's own
        checks give the episode's message, as its own step would."""
        self._sync(i)
        episode = self._envs[i].episode
        assert episode is not None
        try:
            episode.loop._sense(episode.t_s)
        except SimulationError as err:
            episode.message = str(err)
        episode.done = True
        self._messages[i] = episode.message
        self._terminated[i], self._truncated[i] = True, False

    def _custom_reward(self, i: int) -> float:
        env, out = self._envs[i], self._out
        terms = RewardTerms(
            out.tracking_m[i].copy(), float(out.stretch_m[i]), out.excess_rad[i].copy()
        )
        episode = env.episode
        assert episode is not None
        return float(checked_rewards(env.reward_of(terms), (), episode))

    def _sync(self, i: int) -> None:
        """Sub-environment ``i``'s episode brought up to the kernel's steps."""
        if not self._stale[i]:
            return
        episode = self._envs[i].episode
        assert episode is not None
        episode.step = episode.loop.step = int(self._steps[i])
        episode.loop.rec.rows = int(self._rows[i])
        episode.joint_vel = self._joint_vel[i].copy()
        episode.done = bool(episode.message) or episode.step >= episode.n_steps
        if not episode.loop.physics:  # what the kernel left out (vector_kernel's docstring)
            mujoco.mj_kinematics(episode.scene.model, episode.loop.data)
            mujoco.mj_comPos(episode.scene.model, episode.loop.data)
        self._stale[i] = False

    def _after_python(self, i: int, obs: Observation) -> None:
        """Sub-environment ``i`` after its own ``reset`` or ``step``: its observation, and
        its episode into the kernel's list where the kernel covers it."""
        out = self._out
        for key in OBSERVATION_KEYS:
            getattr(out, key)[i] = obs[key]
        self._covered[i] = False
        episode = self._envs[i].episode
        if episode is None:
            return
        self._steps[i] = episode.step
        if not self._compiled or episode.done:
            return
        found = episode_addresses(episode)
        if found is None:
            return
        if self._kept[i] is None or self._kept[i][0] is not episode:  # a new episode
            shared = shared_of(episode, self._geoms_hidden(episode))
            if self._shared is None:
                self._shared, self._path = shared, path_table(episode)
            if not shares(self._shared, shared):
                return
        row, home = found
        if self._addresses.shape[1] == 0:  # the first: every episode's row is as wide
            self._addresses = np.zeros((self.num_envs, row.size), np.int64)
        self._addresses[i], self._kept[i] = row, (episode, home)
        self._covered[i], self._rows[i] = True, episode.loop.rec.rows
        self._n_steps[i], self._load_share_n[i] = episode.n_steps, episode.scene.load_share_n

    def _geoms_hidden(self, episode: Any) -> bool:
        """Whether the kernel's kinematics leave the geoms' poses (kinematic mode, where
        :func:`~iiwa_coop.envs.vector_kernel.twin_problem` finds nothing, checked on the
        first episode; else one warning)."""
        if self._hide_geoms is None and not episode.loop.physics:
            model = episode.scene.model
            problem = twin_problem(model, kinematics_twin(model), episode.loop.data)
            if problem is not None:
                warnings.warn(
                    f"the vector environment poses every geom: {problem}",
                    RuntimeWarning,
                    stacklevel=3,
                )
            self._hide_geoms = problem is None
        return bool(self._hide_geoms) and not episode.loop.physics

    def _observation(self) -> Observation:
        out = self._out
        return {key: getattr(out, key).copy() for key in OBSERVATION_KEYS}

    def _info(self, stepped: np.ndarray, python_terms: dict[int, dict]) -> dict[str, Any]:
        """The step's ``info`` in Gymnasium's vector form (as
        :meth:`~gymnasium.vector.VectorEnv._add_info` gathers the single environments'):
        ``t_s``, ``step``, ``message`` where one ended so, and ``terms`` where it stepped."""
        out, k = self._out, self.num_envs
        info: dict[str, Any] = {
            "t_s": self._steps * self._dt_s,
            "_t_s": self._everyone.copy(),
            "step": self._steps.copy(),
            "_step": self._everyone.copy(),
        }
        if self._messages:
            messages, has = np.full(k, None, object), np.zeros(k, np.bool_)
            for i, message in self._messages.items():
                messages[i], has[i] = message, True
            info["message"], info["_message"] = messages, has
        if stepped.any():
            terms = {
                "tracking_error_m": out.tracking_m.copy(),
                "stretch_m": out.stretch_m.copy(),
                "joint_excess_rad": out.excess_rad.copy(),
            }
            for i, python in python_terms.items():
                for key, values in terms.items():
                    values[i] = python[key]
            batched: dict[str, Any] = {}
            for key, values in terms.items():
                values[~stepped] = 0.0
                batched[key], batched[f"_{key}"] = values, stepped.copy()
            info["terms"], info["_terms"] = batched, stepped.copy()
        return info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Each sub-environment's frame (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        frames = [env.render() for env in self.envs]
        return tuple(frame for frame in frames if frame is not None)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self._envs:
            env.close()
