"""What both environments share: the scenario and its seeds, one episode stepped period by
period through the run's own loop, the reward's terms and the offscreen view.

An episode is a :class:`~iiwa_coop.run.sim.Simulation` of an assembled plan
(:func:`~iiwa_coop.run.assemble.assemble`, the agents commanding) driven from outside: ``reset``
builds the loop and takes the first half of period 0
(:meth:`~iiwa_coop.run.sim.Simulation.sense_period`); each ``step`` hands the agents' joint
velocities to the second half (:meth:`~iiwa_coop.run.sim.Simulation.finish_period`) and then
senses the next period. The physics, the kinematic mode, the faults and the recorded rows
are the run's, so an episode's
:meth:`Episode.rollout` has the run's metrics (:func:`iiwa_coop.results.metrics.summarize`).
"""

from __future__ import annotations

import json
import math
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from iiwa_coop.config import Scenario
from iiwa_coop.config.load import apply_override, parse_scenario, read_yaml
from iiwa_coop.errors import (
    ConfigError,
    EnvironmentProblem,
    IiwaCoopError,
    SimulationError,
    UsageError,
)
from iiwa_coop.jit import njit
from iiwa_coop.results.camera import AUTO_CAMERA, framed_camera, named_camera
from iiwa_coop.results.render import (
    DESIRED_RGBA,
    DESIRED_WIDTH_PX,
    PAYLOAD_ALPHA,
    PAYLOAD_OWNER,
    OffscreenRenderer,
    add_polyline,
    check_camera,
    geom_owners,
    no_gl_reason,
    render_model,
    set_replay_state,
)
from iiwa_coop.results.rollout import Rollout, Status, completion_warnings
from iiwa_coop.run.assemble import CommandedBy, assemble, build_scene_checked
from iiwa_coop.run.sim import Simulation
from iiwa_coop.world.arm import ARM_DOF
from iiwa_coop.world.scene import Scene

PATH_POINTS = 200  # samples of the desired path drawn in a frame
SEED_LIMIT = 2**31  # scenario seeds drawn by reset(seed=None) after a seeded reset


class ScenarioSource:
    """A scenario file or :class:`~iiwa_coop.config.Scenario` with overrides, validated
    once per seed. ``overrides``: keys as for ``--set`` (``controller.k``), or with ``__``
    for the dots (``controller__k=20``, as a Python keyword), values as Python objects;
    a bad one raises :class:`~iiwa_coop.errors.ConfigError` naming it."""

    def __init__(self, scenario: str | os.PathLike[str] | Scenario, overrides: Mapping) -> None:
        if isinstance(scenario, Scenario):
            self.raw = scenario.model_dump(mode="json", by_alias=True)
        else:
            self.raw = read_yaml(scenario)
        for key, value in overrides.items():
            name = key.replace("__", ".")
            try:
                text = json.dumps(value, default=_plain)
            except (TypeError, ValueError):  # an object, bytes, a circular list
                valid = "a YAML value (a number, string, bool, None, or a list or dict of them)"
                raise ConfigError(name, f"type {type(value).__name__}", valid) from None
            apply_override(self.raw, f"{name}={text}")
        self.base, self.warnings = parse_scenario(self.raw)
        if self.base.controller.task != "position":
            valid = "position (the environments cover the position task only)"
            raise ConfigError("controller.task", self.base.controller.task, valid)
        self._scenes: dict[int, tuple[Scenario, Scene]] = {}

    def at_seed(self, seed: int, rendered: bool = False) -> tuple[Scenario, Scene]:
        """The scenario with ``seed`` (placement jitter, initial joints, reachable start,
        random faults) and its compiled scene; the last one is kept. ``rendered``: the
        scene's ``output.camera`` checked too (ConfigError)."""
        if seed not in self._scenes:
            s = self.base
            if seed != s.seed:
                s = parse_scenario(self.raw | {"seed": seed})[0]
            self._scenes = {seed: (s, build_scene_checked(s))}
        s, scene = self._scenes[seed]
        if rendered:
            check_camera(scene.model, s.output.camera)
        return s, scene


def _plain(value: Any) -> Any:
    """A numpy scalar or array as the Python value an override's JSON can hold."""
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not a YAML value")


def checked_seed(seed: Any) -> int | None:
    """``reset(seed=...)``: None, or an integer >= 0 (the scenario's ``seed``); UsageError
    otherwise (a float, a string, a bool, a negative number)."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise UsageError("reset(seed=...)", seed, "None or an integer >= 0")
    return int(seed)


def checked_rewards(rewards: Any, shape: tuple[int, ...], episode: Episode) -> np.ndarray:
    """What ``reward(terms)`` returned, as float64 of ``shape``: UsageError for another
    shape, a value that is not a real number, or one that is not finite while the state has
    not diverged (a diverged step's reward is whatever the terms gave; ``terminated`` and
    ``info["message"]`` say why)."""
    try:
        values = np.asarray(rewards)
    except (TypeError, ValueError):
        values = np.asarray(None)
    if values.dtype.kind not in "fiu" or values.shape != shape:
        got = f"a {type(rewards).__name__} of dtype {values.dtype}, shape {values.shape}"
        raise UsageError("reward(terms)", got, f"real numbers in shape {shape}")
    values = values.astype(np.float64)
    if not episode.message and not np.isfinite(values).all():
        raise UsageError("reward(terms)", values.tolist(), "finite numbers")
    return values


def next_seed(rng: np.random.Generator) -> int:
    """A scenario seed drawn from the environment's generator."""
    return int(rng.integers(SEED_LIMIT))


@dataclass(frozen=True)
class RewardTerms:
    """What a period left, for the reward (true state, after the step; metres, radians):
    ``tracking_error_m`` (N,) ``|d_i - d_0|``; ``stretch_m`` the largest change of a flange
    pair's distance since the start (what the welds stretch, as the run's ``stretch_max_m``);
    ``joint_excess_rad`` (N,) the sum over an arm's joints of how far they are past
    ``arms.joint_limits``."""

    tracking_error_m: np.ndarray
    stretch_m: float
    joint_excess_rad: np.ndarray

    def as_info(self) -> dict[str, Any]:
        return {
            "tracking_error_m": self.tracking_error_m,
            "stretch_m": self.stretch_m,
            "joint_excess_rad": self.joint_excess_rad,
        }


@njit(cache=True)
def reward_terms_into(ee, ee0, d_0, dist0, q, q_min, q_max, tracking, excess):
    """:class:`RewardTerms` into ``tracking`` and ``excess`` (N,); returns the stretch."""
    n = ee.shape[0]
    for i in range(n):
        acc = 0.0
        for r in range(3):
            gap = ee[i, r] - ee0[i, r] - d_0[r]
            acc += gap * gap
        tracking[i] = math.sqrt(acc)
        past = 0.0
        for j in range(q.shape[1]):
            past += max(q[i, j] - q_max, q_min - q[i, j], 0.0)
        excess[i] = past
    stretch = 0.0
    for i in range(n):
        for k in range(i + 1, n):
            acc = 0.0
            for r in range(3):
                gap = ee[i, r] - ee[k, r]
                acc += gap * gap
            stretch = max(stretch, abs(math.sqrt(acc) - dist0[i, k]))
    return stretch


class Episode:
    """One episode: ``scenario`` in ``scene`` with the agents commanding (``commanded_by``:
    one agent, or one per arm whose messages go through the plan's ``network``)."""

    def __init__(self, s: Scenario, scene: Scene, commanded_by: CommandedBy = "one_agent") -> None:
        self.s, self.scene = s, scene
        self.loop = Simulation(assemble(s, scene=scene, commanded_by=commanded_by))
        self.n_arms, self.n_steps = scene.n_arms, self.loop.n_control
        self.step = 0
        self.done = False
        self.message = ""
        self.ee_pos0 = self.loop.sensing.ee_pos.copy()  # true, at the start
        self.dist0 = _pair_distances(self.ee_pos0)
        self.joint_vel = np.zeros((self.n_arms, ARM_DOF))  # the last target
        body = scene.payload_body_id
        self._payload_pos = self.loop.data.xpos[body]  # views: MuJoCo's pose now
        self._payload_quat = self.loop.data.xquat[body]
        self.seen = self.loop.sense_period(0)

    @property
    def t_s(self) -> float:
        return self.step * self.s.control_dt

    def advance(self, joint_vel: np.ndarray) -> bool:
        """Period ``self.step`` with the targets ``joint_vel`` (N, 7), then the next one's
        sensing. Returns True if the state diverged (``message`` says how)."""
        if self.done:
            raise UsageError("step", "after the episode ended", "reset() first")
        loop, every = self.loop, self.s.output.record_every
        try:
            self.joint_vel = loop.finish_period(self.step, joint_vel, self.step % every == 0)
            self.step += 1
            loop.step = self.step
            self.seen = loop.sense_period(self.step)
        except SimulationError as err:
            self.message = str(err)
        except (IiwaCoopError, np.linalg.LinAlgError, FloatingPointError) as err:
            self.message = loop.controller_failure(err)
        self.done = bool(self.message) or self.step >= self.n_steps
        return bool(self.message)

    def stop(self, message: str) -> bool:
        """End the episode as diverged without running a period (an action that cannot
        be turned into a command); returns True, as :meth:`advance` does for a divergence."""
        if self.done:
            raise UsageError("step", "after the episode ended", "reset() first")
        self.message, self.done = message, True
        return True

    @property
    def truncated(self) -> bool:
        return self.step >= self.n_steps and not self.message

    def joint_speeds(self) -> np.ndarray:
        """(N, 7) measured joint speeds (physics), or the last targets (kinematic)."""
        if self.loop.physics:
            return self.loop.data.qvel[self.scene.dof_adr]
        return self.joint_vel.copy()

    def payload_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and quaternion (4,): MuJoCo's (physics) or, kinematic, the home
        pose moved by the arms' mean flange displacement (as the video shows it)."""
        if self.loop.physics:
            return self._payload_pos.copy(), self._payload_quat.copy()
        home = self.scene.model.key("home").qpos
        adr = self.scene.payload_qpos_adr
        pos = home[adr : adr + 3] + (self.loop.sensing.ee_pos - self.ee_pos0).mean(axis=0)
        return pos, home[adr + 3 : adr + 7].copy()

    def desired(self) -> tuple[np.ndarray, np.ndarray]:
        """``d_0`` and ``v_d`` (3,) of the period now."""
        d_0, v_d = self.loop.trajectory.at_step(self.step)
        return d_0.copy(), v_d.copy()

    def terms(self) -> RewardTerms:
        """The reward's terms at the state now (true, not as measured)."""
        sensing = self.loop.sensing
        d_0, _ = self.loop.trajectory.at_step(self.step)
        tracking, excess = np.empty(self.n_arms), np.empty(self.n_arms)
        q_min, q_max = self.s.arms.joint_limits
        stretch = reward_terms_into(
            sensing.ee_pos, self.ee_pos0, d_0, self.dist0, sensing.q, q_min, q_max, tracking, excess
        )
        return RewardTerms(tracking, stretch, excess)

    def rollout(self) -> Rollout:
        """What the episode recorded, as a run's :class:`~iiwa_coop.results.rollout.Rollout`."""
        loop = self.loop
        rollout = Rollout(self.s, loop.rec.series(), message=self.message)
        finished: Status = "completed" if self.step >= self.n_steps else "running"
        rollout.status = "diverged" if self.message else finished
        rollout.control_steps = self.step
        rollout.mujoco_warnings = int(loop.data.warning.number.sum())
        rollout.scene, rollout.schedule = self.scene, loop.schedule
        rollout.unrecorded_infeasible_periods = loop.unrecorded_infeasible
        rollout.step_cap_periods = loop.step_cap_periods
        rollout.warnings = completion_warnings(rollout)
        return rollout


def _pair_distances(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)


class View:
    """Offscreen frames of an episode's state now, through the run's renderer
    (:class:`~iiwa_coop.results.render.OffscreenRenderer`; ``MUJOCO_GL=egl`` without a display):
    the scenario's ``output.width`` x ``output.height`` and ``output.camera`` (``auto``:
    framed on the team and the whole desired path), the desired path drawn in white as in
    the run's video."""

    def __init__(self, episode: Episode) -> None:
        s, scene = episode.s, episode.scene
        self.width, self.height = s.output.width, s.output.height
        self.model = render_model(scene, self.width, self.height)
        payload = geom_owners(scene) == PAYLOAD_OWNER
        self.model.geom_rgba[payload, 3] = PAYLOAD_ALPHA  # see-through, as in the video
        self.data = mujoco.MjData(self.model)
        self.scene = scene
        self._renderer: OffscreenRenderer | None = None
        times_s = np.linspace(0.0, s.duration, PATH_POINTS)
        home = episode.payload_pose()[0] - (episode.seen.ee_pos - episode.ee_pos0).mean(axis=0)
        self.path = home + episode.loop.trajectory.trajectory.displacement(times_s)
        self.camera = self._camera(episode)

    def _camera(self, episode: Episode) -> mujoco.MjvCamera:
        s = episode.s
        if s.output.camera != AUTO_CAMERA:
            return named_camera(self.model, s.output.camera)
        self.show(episode)
        arms = [b for b in range(self.model.nbody) if self.model.body(b).name.startswith("arm")]
        points = np.concatenate([self.data.xpos[arms], self.path])
        return framed_camera(points, float(self.model.vis.global_.fovy), self.width / self.height)

    def show(self, episode: Episode) -> None:
        pos, quat = episode.payload_pose()
        set_replay_state(self.scene, self.model, self.data, episode.loop.sensing.q, pos, quat)

    def frame(self, episode: Episode) -> np.ndarray:
        """(height, width, 3) uint8 of the state now; EnvironmentProblem (one line) if no GL
        context can be made."""
        self.show(episode)
        if self._renderer is None:
            try:
                self._renderer = OffscreenRenderer(self.model, self.width, self.height)
            except Exception as err:  # the GL backend's own error
                raise EnvironmentProblem(no_gl_reason(err)) from None
        self._renderer.update_scene(self.data, self.camera)
        add_polyline(self._renderer.scene, self.path, DESIRED_RGBA, DESIRED_WIDTH_PX)
        return self._renderer.render((f"t = {episode.t_s:.3f} s", ""))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class LiveView:
    """Both environments' ``render()``/``close()``: a :class:`View` made on the first frame
    and made anew when a reset has built another scene."""

    def __init__(self) -> None:
        self._view: View | None = None

    def frame(self, episode: Episode) -> np.ndarray:
        if self._view is not None and self._view.scene is not episode.scene:
            self.close()
        if self._view is None:
            self._view = View(episode)
        return self._view.frame(episode)

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None


class EnvLifecycle:
    """What both environments share around their episodes: the scenario source and its
    seeds, the episode now, ``render()`` and ``close()``, and the checks that refuse a
    closed environment or a step before ``reset()``. Mixed in first; :meth:`_begin` starts
    it from the constructor's arguments."""

    def _begin(
        self,
        scenario: str | os.PathLike[str] | Scenario,
        overrides: Mapping,
        render_mode: str | None,
    ) -> Scenario:
        """The scenario source of ``scenario`` with ``overrides``, no episode yet, the view;
        returns the base scenario. ConfigError for a bad ``render_mode`` or override."""
        if render_mode not in (None, "rgb_array"):
            raise ConfigError("render_mode", render_mode, "None or rgb_array")
        self.render_mode = render_mode
        self.source = ScenarioSource(scenario, overrides)
        self.episode: Episode | None = None
        self._scenario_seed, self._seeded = self.source.base.seed, False
        self._view = LiveView()
        self._closed = False
        return self.source.base

    @property
    def scenario(self) -> Scenario:
        """The scenario of the episode now (its seed is the last reset's)."""
        return self.episode.s if self.episode is not None else self.source.base

    def _new_episode(
        self,
        seed: int | None,
        rng: np.random.Generator | None,
        commanded_by: CommandedBy = "one_agent",
    ) -> Episode:
        """The episode of a ``reset(seed=...)`` (``seed`` checked): the scenario with
        ``seed``; without one, after a seeded reset, with a seed drawn from ``rng`` (the
        generator that reset seeded); else the last one again."""
        if seed is not None:
            self._scenario_seed, self._seeded = seed, True
        elif self._seeded:
            assert rng is not None  # seeded with the first seeded reset
            self._scenario_seed = next_seed(rng)
        s, scene = self.source.at_seed(self._scenario_seed, self.render_mode is not None)
        self.episode = Episode(s, scene, commanded_by)
        return self.episode

    def render(self) -> np.ndarray | None:
        """The state now as an RGB array (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        return self._view.frame(self._live())

    def close(self) -> None:
        """Frees the renderer; the environment then refuses reset() and step()."""
        self._view.close()
        self._closed = True

    def _live(self) -> Episode:
        self._open()
        if self.episode is None:
            raise UsageError("step", "before reset()", "reset() first")
        return self.episode

    def _open(self) -> None:
        if self._closed:
            raise UsageError("the environment", "closed", "a new one (close() ends it)")


def info_of(episode: Episode) -> dict[str, Any]:
    """The ``info`` both environments return: the time, the period, and how it ended."""
    info: dict[str, Any] = {"t_s": episode.t_s, "step": episode.step}
    if episode.message:
        info["message"] = episode.message
    return info
