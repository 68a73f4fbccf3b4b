"""Faults during a run: the scenario's ``faults:`` (their keys: :mod:`iiwa_coop.config.schema`)
resolved to control steps, and their windows for figures.

Random faults draw from one generator per entry, seeded from the scenario's ``seed`` and the
entry's index, so a run repeats exactly and one fault's draws do not depend on the others.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from iiwa_coop.comms.topology import Schedule
from iiwa_coop.world.arm import ARM_DOF

if TYPE_CHECKING:  # the fault specs are data from the layer above: read, never imported
    from iiwa_coop.config.schema import (
        ActuatorFault,
        AnyFault,
        Delay,
        LeaderLoss,
        LinkDown,
        PacketLoss,
        Scenario,
        SensorNoise,
    )


@dataclass(frozen=True)
class FaultWindow:
    """One fault's window, for figures: ``label`` reads e.g. ``faults[1] link_down 2-7``."""

    index: int
    type: str
    label: str
    start_s: float
    end_s: float


def fault_label(index: int, fault: AnyFault) -> str:
    detail = {
        "link_down": lambda f: f"{f.edge[0]}-{f.edge[1]}",
        "packet_loss": lambda f: f"p = {f.probability:g}",
        "delay": lambda f: f"{f.steps} steps",
        "leader_loss": lambda f: f"arm {f.arm}",
        "sensor_noise": lambda f: f"std = {f.std:g} m",
        "actuator_fault": lambda f: f"arm {f.arm} joint {f.joint}",
    }[fault.type](fault)
    return f"faults[{index}] {fault.type} {detail}"


def fault_windows(s: Scenario) -> list[FaultWindow]:
    """The windows of the scenario's faults, in the order of ``fault_active``'s columns."""
    return [
        FaultWindow(k, f.type, fault_label(k, f), *f.window_s(s.duration))
        for k, f in enumerate(s.faults)
    ]


# ------------------------------------------------------------------------------------ runtime


class FaultPlan:
    """The faults of one run, resolved to control steps (step n covers t = n * control_dt).

    The network asks, per step: which directed message pairs are cut (``links_up``), which
    are lost (``lost``), the delay in force (``delay_steps``) and which arms no longer hear
    the command (``lost_leaders``). The loop asks for sensor noise (``sensor_noise``) and
    stuck joints (``stuck_joints``). ``active`` is the row of ``fault_active``. Pairs index
    ``message_pairs``, the (P, 2) 0-based (src, dst) union of the schedule.
    """

    def __init__(
        self,
        faults: Sequence[AnyFault],
        n_arms: int,
        duration_s: float,
        control_dt_s: float,
        seed: int,
        message_pairs: np.ndarray,
    ) -> None:
        self.faults = tuple(faults)
        self.n_arms, self.control_dt_s = n_arms, control_dt_s
        windows = np.array([f.window_s(duration_s) for f in self.faults], float).reshape(-1, 2)
        steps = np.ceil(windows / control_dt_s - 1e-9).astype(np.int64)
        self._start, self._end = steps[:, 0], steps[:, 1]
        self._rngs = [np.random.default_rng([seed, k]) for k in range(len(self.faults))]
        self._pairs = [_pair_indices(f, message_pairs) for f in self.faults]
        self.n_pairs = len(message_pairs)
        self._link_down: list[tuple[int, LinkDown]] = self._of("link_down")
        self._packet_loss: list[tuple[int, PacketLoss]] = self._of("packet_loss")
        self._delay: list[tuple[int, Delay]] = self._of("delay")
        self._leader_loss: list[tuple[int, LeaderLoss]] = self._of("leader_loss")
        self._sensor_noise: list[tuple[int, SensorNoise]] = self._of("sensor_noise")
        self._actuator_fault: list[tuple[int, ActuatorFault]] = self._of("actuator_fault")
        network = (self._link_down, self._packet_loss, self._delay, self._leader_loss)
        self.has_network = any(network)
        self.has_sensor = bool(self._sensor_noise)
        self.has_actuator = bool(self._actuator_fault)
        self._network_cache: dict[bytes, tuple[np.ndarray, int, np.ndarray]] = {}
        self.max_delay_steps = max((f.steps for _, f in self._delay), default=0)

    def _of(self, kind: str) -> list[tuple[int, Any]]:
        """``(index, fault)`` of the faults whose ``type`` is ``kind``."""
        return [(k, f) for k, f in enumerate(self.faults) if f.type == kind]

    @classmethod
    def from_scenario(cls, s: Scenario, schedule: Schedule) -> FaultPlan:
        return cls(s.faults, s.arms.count, s.duration, s.control_dt, s.seed, schedule.message_pairs)

    def step_of(self, t_s: float) -> int:
        return round(t_s / self.control_dt_s)

    def active(self, step: int) -> np.ndarray:
        """(F,) bool: which faults are in force at this step."""
        return (self._start <= step) & (step < self._end)

    def _on(self, k: int, step: int) -> bool:
        return bool(self._start[k] <= step < self._end[k])

    def network_state(self, step: int) -> tuple[np.ndarray, int, np.ndarray]:
        """``(links_up, delay_steps, lost_leaders)`` now, computed once per set of faults
        in force (read-only arrays)."""
        key = self.active(step).tobytes()
        state = self._network_cache.get(key)
        if state is None:
            up, lost = self.links_up(step), self.lost_leaders(step)
            up.flags.writeable = lost.flags.writeable = False
            state = self._network_cache[key] = (up, self.delay_steps(step), lost)
        return state

    def links_up(self, step: int) -> np.ndarray:
        """(P,) bool: False for the pairs a link_down fault cuts now."""
        up = np.ones(self.n_pairs, bool)
        for k, _ in self._link_down:
            if self._on(k, step):
                up[self._pairs[k]] = False
        return up

    def lost(self, step: int) -> np.ndarray | None:
        """(P,) bool: messages packet loss drops now; None if no packet_loss fault is on.
        Each fault draws once per pair it covers, on every step it is in force."""
        lost = None
        for k, loss in self._packet_loss:
            if self._on(k, step):
                pairs = self._pairs[k]
                drop = self._rngs[k].random(pairs.size) < loss.probability
                lost = np.zeros(self.n_pairs, bool) if lost is None else lost
                lost[pairs[drop]] = True
        return lost

    def delay_steps(self, step: int) -> int:
        """The largest delay in force now, in control periods (0: none)."""
        on = [f.steps for k, f in self._delay if self._on(k, step)]
        return max(on, default=0)

    def lost_leaders(self, step: int) -> np.ndarray:
        """(N,) bool: arms that no longer hear the command."""
        lost = np.zeros(self.n_arms, bool)
        for k, f in self._leader_loss:
            if self._on(k, step):
                lost[f.arm - 1] = True
        return lost

    def sensor_noise(self, step: int) -> np.ndarray | None:
        """(N, 3) noise to add to the measured flange positions (m); None if none is on."""
        noise = None
        for k, f in self._sensor_noise:
            if self._on(k, step):
                draw = f.std * self._rngs[k].standard_normal((self.n_arms, 3))
                noise = draw if noise is None else noise + draw
        return noise

    def stuck_joints(self, step: int) -> np.ndarray | None:
        """(N, 7) bool: joints whose velocity target is held at zero now; None if none."""
        stuck = None
        for k, f in self._actuator_fault:
            if self._on(k, step):
                stuck = np.zeros((self.n_arms, ARM_DOF), bool) if stuck is None else stuck
                stuck[f.arm - 1, f.joint - 1] = True
        return stuck


def _pair_indices(fault: AnyFault, message_pairs: np.ndarray) -> np.ndarray:
    """Indices into ``message_pairs`` of the directed messages a network fault covers."""
    if fault.type == "link_down":
        edges = [fault.edge]
    elif fault.type == "packet_loss" and fault.edges is not None:
        edges = fault.edges
    elif fault.type == "packet_loss":
        return np.arange(len(message_pairs))
    else:
        return np.zeros(0, int)
    wanted = {(a - 1, b - 1) for a, b in edges} | {(b - 1, a - 1) for a, b in edges}
    return np.array(
        [p for p, (i, j) in enumerate(message_pairs.tolist()) if (i, j) in wanted], dtype=int
    )
