"""What each arm hears from its neighbours: the messages ``vhat_j`` and ``d_j`` (NOTES.md).

Arm i receives, from every neighbour j of the topology in force, j's velocity estimate
``vhat_j`` and displacement ``d_j = r_j(t) - r_j(0)``. Only leaders (``b_i = 1``) hear the
command node (``v_d``, ``d_0``). Messages are kept per directed pair (src -> dst), so the
controller computes arm i's row only from arm i's own state and what was delivered to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iiwa_coop.topology import Schedule


@dataclass(frozen=True)
class Delivery:
    """The messages delivered in one control period."""

    dst: np.ndarray  # (E,) receiving arm of each message
    vhat: np.ndarray  # (E, 3) the sender's velocity estimate, as received
    disp: np.ndarray  # (E, 3) the sender's displacement d_j, as received
    leaders: np.ndarray  # (N,) bool: who hears the command node now
    topology_index: int  # which entry of the schedule is in force


class Network:
    """Delivers neighbour messages through the switching topology of a :class:`Schedule`.

    ``centralized=True`` makes every arm a leader (B = I): the information upper bound.
    """

    def __init__(self, schedule: Schedule, centralized: bool = False) -> None:
        self.schedule = schedule
        self._links = [(t.msg_src, t.msg_dst) for t in schedule.topologies]
        self._leaders = [
            np.ones(t.n_arms, bool) if centralized else np.asarray(t.leaders, bool)
            for t in schedule.topologies
        ]

    def exchange(self, t_s: float, vhat: np.ndarray, disp: np.ndarray) -> Delivery:
        k = self.schedule.index_at(t_s)
        src, dst = self._links[k]
        return Delivery(dst, vhat[src], disp[src], self._leaders[k], k)
