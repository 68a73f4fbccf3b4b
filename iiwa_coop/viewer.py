"""Watch a scenario live: MuJoCo's passive viewer with the controller in the loop.

The loop is the one of :mod:`iiwa_coop.sim` (sense, command, actuate, step), paced to real
time, with the desired path of the payload drawn in the viewer. Nothing is recorded: use
``iiwa-coop run`` for numbers. The viewer needs a display; without one, ``view_scenario``
prints one line saying so and returns 1.
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import mujoco
import numpy as np

from iiwa_coop.config import Scenario, initial_joints_rad
from iiwa_coop.controller import Sensing
from iiwa_coop.faults import FaultPlan
from iiwa_coop.render import DESIRED_RGBA, DESIRED_WIDTH_PX, MAX_PATH_SEGMENTS, add_polyline
from iiwa_coop.scene import Scene, build_scene
from iiwa_coop.sim import build_controller, build_schedule, build_trajectory, scene_config
from iiwa_coop.trajectory import Trajectory

SYNC_PERIOD_S = 1.0 / 60.0  # simulated time between viewer refreshes
EXIT_NO_DISPLAY = 1


def display_problem() -> str | None:
    """Why no viewer window can be opened here, or None when one can."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    try:
        import glfw
    except ImportError as err:
        return f"GLFW is not available ({err}); pip install glfw"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ok = glfw.init()
    if not ok:
        return "GLFW cannot open a window on this display"
    glfw.terminate()
    return None


def _sense(scene: Scene, data: mujoco.MjData, jac: np.ndarray) -> Sensing:
    scene.flange_jacobians(data, out=jac)
    return Sensing(data.qpos[scene.qpos_adr], scene.flange_positions(data), jac)


def _draw_desired_path(
    scn: mujoco.MjvScene, start_m: np.ndarray, traj: Trajectory, duration_s: float
) -> None:
    """The payload's desired path, ``payload(0) + r_d(t)``, into the viewer's user scene."""
    times = np.linspace(0.0, duration_s, MAX_PATH_SEGMENTS + 1)
    path = start_m + np.array([traj.displacement(t) for t in times])
    scn.ngeom = 0
    add_polyline(scn, path, DESIRED_RGBA, DESIRED_WIDTH_PX)


class LiveLoop:
    """One control period at a time, as in ``sim.simulate`` (faults included: sensor noise
    on what the controller sees, stuck joints on what the actuators get); the payload
    follows the mean flange displacement in kinematic mode."""

    def __init__(self, s: Scenario, scene: Scene) -> None:
        self.s, self.scene = s, scene
        self.trajectory = build_trajectory(s)
        schedule = build_schedule(s)
        self.faults = FaultPlan.from_scenario(s, schedule) if s.faults else None
        self.controller = build_controller(s, schedule, self.trajectory, self.faults)
        self.data = scene.make_data()
        self.jac = np.zeros((scene.n_arms, 3, 7))
        self.q = initial_joints_rad(s)
        scene.set_arm_joints(self.data, self.q)
        self.ee0 = scene.flange_positions(self.data).copy()
        adr = scene.payload_qpos_adr
        self.payload0 = self.data.qpos[adr : adr + 3].copy()
        self.controller.reset(_sense(scene, self.data, self.jac))

    def step(self, step: int) -> None:
        """Advance control period ``step`` (from 0)."""
        s, scene, data, faults = self.s, self.scene, self.data, self.faults
        if s.mode == "physics":
            mujoco.mj_step1(scene.model, data)
        seen = _sense(scene, data, self.jac)
        noise = None if faults is None else faults.sensor_noise(step)
        if noise is not None:
            seen = Sensing(seen.q, seen.ee_pos + noise, seen.jac)
        cmd = self.controller.command(step * s.control_dt, seen, s.control_dt)
        stuck = None if faults is None else faults.stuck_joints(step)
        if stuck is not None:
            cmd = np.where(stuck, 0.0, cmd)
        if s.mode == "physics":
            data.ctrl[scene.actuator_ids] = cmd
            mujoco.mj_step2(scene.model, data)
            for _ in range(s.steps_per_control - 1):
                mujoco.mj_step(scene.model, data)
            return
        self.q = self.q + cmd * s.control_dt
        scene.set_arm_joints(data, self.q)
        moved = (scene.flange_positions(data) - self.ee0).mean(axis=0)
        adr = scene.payload_qpos_adr
        data.qpos[adr : adr + 3] = self.payload0 + moved
        mujoco.mj_kinematics(scene.model, data)

    def healthy(self) -> bool:
        return bool(np.isfinite(self.data.qpos).all())


def view_scenario(scenario: Scenario) -> int:
    """Run ``scenario`` live in the passive viewer, in real time, until its duration is
    over (the window then stays open) or the window is closed. Returns 0, or 1 with one
    line on stderr when there is no display or the state turned non-finite."""
    problem = display_problem()
    if problem is not None:
        print(f"error: cannot open the viewer: {problem}; use `iiwa-coop run`", file=sys.stderr)
        return EXIT_NO_DISPLAY
    import mujoco.viewer

    s = scenario
    scene = build_scene(scene_config(s))
    loop = LiveLoop(s, scene)
    n_control = round(s.duration / s.control_dt)
    per_sync = max(1, round(SYNC_PERIOD_S / s.control_dt))
    with mujoco.viewer.launch_passive(scene.model, loop.data) as handle:
        _draw_desired_path(handle.user_scn, loop.payload0, loop.trajectory, s.duration)
        wall0 = time.perf_counter()
        for step in range(n_control):
            if not handle.is_running():
                return 0
            loop.step(step)
            if not loop.healthy():
                t_s = step * s.control_dt
                print(f"error: the state turned non-finite at t = {t_s:.3f} s", file=sys.stderr)
                return 1
            if step % per_sync == 0:
                handle.sync()
                ahead_s = (step + 1) * s.control_dt - (time.perf_counter() - wall0)
                if ahead_s > 0:
                    time.sleep(ahead_s)
        while handle.is_running():
            handle.sync()
            time.sleep(SYNC_PERIOD_S)
    return 0
