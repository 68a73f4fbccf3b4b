"""What one run recorded (:class:`Rollout`): data only, for metrics, figures, video, report.

Reading a Rollout needs neither MuJoCo nor numba: the scene and the schedule it carries are
typed here but imported only by the modules that make them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from iiwa_coop.config import Scenario

if TYPE_CHECKING:
    from iiwa_coop.comms.topology import Schedule
    from iiwa_coop.world.scene import Scene

# failed: not written; running: an environment's episode not yet at its end
Status = Literal["completed", "diverged", "failed", "interrupted", "running"]
StopSignal = Literal["SIGINT", "SIGTERM"]


@dataclass
class Rollout:
    """What one run recorded. ``series`` maps names to arrays over recorded periods;
    ``warnings`` holds what the run found that the scenario could not rule out (see
    :func:`completion_warnings`); ``scene`` is the scene it ran in and ``schedule`` its
    topology schedule (None if interrupted before they were built). ``stop_signal`` says
    which signal stopped an interrupted run."""

    scenario: Scenario
    series: dict[str, np.ndarray]
    status: Status = "completed"
    message: str = ""
    stop_signal: StopSignal | None = None
    wall_time_s: float = 0.0  # building the scene and controller, then every period
    startup_s: float = 0.0  # of which: until the first period was done (JIT compile, cold)
    mujoco_warnings: int = 0
    control_steps: int = 0
    warnings: list[str] = field(default_factory=list)
    scene: Scene | None = None
    schedule: Schedule | None = None
    unrecorded_infeasible_periods: int = 0  # with output.record_every > 1
    # controller.task: pose: each flange's lever arm r_i(0) - p_0 from the payload's initial
    # position (N, 3), m; None for the position task
    grasp_lever_m: np.ndarray | None = None


def completion_warnings(rollout: Rollout) -> list[str]:
    """Warnings about a finished run that the scenario could not rule out beforehand: QP
    (12) infeasible (the bounds cannot give the task velocity) in some recorded periods."""
    series = rollout.series
    if "infeasible" not in series or not series["infeasible"].any():
        return []
    rows = series["infeasible"].any(axis=1)
    recorded = len(series["infeasible"])
    first = int(np.argmax(rows))
    arms = (np.flatnonzero(series["infeasible"].any(axis=0)) + 1).tolist()
    return [
        f"the QP (12) was infeasible in {int(rows.sum())} of {recorded} recorded control "
        f"periods (first at t = {series['t'][first]:.3f} s; arms {arms}): the joint bounds "
        "could not give the task velocity there, so tracking is not guaranteed; slow the "
        "trajectory or widen arms.velocity_limits / arms.joint_limits"
    ]
