"""The Gymnasium environment: one agent commands every arm (``iiwa_coop/CoopTransport-v0``).

A step is one control period of the scenario (``control_dt``), run by the same code as
``iiwa-coop run`` (:mod:`iiwa_coop.envs.episode`). The action is

- ``action_space="joint_velocity"`` (default): the (N, 7) joint-velocity targets, rad/s,
  in the Box of ``arms.velocity_limits`` (not clipped: a target outside them is sent as it
  is, and counted by the run's ``joint_velocity_excess_max_rad_s``);
- ``action_space="task"``: each arm's task velocity ``u_i`` (N, 3), m/s, in
  +-``TASK_SPEED_LIMIT_M_S``, turned into joint velocities by the paper's QP (12) with the
  bounds (12c), solved by the recurrent network (16) over the period (its state carried
  from period to period, as in the paper's controller).

The observation (a ``Dict``, float64, world frame) holds the arms' joint angles ``q`` and
speeds ``qvel`` (N, 7) (measured in physics mode; the last targets in kinematic mode), the
flange positions ``ee_pos`` (N, 3) and translational Jacobians ``jac`` (N, 3, 7) (as the
arms measure them, sensor faults included), the payload's pose ``payload_pos`` (3,) and
``payload_quat`` (4,), and the desired displacement ``r_d`` = ``d_0(t)`` and velocity ``v_d``
(3,) of the period now. Its Boxes are loose physical bounds (``WORLD_BOUND_M``).

The default reward of a step (:func:`default_reward`, from the state the step reached) is
``-(mean_i |d_i - d_0| + stretch + sum of joint-angle excess)``, in metres and radians,
weights 1: the team's tracking error, the welds' stretch (the largest change of a flange
pair's distance) and how far joints are past ``arms.joint_limits``. ``reward=`` takes any
callable of :class:`~iiwa_coop.envs.episode.RewardTerms` to a float instead.

``terminated`` is True when the state diverges (a MuJoCo warning, a NaN, an exploding
speed, a non-finite action: ``info["message"]`` says which); ``truncated`` once
``duration`` is simulated. ``reset(seed=s)`` runs the scenario with ``seed: s`` (it drives
the placement jitter, the initial joints, the reachable start and random faults), bit for
bit the same every time; ``reset()`` first runs the scenario's own seed, and after a seeded
reset draws the next one from the environment's generator.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from iiwa_coop.config import Scenario
from iiwa_coop.control.qp import (
    FEASIBILITY_TOL,
    ArmQPs,
    centring_term,
    qp_checks,
    scalar_bounds_into,
)
from iiwa_coop.control.rnn import PAPER, ProjectionRNN, Resolution
from iiwa_coop.envs.episode import EnvLifecycle, RewardTerms, checked_rewards, checked_seed, info_of
from iiwa_coop.errors import ConfigError, UsageError
from iiwa_coop.run.sim import MAX_JOINT_SPEED_RAD_S
from iiwa_coop.world.arm import ARM_DOF

TASK_SPEED_LIMIT_M_S = 1.0  # the task action's Box
# The observation's Boxes: joint angles as joint_bound_rad says, speeds within the loop's
# divergence check (MAX_JOINT_SPEED_RAD_S); positions (m), Jacobians (m/rad)
# and path velocities (m/s) within this loose bound.
WORLD_BOUND_M = 10.0
ActionKind = Literal["joint_velocity", "task"]
Observation = dict[str, np.ndarray]


def default_reward(terms: RewardTerms) -> float:
    """``-(mean tracking error + stretch + joint-angle excess)``, metres and radians."""
    tracking, excess = terms.tracking_error_m.tolist(), terms.joint_excess_rad.tolist()
    return -(sum(tracking) / len(tracking) + terms.stretch_m + sum(excess))


def steps_per_second(s: Scenario) -> int:
    """Environment steps per simulated second: the ``render_fps`` at which a frame per
    step plays in real time."""
    return round(1.0 / s.control_dt)


def joint_bound_rad(s: Scenario) -> float:
    """The joint angles' Box: within +-pi in physics (MuJoCo's joint ranges, at most
    +-175 deg), unbounded in kinematic mode (the integrated angles have no hard stop)."""
    return np.pi if s.mode == "physics" else np.inf


def checked_action(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float64 array of ``shape``: real numbers (integers or floats), never
    coerced from complex numbers, strings or booleans; UsageError naming ``name`` otherwise."""
    array = real_array(value)
    if array is None:
        try:
            got = f"dtype {np.asarray(value).dtype}"
        except (TypeError, ValueError):  # a ragged list
            got = f"a {type(value).__name__}"
        raise UsageError(name, got, f"real numbers in shape {shape}")
    if array.shape != shape:
        raise UsageError(name, f"shape {array.shape}", f"shape {shape}")
    return array.astype(np.float64, copy=False)


def real_array(value: Any) -> np.ndarray | None:
    """``value`` as an array of integers or floats, or None (complex numbers, strings,
    booleans, objects, ragged lists)."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        return None
    return array if array.dtype.kind in "fiu" else None


def float_box(shape: tuple[int, ...], bound: float, high: float | None = None) -> spaces.Box:
    """A float64 Box of ``[-bound, bound]``, or ``[bound, high]``."""
    low, high = (-bound, bound) if high is None else (bound, high)
    return spaces.Box(low, high, shape, np.float64)


class CoopTransportEnv(EnvLifecycle, gym.Env[Observation, np.ndarray]):
    """N iiwa arms carrying one payload along the scenario's path (module docstring).

    ``scenario``: a YAML path or a :class:`~iiwa_coop.config.Scenario`; ``overrides`` as
    ``--set`` (``duration=2.0``, ``arms__count=3``)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}  # noqa: RUF012

    def __init__(
        self,
        scenario: str | os.PathLike[str] | Scenario,
        *,
        action_space: ActionKind = "joint_velocity",
        reward: Callable[[RewardTerms], float] = default_reward,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if action_space not in ("joint_velocity", "task"):
            raise ConfigError("action_space", action_space, "joint_velocity or task")
        s = self._begin(scenario, overrides, render_mode)
        self.action_kind, self.reward_of = action_space, reward
        self.metadata = {**self.metadata, "render_fps": steps_per_second(s)}
        n = s.arms.count
        if action_space == "task":
            self._action_shape: tuple[int, ...] = (n, 3)
            self.action_space = float_box(self._action_shape, TASK_SPEED_LIMIT_M_S)
        else:
            self._action_shape = (n, ARM_DOF)
            self.action_space = float_box(self._action_shape, *s.arms.velocity_limits)
        self.observation_space: spaces.Dict = spaces.Dict(  # type: ignore[assignment]
            {
                "q": float_box((n, ARM_DOF), joint_bound_rad(s)),
                "qvel": float_box((n, ARM_DOF), MAX_JOINT_SPEED_RAD_S),
                "ee_pos": float_box((n, 3), WORLD_BOUND_M),
                "jac": float_box((n, 3, ARM_DOF), WORLD_BOUND_M),
                "payload_pos": float_box((3,), WORLD_BOUND_M),
                "payload_quat": float_box((4,), 1.0),
                "r_d": float_box((3,), WORLD_BOUND_M),
                "v_d": float_box((3,), WORLD_BOUND_M),
            }
        )
        self._rnn: ProjectionRNN | None = None
        self._resolution = PAPER
        self._least_squares = np.zeros(n, np.bool_)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Observation, dict[str, Any]]:
        self._open()
        seed = checked_seed(seed)
        super().reset(seed=seed)
        episode = self._new_episode(seed, self.np_random)
        s = episode.s
        if self.action_kind == "task":
            c = s.controller
            self._resolution = Resolution(
                c.redundancy, c.centring_gain, c.infeasible, c.least_squares_leak
            )
            self._rnn = ProjectionRNN(s.arms.count, c.eps, c.rnn_step, resolution=self._resolution)
            self._least_squares = np.zeros(s.arms.count, np.bool_)
        return self._observe(), info_of(episode)

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]:
        episode = self._live()
        action = checked_action("action", action, self._action_shape)
        if self._rnn is not None and not np.isfinite(action).all():
            arm = int(np.argmin(np.isfinite(action).all(axis=1)))
            diverged = episode.stop(f"a non-finite task velocity for arm {arm + 1}")
        else:
            diverged = episode.advance(self._joint_velocities(action))
        terms = episode.terms()
        reward = float(checked_rewards(self.reward_of(terms), (), episode))
        info = info_of(episode) | {"terms": terms.as_info()}
        return self._observe(), reward, diverged, episode.truncated, info

    def _joint_velocities(self, action: np.ndarray) -> np.ndarray:
        """The action as (N, 7) targets: as given, or for ``task`` through the QP (12) with
        the scenario's ``controller.redundancy`` and ``controller.infeasible`` (an arm whose
        QP was certified infeasible runs the least-squares form the next period, as in the
        paper's controller)."""
        if self._rnn is None:
            return action
        episode = self._live()
        s, seen = episode.s, episode.seen
        (q_min, q_max), (v_min, v_max) = s.arms.joint_limits, s.arms.velocity_limits
        lo, hi = np.empty_like(seen.q), np.empty_like(seen.q)
        scalar_bounds_into(seen.q, q_min, q_max, v_min, v_max, s.controller.alpha, lo, hi)  # (12c)
        resolution = self._resolution
        linear = None
        if resolution.redundancy == "centring":
            linear = centring_term(seen.q, q_min, q_max, resolution.centring_gain)
        qps = ArmQPs(seen.jac, action, lo, hi, linear)
        x = self._rnn.advance(qps, s.control_dt, self._least_squares).copy()
        if resolution.infeasible == "least_squares":
            self._least_squares[:] = qp_checks(qps, x, FEASIBILITY_TOL)[1]
        return x

    def _observe(self) -> Observation:
        episode = self._live()
        seen = episode.seen
        payload_pos, payload_quat = episode.payload_pose()
        r_d, v_d = episode.desired()
        return {
            "q": seen.q.copy(),
            "qvel": episode.joint_speeds(),
            "ee_pos": seen.ee_pos.copy(),
            "jac": seen.jac.copy(),
            "payload_pos": payload_pos,
            "payload_quat": payload_quat,
            "r_d": r_d,
            "v_d": v_d,
        }
