"""N per-arm controllers (:class:`~iiwa_coop.arms.interface.ArmController`) as the one
:class:`~iiwa_coop.control.controller.Controller` that the simulation loop runs.

Each period :class:`ArmTeam` hands arm i only what is arm i's (module
:mod:`iiwa_coop.arms.interface`): its own rows of the sensing, copied; the command while it is
a leader; and the messages the network (:meth:`iiwa_coop.comms.network.Network.post`, with the
scenario's faults and topology switches) delivered to it, in fixed slots. A failure inside a
controller's code stops the run as diverged (:class:`~iiwa_coop.errors.ControllerError`),
keeping what was recorded.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from iiwa_coop.arms.interface import ArmController, ArmLimits, ArmView, Command, Inbox
from iiwa_coop.comms.network import InboxLayout, Network, Post
from iiwa_coop.control.controller import Sensing, command_rate
from iiwa_coop.errors import ControllerError, IiwaCoopError, short_repr
from iiwa_coop.trajectory import Trajectory
from iiwa_coop.world.arm import ARM_DOF

TEAM_SIGNALS = ("leaders", "topology_index")
"""What the team itself records besides its arms' telemetry (names an arm may not use)."""


class ArmTeam:
    """Runs ``arms[i]`` as arm i's controller (module docstring); ``name`` says which
    controller it is in error messages (e.g. ``examples.my_controller:ConsensusArm``)."""

    def __init__(
        self,
        arms: Sequence[ArmController],
        network: Network,
        trajectory: Trajectory,
        limits: ArmLimits,
        dt_s: float,
        name: str,
    ) -> None:
        self.arms, self.network, self.trajectory = list(arms), network, trajectory
        self.limits, self.dt_s, self.name = limits, dt_s, name
        n_arms = network.schedule.n_arms
        if len(self.arms) != n_arms:
            raise ControllerError(f"{name}: {len(self.arms)} controllers for {n_arms} arms")
        sizes = {int(arm.message_size) for arm in self.arms}
        if len(sizes) != 1:
            raise ControllerError(f"{name}: the arms declare message sizes {sorted(sizes)}")
        self.message_size = sizes.pop()
        self._senders, self._slot = _slots(network.schedule.message_pairs, n_arms)
        self._telemetry = [getattr(arm, "telemetry", None) for arm in self.arms]
        self._v_d_prev: np.ndarray | None = None
        self._post: Post | None = None
        self._signals: dict[str, np.ndarray] = {}
        self._names: tuple[tuple[str, tuple[int, ...], str], ...] | None = None
        # the periods in which an arm said ``step_capped``; None: no arm says it
        capped = any(hasattr(arm, "step_capped") for arm in self.arms)
        self.step_cap_periods: int | None = 0 if capped else None

    def reset(self, sensing: Sensing) -> None:
        self._v_d_prev, self._names, self._signals = None, None, {}
        if self.step_cap_periods is not None:
            self.step_cap_periods = 0
        views = self._views(0.0, self.dt_s, sensing, np.zeros(3))
        for i, (arm, view) in enumerate(zip(self.arms, views, strict=True)):
            self._call(i, "reset", arm.reset, view)

    def command(self, t_s: float, sensing: Sensing, dt_s: float) -> np.ndarray:
        """One period: each arm's view, its message, the network's delivery, its act."""
        views = self.sense(t_s, sensing, dt_s)
        sent = np.zeros((len(self.arms), self.message_size))
        for i, (arm, view) in enumerate(zip(self.arms, views, strict=True)):
            sent[i] = self._vector(i, "send", self._call(i, "send", arm.send, view), sent.shape[1])
        inboxes = self.deliver(t_s, sent)
        x = np.empty((len(self.arms), ARM_DOF))
        for i, (arm, view, inbox) in enumerate(zip(self.arms, views, inboxes, strict=True)):
            x[i] = self._vector(i, "act", self._call(i, "act", arm.act, view, inbox), ARM_DOF)
        if self.step_cap_periods is not None and any(
            getattr(arm, "step_capped", False) for arm in self.arms
        ):
            self.step_cap_periods += 1
        self._record(self._post)
        return x

    def sense(self, t_s: float, sensing: Sensing, dt_s: float) -> list[ArmView]:
        """Every arm's view of the period at ``t_s`` (call it once per period, in order: the
        command node's rate a_d is the change of v_d since the last call)."""
        v_d = self.trajectory.velocity(t_s)
        a_d = command_rate(v_d, self._v_d_prev, dt_s)
        self._v_d_prev = v_d
        return self._views(t_s, dt_s, sensing, a_d)

    def deliver(self, t_s: float, sent: np.ndarray) -> list[Inbox]:
        """Every arm's inbox when arm j sends ``sent[j]`` (N, message_size) in the period at
        ``t_s``, through the network (once per period, in order: it holds the mailboxes)."""
        self._post = self.network.post(t_s, sent)
        return self._inboxes(self._post)

    def telemetry(self) -> dict[str, np.ndarray]:
        """The arms' telemetry stacked over the arms (arm i in row i), then who led and
        which graph was in force."""
        return self._signals

    def _views(self, t_s: float, dt_s: float, sensing: Sensing, a_d: np.ndarray) -> list[ArmView]:
        """Each arm's view; its arrays are read-only views of one copy of that arm's own
        values (joints, flange, Jacobian: 31 numbers), so none holds another arm's."""
        leaders = self.network.leaders_at(t_s)
        k = self.network.schedule.index_at(t_s)
        traj = self.trajectory
        command = Command(
            _frozen(traj.displacement(t_s)), _frozen(traj.velocity(t_s)), _frozen(a_d)
        )
        n_arms = len(self.arms)
        own = np.concatenate((sensing.q, sensing.ee_pos, sensing.jac.reshape(n_arms, -1)), axis=1)
        views = []
        for i in range(n_arms):
            row = _frozen(own[i])
            q, flange, jac = row[:ARM_DOF], row[ARM_DOF : ARM_DOF + 3], row[ARM_DOF + 3 :]
            cmd = command if leaders[i] else None
            views.append(
                ArmView(i, t_s, dt_s, q, flange, jac.reshape(3, ARM_DOF), self.limits, cmd, k)
            )
        return views

    def _inboxes(self, post: Post) -> list[Inbox]:
        n_arms, n_slots = len(self.arms), len(self._senders[0])
        messages = np.zeros((n_arms, n_slots, self.message_size))
        delivered = np.zeros((n_arms, n_slots), dtype=np.bool_)
        age = np.full((n_arms, n_slots), -1, dtype=np.int64)
        slot = self._slot[post.dst, post.sender]
        messages[post.dst, slot] = post.values
        delivered[post.dst, slot] = True
        age[post.dst, slot] = post.age_steps
        return [
            Inbox(senders, _frozen(messages[i]), _frozen(delivered[i]), _frozen(age[i]))
            for i, senders in enumerate(self._senders)
        ]

    def _call(self, i: int, what: str, method: Callable[..., Any], *args: object) -> Any:
        """``method(*args)`` of arm i's controller; what it raises becomes ControllerError."""
        try:
            return method(*args)
        except (IiwaCoopError, MemoryError):
            raise
        except Exception as err:
            raise ControllerError(
                f"arm {i + 1}: {self.name}.{what} raised {type(err).__name__}: {err}"
            ) from err

    def _vector(self, i: int, what: str, value: object, size: int) -> np.ndarray:
        try:
            out = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            out = np.zeros(0)
        if out.shape != (size,):
            raise ControllerError(
                f"arm {i + 1}: {self.name}.{what} returned {short_repr(value)}; "
                f"expected an array of {size} numbers"
            )
        return out

    def _record(self, post: Post | None) -> None:
        """Stack the arms' telemetry (the same names and shapes for every arm and period:
        the recorder's rows are fixed by the first)."""
        assert post is not None  # deliver() ran this period
        team = {"leaders": post.leaders, "topology_index": np.array(post.topology_index)}
        if not any(self._telemetry):
            self._signals = team
            return
        tables = []
        for i, method in enumerate(self._telemetry):
            table = {} if method is None else self._call(i, "telemetry", method)
            tables.append({str(k): np.asarray(v) for k, v in dict(table).items()})
        layout = tuple((k, v.shape, v.dtype.kind) for k, v in tables[0].items())
        for i, table in enumerate(tables):
            got = tuple((k, v.shape, v.dtype.kind) for k, v in table.items())
            if got != (layout if self._names is None else self._names):
                raise ControllerError(
                    f"arm {i + 1}: {self.name}.telemetry() gave {short_repr(got)}; expected "
                    "the same names, shapes and kinds for every arm and every period"
                )
        reserved = [k for k, _, _ in layout if k in TEAM_SIGNALS]
        if reserved:
            raise ControllerError(f"{self.name}.telemetry(): {reserved} are the team's names")
        self._names = layout
        self._signals = {k: np.stack([t[k] for t in tables]) for k, _, _ in layout} | team


def _slots(pairs: np.ndarray, n_arms: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Each arm's inbox senders (read-only, ascending, -1 padding to the largest inbox) and
    ``slot[dst, src]``, the slot of the message src -> dst
    (:class:`~iiwa_coop.comms.network.InboxLayout`)."""
    slots = InboxLayout(pairs, n_arms)
    padded = [_frozen(np.array(s + [-1] * (slots.width - len(s)), np.int64)) for s in slots.senders]
    return padded, slots.index.T.copy()


def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only copy of ``a`` (its own memory)."""
    out = np.array(a)
    out.flags.writeable = False
    return out
