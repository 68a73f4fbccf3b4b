"""Faults injected during a run: the scenario's ``faults:`` list, checked and made runnable.

Each entry is one fault over a time window, in force for ``from <= t < to`` (seconds of
simulated time; where ``from`` / ``to`` are optional they default to the run's start / end):

=================  ================================  ===========================================
type               keys                              effect
=================  ================================  ===========================================
``link_down``      ``edge: [i, j]``, from, to        no message crosses the edge (either way);
                                                     each end drops the other from its sums
``packet_loss``    ``probability``, edges?, from?,   each message (both directions of the listed
                   to?                               edges; all by default) is lost on its own;
                                                     the receiver keeps the last value it got
``delay``          ``steps``, from?, to?             every message arrives ``steps`` control
                                                     periods late
``leader_loss``    ``arm``, ``at``                   the arm no longer hears the command from
                                                     ``at`` on (b_i = 0)
``sensor_noise``   ``std`` (m), from?, to?           N(0, std^2) on each coordinate of every
                                                     arm's measured flange position
``actuator_fault`` ``arm``, ``joint``, from, to      that joint's velocity target is held at 0
                                                     (a stuck joint), after the controller
=================  ================================  ===========================================

Arm and joint ids are 1-based, as everywhere a user sees them. Random faults draw from one
generator per entry, seeded from the scenario's ``seed`` and the entry's index, so a run
repeats exactly and one fault's draws do not depend on the others.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Literal

import networkx as nx
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from iiwa_coop.arm import ARM_DOF
from iiwa_coop.errors import ConfigError

if TYPE_CHECKING:
    from iiwa_coop.config import Scenario
    from iiwa_coop.topology import Schedule

_Finite = Annotated[float, Field(allow_inf_nan=False)]
_Edge = Annotated[list[int], Field(min_length=2, max_length=2)]


class _Fault(BaseModel):
    model_config = ConfigDict(
        extra="forbid", strict=True, frozen=True, validate_by_name=True, validate_by_alias=True
    )

    def window_s(self, duration_s: float) -> tuple[float, float]:
        """``(from, to)`` in seconds, the defaults resolved."""
        start = getattr(self, "start", None)
        end = getattr(self, "end", None)
        return (0.0 if start is None else start, duration_s if end is None else end)


class LinkDown(_Fault):
    type: Literal["link_down"]
    edge: _Edge
    start: _Finite = Field(alias="from")
    end: _Finite = Field(alias="to")


class PacketLoss(_Fault):
    type: Literal["packet_loss"]
    probability: Annotated[float, Field(gt=0, le=1)]
    edges: list[_Edge] | None = None
    start: _Finite | None = Field(None, alias="from")
    end: _Finite | None = Field(None, alias="to")


class Delay(_Fault):
    type: Literal["delay"]
    steps: Annotated[int, Field(ge=1)]
    start: _Finite | None = Field(None, alias="from")
    end: _Finite | None = Field(None, alias="to")


class LeaderLoss(_Fault):
    type: Literal["leader_loss"]
    arm: int
    at: _Finite

    def window_s(self, duration_s: float) -> tuple[float, float]:
        return (self.at, duration_s)


class SensorNoise(_Fault):
    type: Literal["sensor_noise"]
    std: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    start: _Finite | None = Field(None, alias="from")
    end: _Finite | None = Field(None, alias="to")


class ActuatorFault(_Fault):
    type: Literal["actuator_fault"]
    arm: int
    joint: int
    start: _Finite = Field(alias="from")
    end: _Finite = Field(alias="to")


FAULT_MODELS: dict[str, type[_Fault]] = {
    "link_down": LinkDown,
    "packet_loss": PacketLoss,
    "delay": Delay,
    "leader_loss": LeaderLoss,
    "sensor_noise": SensorNoise,
    "actuator_fault": ActuatorFault,
}
Fault = Annotated[
    LinkDown | PacketLoss | Delay | LeaderLoss | SensorNoise | ActuatorFault,
    Field(discriminator="type"),
]


@dataclass(frozen=True)
class FaultWindow:
    """One fault's window, for figures: ``label`` reads e.g. ``faults[1] link_down 2-7``."""

    index: int
    type: str
    label: str
    start_s: float
    end_s: float


def fault_label(index: int, fault: _Fault) -> str:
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


# ----------------------------------------------------------------------------- load-time checks


def check_faults(s: Scenario) -> list[str]:
    """Check ``s.faults`` against the arms, graphs and duration; raise ConfigError on the
    first error, return warnings (faults with no effect, components left without a leader)."""
    from iiwa_coop.config import topology_edges

    n, duration = s.arms.count, s.duration
    graph_edges = {
        (min(a, b), max(a, b))
        for entry in [s.topology, *s.topology.switches]
        for a, b in topology_edges(s, entry)
    }
    leaders_ever = {a for entry in [s.topology, *s.topology.switches] for a in entry.leaders}
    centralized = s.controller.method == "centralized"
    warnings: list[str] = []
    for k, fault in enumerate(s.faults):
        key = f"faults[{k}]"
        _check_window(key, fault, duration)
        edges = [fault.edge] if fault.type == "link_down" else (getattr(fault, "edges", None) or [])
        for m, edge in enumerate(edges):
            edge_key = f"{key}.edge" if fault.type == "link_down" else f"{key}.edges[{m}]"
            _check_edge(edge_key, edge, n)
            if (min(edge), max(edge)) not in graph_edges:
                warnings.append(f"{edge_key}: {edge} is never an edge of the graph; no effect")
        if fault.type in ("leader_loss", "actuator_fault"):
            _check_id(f"{key}.arm", fault.arm, n, "arm")
        if fault.type == "actuator_fault":
            _check_id(f"{key}.joint", fault.joint, ARM_DOF, "joint")
        if fault.type == "leader_loss" and not centralized and fault.arm not in leaders_ever:
            warnings.append(f"{key}.arm: arm {fault.arm} is never a leader; no effect")
        if fault.type == "delay" and fault.steps * s.control_dt >= duration:
            raise ConfigError(
                f"{key}.steps", fault.steps, f"expected a delay shorter than the run ({duration} s)"
            )
    return warnings + _leaderless_warnings(s)


def _check_window(key: str, fault: _Fault, duration_s: float) -> None:
    start, end = fault.window_s(duration_s)
    start_key = f"{key}.at" if fault.type == "leader_loss" else f"{key}.from"
    if not 0.0 <= start < duration_s:
        raise ConfigError(start_key, start, f"expected a time inside the run [0, {duration_s})")
    if not start < end <= duration_s:
        raise ConfigError(
            f"{key}.to", end, f"expected from ({start:g}) < to <= duration ({duration_s:g})"
        )


def _check_id(key: str, value: int, count: int, what: str) -> None:
    if not 1 <= value <= count:
        raise ConfigError(key, value, f"expected a {what} id, an integer in 1..{count}")


def _check_edge(key: str, edge: list[int], n_arms: int) -> None:
    for value in edge:
        if not 1 <= value <= n_arms:
            raise ConfigError(key, edge, f"expected a pair [i, j] of arm ids in 1..{n_arms}")
    if edge[0] == edge[1]:
        raise ConfigError(key, edge, "expected two different arms (no self-loops)")


def _leaderless_warnings(s: Scenario) -> list[str]:
    """Components that link_down and leader_loss faults leave without a leader, per interval
    over which the graph, the links down and the leaders lost are all constant."""
    from iiwa_coop.config import topology_edges

    entries = [s.topology, *s.topology.switches]
    starts = [0.0] + [sw.at for sw in s.topology.switches]
    cuts = [f for f in s.faults if f.type in ("link_down", "leader_loss")]
    times = sorted({*starts, *(t for f in cuts for t in f.window_s(s.duration))} - {s.duration})
    warnings = []
    for a, b in zip(times, [*times[1:], s.duration], strict=True):
        k = int(np.searchsorted(starts, a, side="right")) - 1
        active = [
            (i, f)
            for i, f in enumerate(s.faults)
            if f in cuts and f.window_s(s.duration)[0] <= a < f.window_s(s.duration)[1]
        ]
        if not active:
            continue
        down = {(min(f.edge), max(f.edge)) for _, f in active if f.type == "link_down"}
        lost = {f.arm for _, f in active if f.type == "leader_loss"}
        leaders = (
            set(range(1, s.arms.count + 1))
            if s.controller.method == "centralized"
            else set(entries[k].leaders)
        ) - lost
        graph = nx.Graph()
        graph.add_nodes_from(range(1, s.arms.count + 1))
        graph.add_edges_from(
            e for e in ((min(p), max(p)) for p in topology_edges(s, entries[k])) if e not in down
        )
        causes = ", ".join(f"faults[{i}]" for i, _ in active)
        for component in nx.connected_components(graph):
            if not component & leaders:
                warnings.append(
                    f"faults: for {a:g} s <= t < {b:g} s arms {sorted(component)} have no leader "
                    f"in their component ({causes}): they cannot learn the command and will drift"
                )
    return warnings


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
        faults: Sequence[_Fault],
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
        self._by_type = {
            t: [k for k, f in enumerate(self.faults) if f.type == t] for t in FAULT_MODELS
        }
        network_types = ("link_down", "packet_loss", "delay", "leader_loss")
        self.has_network = any(self._by_type[t] for t in network_types)
        self.has_sensor = bool(self._by_type["sensor_noise"])
        self.has_actuator = bool(self._by_type["actuator_fault"])
        self._network_cache: dict[bytes, tuple[np.ndarray, int, np.ndarray]] = {}
        self.max_delay_steps = max(
            (self.faults[k].steps for k in self._by_type["delay"]), default=0
        )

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
        for k in self._by_type["link_down"]:
            if self._on(k, step):
                up[self._pairs[k]] = False
        return up

    def lost(self, step: int) -> np.ndarray | None:
        """(P,) bool: messages packet loss drops now; None if no packet_loss fault is on.
        Each fault draws once per pair it covers, on every step it is in force."""
        lost = None
        for k in self._by_type["packet_loss"]:
            if self._on(k, step):
                pairs = self._pairs[k]
                drop = self._rngs[k].random(pairs.size) < self.faults[k].probability
                lost = np.zeros(self.n_pairs, bool) if lost is None else lost
                lost[pairs[drop]] = True
        return lost

    def delay_steps(self, step: int) -> int:
        """The largest delay in force now, in control periods (0: none)."""
        on = [self.faults[k].steps for k in self._by_type["delay"] if self._on(k, step)]
        return max(on, default=0)

    def lost_leaders(self, step: int) -> np.ndarray:
        """(N,) bool: arms that no longer hear the command."""
        lost = np.zeros(self.n_arms, bool)
        for k in self._by_type["leader_loss"]:
            if self._on(k, step):
                lost[self.faults[k].arm - 1] = True
        return lost

    def sensor_noise(self, step: int) -> np.ndarray | None:
        """(N, 3) noise to add to the measured flange positions (m); None if none is on."""
        noise = None
        for k in self._by_type["sensor_noise"]:
            if self._on(k, step):
                draw = self.faults[k].std * self._rngs[k].standard_normal((self.n_arms, 3))
                noise = draw if noise is None else noise + draw
        return noise

    def stuck_joints(self, step: int) -> np.ndarray | None:
        """(N, 7) bool: joints whose velocity target is held at zero now; None if none."""
        stuck = None
        for k in self._by_type["actuator_fault"]:
            if self._on(k, step):
                stuck = np.zeros((self.n_arms, ARM_DOF), bool) if stuck is None else stuck
                stuck[self.faults[k].arm - 1, self.faults[k].joint - 1] = True
        return stuck


def _pair_indices(fault: _Fault, message_pairs: np.ndarray) -> np.ndarray:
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
