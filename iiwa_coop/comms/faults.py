"""Faults during a run: the scenario's ``faults:`` (their keys: :mod:`iiwa_coop.config.schema`)
resolved to control steps, and their windows for figures.

Random faults draw from one generator per entry, seeded from the scenario's ``seed`` and the
entry's index, so a run repeats exactly and one fault's draws do not depend on the others.

The compiled run loop reads the faults as a :class:`FaultTable` (:meth:`FaultPlan.table`)
through the compiled functions at the end of this module, with the draws of its next
periods taken ahead from the same generators (:meth:`FaultPlan.draw_ahead`), so that both
loops see the same numbers; :meth:`FaultPlan.spend` leaves the generators where the Python
loop would have left them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from iiwa_coop.comms.topology import Schedule
from iiwa_coop.jit import njit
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

FAULT_KINDS = (
    "link_down", "packet_loss", "delay", "leader_loss", "sensor_noise", "actuator_fault"
)  # fmt: skip
"""The fault types, in the order of :attr:`FaultTable.kind`'s codes."""
LINK_DOWN, PACKET_LOSS, DELAY, LEADER_LOSS, SENSOR_NOISE, ACTUATOR_FAULT = range(6)


class FaultTable(NamedTuple):
    """A run's F faults as the compiled loop reads them (:meth:`FaultPlan.table`), over
    the P message pairs and N arms; the draws of the random faults for up to C periods
    from ``first``, taken ahead (:meth:`FaultPlan.draw_ahead`). Fault f's draw of step n
    is row ``n - max(start[f], first)`` of its slot."""

    start: np.ndarray  # (F,) int64: the first step in force
    end: np.ndarray  # (F,) int64: the first step no longer in force
    kind: np.ndarray  # (F,) int64: the index of the fault's type in FAULT_KINDS
    covers: np.ndarray  # (F, P) bool: the pairs a link_down or packet_loss covers
    value: np.ndarray  # (F,) float64: packet_loss's probability, sensor_noise's std (m)
    delay_steps: np.ndarray  # (F,) int64: a delay's periods
    arm: np.ndarray  # (F,) int64: leader_loss's and actuator_fault's arm, 0-based
    joint: np.ndarray  # (F,) int64: actuator_fault's joint, 0-based
    slot: np.ndarray  # (F,) int64: the slot of its draws in loss_draws or noise_draws
    first: np.ndarray  # (1,) int64: the step the draws start at
    loss_draws: np.ndarray  # (L, C, P) float64: packet_loss's uniform draws
    noise_draws: np.ndarray  # (S, C, N, 3) float64: sensor_noise's standard normals
    active: np.ndarray  # (F,) bool: the faults in force at the last step asked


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
        self._saved: list[Mapping[str, Any]] = []  # the generators' states at draw_ahead

    def table(self, periods: int) -> FaultTable:
        """The faults as the compiled loop reads them, with room for the draws of
        ``periods`` periods (:class:`FaultTable`)."""
        n_faults = len(self.faults)
        covers = np.zeros((n_faults, self.n_pairs), np.bool_)
        value, delay = np.zeros(n_faults), np.zeros(n_faults, np.int64)
        arm, joint = np.full(n_faults, -1, np.int64), np.full(n_faults, -1, np.int64)
        slot = np.full(n_faults, -1, np.int64)
        for k, f in enumerate(self.faults):
            covers[k, self._pairs[k]] = True
            value[k] = getattr(f, "probability", getattr(f, "std", 0.0))
            delay[k] = getattr(f, "steps", 0)
            arm[k] = getattr(f, "arm", 0) - 1
            joint[k] = getattr(f, "joint", 0) - 1
        for kinds in (self._packet_loss, self._sensor_noise):
            for n, (k, _) in enumerate(kinds):
                slot[k] = n
        kind = np.array([FAULT_KINDS.index(f.type) for f in self.faults], np.int64)
        return FaultTable(
            self._start.copy(), self._end.copy(), kind, covers, value, delay, arm, joint, slot,
            np.zeros(1, np.int64), np.zeros((len(self._packet_loss), periods, self.n_pairs)),
            np.zeros((len(self._sensor_noise), periods, self.n_arms, 3)),
            np.zeros(n_faults, np.bool_),
        )  # fmt: skip

    def draw_ahead(self, table: FaultTable, first: int, last: int) -> None:
        """The random faults' draws of steps ``first`` to ``last`` into ``table``, from
        their generators as :meth:`lost` and :meth:`sensor_noise` would draw them; the
        generators' state is kept for :meth:`spend`."""
        self._saved = [rng.bit_generator.state for rng in self._rngs]
        table.first[0] = first
        for k, _ in self._packet_loss:
            draws = self._draws(k, first, last)
            table.loss_draws[table.slot[k], : len(draws)][:, self._pairs[k]] = draws
        for k, _ in self._sensor_noise:
            draws = self._draws(k, first, last)
            table.noise_draws[table.slot[k], : len(draws)] = draws

    def spend(self, first: int, last: int) -> None:
        """Leave the generators as the Python loop leaves them after steps ``first`` to
        ``last`` (none if ``last < first``), after :meth:`draw_ahead` from ``first``."""
        for rng, state in zip(self._rngs, self._saved, strict=True):
            rng.bit_generator.state = state
        for k, _ in (*self._packet_loss, *self._sensor_noise):
            self._draws(k, first, last)

    def _draws(self, k: int, first: int, last: int) -> np.ndarray:
        """Fault k's draws of the steps from ``first`` to ``last`` that it is in force, one
        row a step: uniform for packet_loss (one per pair it covers), standard normal for
        sensor_noise (N, 3)."""
        n_on = max(0, min(int(self._end[k]), last + 1) - max(int(self._start[k]), first))
        rng = self._rngs[k]
        if self.faults[k].type == "packet_loss":
            return rng.random((n_on, self._pairs[k].size))
        return rng.standard_normal((n_on, self.n_arms, 3))

    @staticmethod
    def none(n_arms: int) -> FaultTable:
        """The :class:`FaultTable` of a run without faults."""
        return FaultPlan((), n_arms, 1.0, 1.0, 0, np.zeros((0, 2), np.int64)).table(0)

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


# ----------------------------------------------------------------------- the compiled loop's


@njit(cache=True, inline="always")
def _row_of(table, f, step):
    """The row of fault ``f``'s draws that step ``step`` takes (:class:`FaultTable`)."""
    return step - max(table.start[f], table.first[0])


@njit(cache=True)
def faults_at(table, step):
    """``table.active``: the faults in force at ``step``, as :meth:`FaultPlan.active`."""
    for f in range(table.start.size):
        table.active[f] = table.start[f] <= step < table.end[f]


@njit(cache=True)
def network_faults_into(table, step, in_topology, up, lost, lost_leaders):
    """The network's faults at ``step`` (after :func:`faults_at`), as
    :meth:`FaultPlan.network_state` and :meth:`FaultPlan.lost` give them: ``up`` the pairs
    of ``in_topology`` that no link_down cuts, ``lost`` those packet loss drops,
    ``lost_leaders`` the arms that no longer hear the command. Returns the delay in force
    (periods)."""
    for k in range(up.size):  # a loop: a slice copy compiles its shape error's message
        up[k] = in_topology[k]
    lost[:] = False
    lost_leaders[:] = False
    delay = 0
    for f in range(table.start.size):
        if not table.active[f]:
            continue
        kind = table.kind[f]
        if kind == LINK_DOWN:
            for p in range(up.size):
                if table.covers[f, p]:
                    up[p] = False
        elif kind == PACKET_LOSS:
            draws = table.loss_draws[table.slot[f], _row_of(table, f, step)]
            for p in range(up.size):
                if table.covers[f, p] and draws[p] < table.value[f]:
                    lost[p] = True
        elif kind == DELAY:
            delay = max(delay, table.delay_steps[f])
        elif kind == LEADER_LOSS:
            lost_leaders[table.arm[f]] = True
    return delay


@njit(cache=True)
def measured_into(table, step, ee_pos, noise, out):
    """``out``: the flanges ``ee_pos`` (N, 3) as the arms measure them at ``step`` (after
    :func:`faults_at`), with the sensor noise in force added as :meth:`FaultPlan.sensor_noise`
    sums it (``noise`` its scratch)."""
    on = False
    for f in range(table.start.size):
        if table.active[f] and table.kind[f] == SENSOR_NOISE:
            draws = table.noise_draws[table.slot[f], _row_of(table, f, step)]
            for i in range(noise.shape[0]):
                for r in range(3):
                    draw = table.value[f] * draws[i, r]
                    noise[i, r] = noise[i, r] + draw if on else draw
            on = True
    for i in range(out.shape[0]):
        for r in range(3):
            out[i, r] = ee_pos[i, r] + noise[i, r] if on else ee_pos[i, r]


@njit(cache=True)
def actuated_into(table, cmd, out):
    """``out``: the joint-velocity targets the actuators get from ``cmd`` (N, 7) (after
    :func:`faults_at`), a stuck joint's held at zero as :meth:`FaultPlan.stuck_joints`."""
    for i in range(cmd.shape[0]):  # loops, not a slice copy (its shape error's message)
        for j in range(cmd.shape[1]):
            out[i, j] = cmd[i, j]
    for f in range(table.start.size):
        if table.active[f] and table.kind[f] == ACTUATOR_FAULT:
            out[table.arm[f], table.joint[f]] = 0.0
