"""The per-arm controller interface: what one arm's controller is handed each control period,
and what it gives back (docs/controllers.md).

Every period, for each arm i (:class:`iiwa_coop.arms.team.ArmTeam` runs it):

1. **sense**: arm i's :class:`ArmView`: its own joint angles, flange position and Jacobian,
   its limits, and the command only while it is a leader;
2. **send**: ``m_i = controller_i.send(view_i)``, a vector of ``message_size`` floats;
3. **deliver**: the network (:mod:`iiwa_coop.comms.network`) carries each ``m_j`` over the graph in
   force, with its faults (links down, losses, delays), into the neighbours' :class:`Inbox`;
4. **act**: ``x_i = controller_i.act(view_i, inbox_i)``, the arm's joint-velocity target
   (7,), rad/s.

Sending before acting, within the period, is the sampled-data scheme of the paper: arm i's
feedback (9) needs its neighbours' displacements ``d_j`` of the same period. A message sent
at period n reaches its neighbours at period n, or ``delay`` periods later under a delay
fault (``Inbox.age_steps`` says which).

The objects are frozen and hold copies (read-only arrays) of arm i's own data only: a
controller cannot read another arm's state, nor change what the others are handed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class ArmLimits:
    """The arm's joint-angle and joint-speed bounds (the scenario's ``arms.joint_limits``
    and ``arms.velocity_limits``), the same for every joint."""

    angle_min_rad: float
    angle_max_rad: float
    speed_min_rad_s: float
    speed_max_rad_s: float


@dataclass(frozen=True)
class Command:
    """What the command node sends its leaders, world frame: the desired displacement
    ``d_0(t)`` (9) and velocity ``v_d(t)`` (7), and the node's rate
    ``a_d = (v_d(t) - v_d(t - dt)) / dt`` (zeros in the first period)."""

    displacement_m: np.ndarray  # (3,)
    velocity_m_s: np.ndarray  # (3,)
    rate_m_s2: np.ndarray  # (3,)


@dataclass(frozen=True)
class ArmView:
    """What arm ``arm`` (0-based) senses at the start of the period at ``t_s``.

    ``q_rad`` (7,) joint angles; ``flange_pos_m`` (3,) flange position, world frame, as
    measured (sensor noise included); ``jacobian`` (3, 7) the flange's translational
    Jacobian, m/rad; ``command`` the command node's message while the arm is a leader, None
    otherwise (leader loss and topology switches apply); ``topology_index`` which entry of
    the scenario's schedule is in force (0 before the first switch: the timetable is known
    to every arm)."""

    arm: int
    t_s: float
    dt_s: float
    q_rad: np.ndarray
    flange_pos_m: np.ndarray
    jacobian: np.ndarray
    limits: ArmLimits
    command: Command | None
    topology_index: int

    @property
    def leader(self) -> bool:
        return self.command is not None


@dataclass(frozen=True)
class Inbox:
    """The messages delivered to one arm this period, padded to a fixed size.

    Slot k belongs to one possible sender for the whole run, ``senders[k]`` (0-based; the
    arms that ever send to this arm under the scenario's graphs, ascending; -1 pads every
    inbox to the team's largest). ``delivered[k]``: a message arrived in slot k this period
    (the link is up in the graph in force, the last message was not lost for good: after a
    loss the slot keeps the last value received); ``messages[k]`` (M,) what it carries (zeros
    where not delivered); ``age_steps[k]`` how many periods ago it was sent (0 fresh; more
    under a delay or after a loss; -1 where not delivered)."""

    senders: np.ndarray  # (K,) int
    messages: np.ndarray  # (K, M) float
    delivered: np.ndarray  # (K,) bool
    age_steps: np.ndarray  # (K,) int

    @property
    def heard(self) -> np.ndarray:
        """(E, M) the messages delivered, in slot order (ascending sender)."""
        return self.messages[self.delivered]


@runtime_checkable
class ArmController(Protocol):
    """One arm's controller. The team makes one instance per arm, each from the same
    class and parameters (``controller.params``), and calls, per run, ``reset`` once, then
    every period ``send`` and ``act``. An optional ``telemetry() -> dict[str, array]``
    (the same names and shapes every period) is recorded per arm, stacked over the arms. An
    arm that runs the RNN (16) may say ``step_capped`` (bool, after ``act``) whether its
    network reached its step cap this period: the run then counts the periods in which any
    arm did (``rnn_step_cap_periods``) and warns of them."""

    message_size: int
    """The length M of the vector ``send`` returns (0: the arm sends nothing)."""

    def reset(self, view: ArmView) -> None:
        """Start a run at ``view`` (t = 0): forget every earlier run."""
        ...

    def send(self, view: ArmView) -> np.ndarray:
        """The (message_size,) vector this arm sends its neighbours this period."""
        ...

    def act(self, view: ArmView, inbox: Inbox) -> np.ndarray:
        """The (7,) joint-velocity target of this period, rad/s (after ``send``)."""
        ...
