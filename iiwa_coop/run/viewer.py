"""Watch a scenario live: MuJoCo's passive viewer with the controller in the loop.

The loop is :class:`iiwa_coop.run.sim.Simulation` (sense, command, actuate, step), paced to real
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

from iiwa_coop.config import Scenario
from iiwa_coop.errors import EnvironmentProblem, SimulationError
from iiwa_coop.results.render import DESIRED_RGBA, DESIRED_WIDTH_PX, MAX_PATH_SEGMENTS, add_polyline
from iiwa_coop.run.assemble import RunPlan, assemble
from iiwa_coop.run.sim import Simulation
from iiwa_coop.trajectory import Trajectory

SYNC_PERIOD_S = 1.0 / 60.0  # simulated time between viewer refreshes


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


def _draw_desired_path(
    scn: mujoco.MjvScene, start_m: np.ndarray, traj: Trajectory, duration_s: float
) -> None:
    """The payload's desired path, ``payload(0) + r_d(t)``, into the viewer's user scene."""
    times = np.linspace(0.0, duration_s, MAX_PATH_SEGMENTS + 1)
    path = start_m + np.array([traj.displacement(t) for t in times])
    scn.ngeom = 0
    add_polyline(scn, path, DESIRED_RGBA, DESIRED_WIDTH_PX)


class LiveLoop(Simulation):
    """The simulation's loop (:class:`iiwa_coop.run.sim.Simulation`, faults included), one control
    period at a time; in kinematic mode the payload is carried along rigidly by the mean
    flange displacement, so that it follows the arms on screen."""

    def __init__(self, plan: RunPlan) -> None:
        super().__init__(plan)
        self.ee0 = self.scene.flange_positions(self.data).copy()
        adr = self.scene.payload_qpos_adr
        self.payload0 = self.data.qpos[adr : adr + 3].copy()

    def step_period(self, step: int) -> None:
        """Advance control period ``step`` (from 0)."""
        self.advance(step)
        if self.physics:
            return
        scene, data = self.scene, self.data
        moved = (scene.flange_positions(data) - self.ee0).mean(axis=0)
        adr = scene.payload_qpos_adr
        data.qpos[adr : adr + 3] = self.payload0 + moved
        mujoco.mj_kinematics(scene.model, data)


def view_scenario(scenario: Scenario) -> int:
    """Run ``scenario`` live in the passive viewer, in real time, until its duration is
    over (the window then stays open) or the window is closed. Returns 0, or 1 with one
    line on stderr when the run diverged; raises EnvironmentProblem without a display."""
    problem = display_problem()
    if problem is not None:
        raise EnvironmentProblem(f"cannot open the viewer: {problem}; use `iiwa-coop run`")
    import mujoco.viewer

    s = scenario
    loop = LiveLoop(assemble(s))
    scene = loop.scene
    n_control = round(s.duration / s.control_dt)
    per_sync = max(1, round(SYNC_PERIOD_S / s.control_dt))
    with mujoco.viewer.launch_passive(scene.model, loop.data) as handle:
        _draw_desired_path(handle.user_scn, loop.payload0, loop.trajectory, s.duration)
        wall0 = time.perf_counter()
        for step in range(n_control):
            if not handle.is_running():
                return 0
            try:
                loop.step_period(step)
            except SimulationError as err:
                print(f"error: the run diverged: {err}", file=sys.stderr)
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
