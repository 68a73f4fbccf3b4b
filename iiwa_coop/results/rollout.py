"""What one run recorded (:class:`Rollout`): data only, for metrics, figures, video, report.

Reading a Rollout needs neither MuJoCo nor numba: the scene and the schedule it carries are
typed here but imported only by the modules that make them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from iiwa_coop.config import Scenario
from iiwa_coop.config.checks import RNN_STEPS_CAP_PER_ARM

if TYPE_CHECKING:
    from iiwa_coop.comms.topology import Schedule
    from iiwa_coop.world.clearance import ClearanceMinima
    from iiwa_coop.world.scene import Scene

# failed: not written; running: an environment's episode not yet at its end
Status = Literal["completed", "diverged", "failed", "interrupted", "running"]
StopSignal = Literal["SIGINT", "SIGTERM"]


@dataclass(frozen=True)
class Closest:
    """A run's closest approach of one kind of pair (two arms, an arm and the payload, an
    arm and a pedestal): ``clearance_m`` (negative: interpenetrating, by that depth) at
    ``t_s``, of the arms ``arms`` (1-based: two, or the one arm), between the bodies
    ``links`` (e.g. ``arm3/link5``, ``payload``, ``pedestal4``)."""

    clearance_m: float
    t_s: float
    arms: tuple[int, ...]
    links: tuple[str, str]


CLOSEST_KINDS = ("arm", "arm_payload", "arm_pedestal")
"""The kinds of :attr:`Rollout.closest`; their series are ``{kind}_clearance_m``."""


@dataclass
class Rollout:
    """What one run recorded. ``series`` maps names to arrays over recorded periods (but
    ``arm_pairs`` (P, 2), the 1-based pairs of arms whose clearance ``arm_clearance_m`` (T,
    P) holds; ``arm_payload_clearance_m`` and ``arm_pedestal_clearance_m`` are (T, N));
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
    # the control periods in which an arm's RNN (16) reached its step cap (MAX_STEPS_PER_ARM)
    # and ran the rest of the period without switching at a bound; None: no RNN
    step_cap_periods: int | None = None
    # controller.task: pose: each flange's lever arm r_i(0) - p_0 from the payload's initial
    # position (N, 3), m; None for the position task
    grasp_lever_m: np.ndarray | None = None
    # the smallest clearance per kind of pair over the recorded rows (None: not measured)
    clearance: ClearanceMinima | None = None
    # the closest approach per kind of pair (CLOSEST_KINDS), where a pair came within the
    # clearance horizon
    closest: dict[str, Closest] = field(default_factory=dict)


def penetration_s(rollout: Rollout) -> float:
    """Recorded time (s) with any two bodies interpenetrating: two arms, an arm and the
    payload or a pedestal (each recorded period counts ``record_every`` control periods)."""
    if rollout.clearance is None:
        return 0.0
    s = rollout.scenario
    return float(rollout.clearance.penetrating_rows * s.control_dt * s.output.record_every)


def completion_warnings(rollout: Rollout) -> list[str]:
    """Warnings about a finished run that the scenario could not rule out beforehand: two
    bodies interpenetrated (:func:`penetration_warnings`); QP (12) infeasible (the bounds
    cannot give the task velocity) in some recorded periods; the RNN reached its step cap.
    """
    return penetration_warnings(rollout) + _infeasible_warnings(rollout) + _cap_warnings(rollout)


def penetration_warnings(rollout: Rollout) -> list[str]:
    """One line per kind of pair that interpenetrated: the deepest pair, depth and time,
    and the recorded time with any two bodies inside each other."""
    lines = []
    for kind in CLOSEST_KINDS:
        closest = rollout.closest.get(kind)
        if closest is None or closest.clearance_m >= 0.0:
            continue
        a, b = closest.links
        lines.append(
            f"{a} and {b} interpenetrated by {-1e3 * closest.clearance_m:.1f} mm at "
            f"t = {closest.t_s:.3f} s (the deepest of {kind.replace('_', '-')} pairs; "
            f"{penetration_s(rollout):.3f} s with any two bodies inside each other): no real "
            "team could make this motion; see clearance.png"
        )
    return lines


def _infeasible_warnings(rollout: Rollout) -> list[str]:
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


def _cap_warnings(rollout: Rollout) -> list[str]:
    if not rollout.step_cap_periods:
        return []
    return [
        f"the RNN (16) reached its cap of {RNN_STEPS_CAP_PER_ARM} exact steps per arm in "
        f"{rollout.step_cap_periods} control period(s): it ran the rest of each without "
        "switching at a joint bound, so the joint limits are not guaranteed there "
        "(rnn_step_cap_periods in summary.json)"
    ]
