"""What each arm hears from its neighbours: the messages ``vhat_j`` and ``d_j`` (docs/paper.md).

Arm i receives, from every neighbour j of the topology in force, j's velocity estimate
``vhat_j`` and displacement ``d_j = r_j(t) - r_j(0)``, and j's estimate ``rate_j`` of the
command's rate of change (the observer's shared-rate hold, :mod:`iiwa_coop.control.observer`).
Only leaders (``b_i = 1``) hear the command node (``v_d``, ``d_0``, and its rate). Messages
are kept per directed pair (src -> dst), so the controller computes arm i's row only from
arm i's own state and what was delivered to it.

With communication faults (:class:`~iiwa_coop.comms.faults.FaultPlan`) every directed pair of the
schedule has a mailbox holding the last value received and the step it was sent at:

- a pair is *up* when the topology in force sends it and no ``link_down`` cuts it; a pair
  that is not up is not delivered and its mailbox is emptied (the receiver knows the link
  is gone and drops the neighbour from its sums, a_ij = 0);
- a message arrives on an up pair unless ``packet_loss`` drops it; under ``delay`` the one
  arriving at step n carries the sender's value of step n - steps (nothing arrives before
  step ``steps``);
- an up pair whose mailbox holds a value is delivered, so after a loss the receiver keeps
  using the last value it received;
- ``leader_loss`` clears b_i from its time on.

The paper's controller exchanges ``(vhat_j, d_j, rate_j)`` (:meth:`Network.exchange`); a
per-arm controller (:mod:`iiwa_coop.arms.interface`) sends a vector of any size, delivered by
the same rules (:meth:`Network.post`, which also says how old each message is).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from iiwa_coop.comms.faults import FaultPlan, network_faults_into
from iiwa_coop.comms.topology import Schedule
from iiwa_coop.jit import borrowing, njit, row1


@dataclass(frozen=True)
class Delivery:
    """The messages delivered in one control period: message p carries
    ``sent_vhat[src[p]]``, ``sent_disp[src[p]]`` and ``sent_rate[src[p]]`` to arm ``dst[p]``.

    Without faults ``sent_*`` are the senders' own arrays and ``src`` the topology's senders
    (the controller's kernel gathers them); with faults ``sent_*`` hold the messages as
    delivered and ``src`` is 0, 1, 2, ...

    ``irregular`` (N,) bool, only with communication faults: arm i heard, on a pair it also
    heard last period, a message whose age changed (held after a loss, the start or end of
    a delay), so a hold that extrapolates from the last two samples should restart.
    """

    src: np.ndarray  # (E,) row of sent_* that message p carries
    dst: np.ndarray  # (E,) receiving arm of each message
    sent_vhat: np.ndarray  # (S, 3) velocity estimates sent
    sent_disp: np.ndarray  # (S, 3) displacements d_j sent
    leaders: np.ndarray  # (N,) bool: who hears the command node now
    topology_index: int  # which entry of the schedule is in force
    sent_rate: np.ndarray  # (S, 3) estimates of the command's rate sent, m/s^2
    irregular: np.ndarray | None = None

    @property
    def vhat(self) -> np.ndarray:
        """(E, 3) the sender's velocity estimate of each message, as received."""
        return self.sent_vhat[self.src]

    @property
    def disp(self) -> np.ndarray:
        """(E, 3) the sender's displacement d_j of each message, as received."""
        return self.sent_disp[self.src]

    @property
    def rate(self) -> np.ndarray:
        """(E, 3) the sender's estimate of the command's rate of each message, as received."""
        return self.sent_rate[self.src]


@dataclass(frozen=True)
class Post:
    """The vectors delivered in one control period (:meth:`Network.post`): message p carries
    ``values[p]``, sent by arm ``sender[p]`` ``age_steps[p]`` periods ago, to arm ``dst[p]``;
    messages are in the order of the schedule's sorted (sender, receiver) pairs."""

    sender: np.ndarray  # (E,) sending arm of each message
    dst: np.ndarray  # (E,) receiving arm of each message
    values: np.ndarray  # (E, M) what each message carries
    age_steps: np.ndarray  # (E,) control periods since it was sent (0: this period)
    leaders: np.ndarray  # (N,) bool: who hears the command node now
    topology_index: int  # which entry of the schedule is in force


class Mail(NamedTuple):
    """The mailboxes of :class:`_Mailboxes` (its own arrays, so both loops share their
    state) and the scratch of one period's delivery, as the compiled loop reads them; with
    no communication faults, empty."""

    in_topology: np.ndarray  # (T, P) bool: the pairs each topology sends
    src: np.ndarray  # (P,) int64: each pair's sender
    dst: np.ndarray  # (P,) int64: each pair's receiver
    sent_vhat: np.ndarray  # (D, N, d) what every arm sent over the last D periods
    sent_disp: np.ndarray
    sent_rate: np.ndarray
    box_vhat: np.ndarray  # (P, d) the last value each pair received
    box_disp: np.ndarray
    box_rate: np.ndarray
    sent_step: np.ndarray  # (P,) int64: the step it was sent at (-1: empty)
    age_prev: np.ndarray  # (P,) int64
    rows: np.ndarray  # (P,) int64: 0, 1, 2, ...
    up: np.ndarray  # (P,) bool scratch: the pairs up this period
    lost: np.ndarray  # (P,) bool scratch: the pairs packet loss drops
    lost_leaders: np.ndarray  # (N,) bool scratch
    out_dst: np.ndarray  # (P,) int64: the delivered messages' receivers
    out_vhat: np.ndarray  # (P, d) the delivered messages
    out_disp: np.ndarray
    out_rate: np.ndarray
    irregular: np.ndarray  # (N,) bool: Delivery.irregular
    counts: np.ndarray  # (3,) int64: delivered, up, lost


class CompiledNetwork(NamedTuple):
    """The network as the compiled run loop delivers its messages (:meth:`Network.compiled`,
    :func:`plain_delivery`, :func:`mailed_delivery`): T topologies of at most E messages
    over N arms, the topology in force at each period of a chunk, and the mailboxes where
    communication faults route the messages (``mailed``)."""

    src: np.ndarray  # (T, E) int64: topology k's senders, its first n_messages[k] entries
    dst: np.ndarray  # (T, E) int64: their receivers
    n_messages: np.ndarray  # (T,) int64
    leaders: np.ndarray  # (T, N) bool: who hears the command node (before leader loss)
    topology: np.ndarray  # (C,) int64: the topology of each period of the chunk
    mailed: bool
    mail: Mail
    heard_leaders: np.ndarray  # (N,) bool: the leaders of the last period mailed
    no_restart: np.ndarray  # (N,) bool, all False: plain links never restart a hold


class Network:
    """Delivers neighbour messages through the switching topology of a :class:`Schedule`.

    ``centralized=True`` makes every arm a leader (B = I): the information upper bound.
    ``faults`` with communication faults routes every exchange through the mailboxes;
    without, the exchange is a plain gather. ``dim``: the length of each message's vectors
    (3, or 6 for ``controller.task: pose``).
    """

    def __init__(
        self,
        schedule: Schedule,
        centralized: bool = False,
        faults: FaultPlan | None = None,
        dim: int = 3,
    ) -> None:
        self.schedule = schedule
        self._links = [
            (np.array(t.msg_src, np.int64), np.array(t.msg_dst, np.int64))
            for t in schedule.topologies
        ]
        self._leaders = [
            np.ones(t.n_arms, bool) if centralized else np.array(t.leaders, bool)
            for t in schedule.topologies
        ]
        self._faults = faults if faults is not None and faults.has_network else None
        self._mail = (
            None if self._faults is None else _Mailboxes(schedule, self._faults, (dim, dim, dim))
        )
        self._posts: _Mailboxes | None = None  # those of post(), made at its first call

    def exchange(
        self, t_s: float, vhat: np.ndarray, disp: np.ndarray, rate: np.ndarray | None = None
    ) -> Delivery:
        """The messages of the period at ``t_s``; ``rate`` None: the senders share no rate
        estimate (holds other than shared-rate), sent as zeros."""
        k = self.schedule.index_at(t_s)
        if rate is None:
            rate = np.zeros_like(vhat)
        if self._mail is not None:
            return self._mail.exchange(t_s, k, vhat, disp, rate, self._leaders[k])
        src, dst = self._links[k]
        return Delivery(src, dst, vhat, disp, self._leaders[k], k, rate)

    def post(self, t_s: float, sent: np.ndarray) -> Post:
        """Deliver ``sent`` (N, M), row j what arm j sends in the period at ``t_s``, by the
        rules of :meth:`exchange` (the same faults, drawn the same way). Use one of
        :meth:`post` and :meth:`exchange` per network: they share its mailboxes' state."""
        k = self.schedule.index_at(t_s)
        sent = np.ascontiguousarray(sent, dtype=np.float64)
        if self._faults is None:
            src, dst = self._links[k]
            return Post(src, dst, sent[src], np.zeros(src.size, np.int64), self._leaders[k], k)
        widths = (sent.shape[1], 0, 0)
        if self._posts is None or self._posts.widths != widths:
            self._posts = _Mailboxes(self.schedule, self._faults, widths)
        mail = self._posts
        none = np.zeros((len(sent), 0))
        heard = mail.exchange(t_s, k, sent, none, none, self._leaders[k])
        pairs = np.flatnonzero(mail.sent_step >= 0)  # the pairs delivered, in order
        age = self._faults.step_of(t_s) - mail.sent_step[pairs]
        return Post(mail.src[pairs], heard.dst, heard.sent_vhat, age, heard.leaders, k)

    def compiled(self, periods: int) -> CompiledNetwork:
        """The network as the compiled run loop delivers it, for chunks of up to
        ``periods`` periods (:class:`CompiledNetwork`); its mailboxes are this network's."""
        n_arms = self.schedule.n_arms
        width = max(max(src.size for src, _ in self._links), 1)
        src = np.zeros((len(self._links), width), np.int64)
        dst = np.zeros_like(src)
        for k, (s, d) in enumerate(self._links):
            src[k, : s.size], dst[k, : d.size] = s, d
        n_messages = np.array([s.size for s, _ in self._links], np.int64)
        mail = self._mail.compiled() if self._mail is not None else _no_mail(n_arms)
        return CompiledNetwork(
            src, dst, n_messages, np.array(self._leaders), np.zeros(periods, np.int64),
            self._mail is not None, mail, np.zeros(n_arms, np.bool_),
            np.zeros(n_arms, np.bool_),
        )  # fmt: skip

    def topologies_into(self, out: np.ndarray, first: int, dt_s: float) -> None:
        """``out[m]``: the index of the topology in force in period ``first + m`` (of
        ``dt_s``), as :meth:`exchange` finds it."""
        t_s = np.arange(first, first + out.size) * dt_s
        out[:] = np.searchsorted(self.schedule.times_s, t_s, side="right") - 1

    def take_counts(self, compiled: CompiledNetwork) -> None:
        """The counts of the last period the compiled loop delivered, as :meth:`telemetry`
        reports them."""
        if self._mail is not None:
            _, n_up, n_lost = compiled.mail.counts
            self._mail.counts = {"links_up": np.array(n_up), "messages_lost": np.array(n_lost)}

    def leaders_at(self, t_s: float) -> np.ndarray:
        """(N,) bool: who hears the command node in the period at ``t_s`` (leader loss
        applied), as the period's delivery will say."""
        k = self.schedule.index_at(t_s)
        if self._faults is None:
            return self._leaders[k]
        return self._leaders[k] & ~self._faults.network_state(self._faults.step_of(t_s))[2]

    def telemetry(self) -> dict[str, np.ndarray]:
        """Counts of the last exchange, with communication faults only: ``links_up``
        (directed pairs up) and ``messages_lost`` (dropped by packet loss)."""
        mail = self._posts if self._posts is not None else self._mail
        return {} if mail is None else mail.counts


class InboxLayout:
    """Which slot of each arm's inbox holds which sender's messages: one slot per arm that
    sends to it in any graph of the schedule (``pairs``, (P, 2) directed (src, dst)), in
    ascending order of the senders."""

    senders: list[list[int]]
    """``senders[dst]``: the arms whose messages can reach arm ``dst``, ascending; slot ``k``
    of its inbox holds ``senders[dst][k]``'s."""
    width: int
    """The largest inbox's number of slots (0 without pairs)."""
    index: np.ndarray
    """(N, N) int64: ``index[src, dst]`` the slot of arm ``dst``'s inbox that arm ``src``'s
    messages go to; -1 where ``src`` never sends to ``dst``."""

    def __init__(self, pairs: np.ndarray, n_arms: int) -> None:
        self.senders = [sorted(int(j) for j in pairs[pairs[:, 1] == i, 0]) for i in range(n_arms)]
        self.width = max((len(s) for s in self.senders), default=0)
        self.index = np.full((n_arms, n_arms), -1, np.int64)
        for i, senders in enumerate(self.senders):
            for k, j in enumerate(senders):
                self.index[j, i] = k


def _no_mail(n_arms: int) -> Mail:
    """The empty :class:`Mail` of a network without communication faults."""
    pairs, arms = np.zeros(0, np.int64), np.zeros(n_arms, np.bool_)
    return Mail(
        np.zeros((1, 0), np.bool_), pairs, pairs, np.zeros((1, n_arms, 0)),
        np.zeros((1, n_arms, 0)), np.zeros((1, n_arms, 0)), np.zeros((0, 0)), np.zeros((0, 0)),
        np.zeros((0, 0)), pairs, pairs, pairs, np.zeros(0, np.bool_), np.zeros(0, np.bool_),
        arms, pairs, np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), arms.copy(),
        np.zeros(3, np.int64),
    )  # fmt: skip


class _Mailboxes:
    """One mailbox per directed pair of ``schedule.message_pairs``, and a ring buffer of
    what every arm sent over the last ``max_delay_steps + 1`` periods. ``widths``: the sizes of
    the three vectors each message carries (``vhat``, ``d``, ``rate``; or a
    :meth:`Network.post` vector and two empty ones)."""

    def __init__(
        self, schedule: Schedule, faults: FaultPlan, widths: tuple[int, int, int] = (3, 3, 3)
    ) -> None:
        self.faults = faults
        pairs = schedule.message_pairs
        self.src, self.dst = pairs[:, 0], pairs[:, 1]
        self.in_topology = [schedule.active_mask(k) for k in range(len(schedule.topologies))]
        n_pairs, n_arms = len(pairs), schedule.n_arms
        self.depth = faults.max_delay_steps + 1
        self.widths = widths
        self.sent_vhat = np.zeros((self.depth, n_arms, widths[0]))
        self.sent_disp = np.zeros((self.depth, n_arms, widths[1]))
        self.sent_rate = np.zeros((self.depth, n_arms, widths[2]))
        self.box_vhat = np.zeros((n_pairs, widths[0]))
        self.box_disp = np.zeros((n_pairs, widths[1]))
        self.box_rate = np.zeros((n_pairs, widths[2]))
        self.sent_step = np.full(n_pairs, -1, np.int64)  # -1: empty
        self.age_prev = np.full(n_pairs, -1, np.int64)
        self.n_arms = n_arms
        self._no_loss = np.zeros(n_pairs, np.bool_)
        self._rows = np.arange(n_pairs, dtype=np.int64)
        self.counts: dict[str, np.ndarray] = {}

    def compiled(self) -> Mail:
        """These mailboxes as the compiled loop reads them (:class:`Mail`)."""
        n_pairs, n_arms = self.src.size, self.n_arms
        return Mail(
            np.array(self.in_topology, np.bool_).reshape(-1, n_pairs),
            self.src.astype(np.int64), self.dst.astype(np.int64), self.sent_vhat,
            self.sent_disp, self.sent_rate, self.box_vhat, self.box_disp, self.box_rate,
            self.sent_step, self.age_prev, self._rows, np.zeros(n_pairs, np.bool_),
            np.zeros(n_pairs, np.bool_), np.zeros(n_arms, np.bool_),
            np.zeros(n_pairs, np.int64), np.zeros_like(self.box_vhat),
            np.zeros_like(self.box_disp), np.zeros_like(self.box_rate),
            np.zeros(n_arms, np.bool_), np.zeros(3, np.int64),
        )  # fmt: skip

    def exchange(
        self,
        t_s: float,
        k: int,
        vhat: np.ndarray,
        disp: np.ndarray,
        rate: np.ndarray,
        leaders: np.ndarray,
    ) -> Delivery:
        f = self.faults
        step = f.step_of(t_s)
        slot = step % self.depth
        self.sent_vhat[slot], self.sent_disp[slot], self.sent_rate[slot] = vhat, disp, rate
        links_up, delay, lost_leaders = f.network_state(step)
        lost = f.lost(step)
        n_pairs = self.src.size
        out_dst = np.empty(n_pairs, np.int64)
        out_vhat = np.empty((n_pairs, self.box_vhat.shape[1]))
        out_disp, out_rate = np.empty_like(self.box_disp), np.empty_like(self.box_rate)
        irregular = np.zeros(self.n_arms, np.bool_)
        counts = np.zeros(3, np.int64)
        _deliver(
            step,
            delay,
            self.in_topology[k] & links_up,
            self._no_loss if lost is None else lost,
            self.src,
            self.dst,
            self.sent_vhat,
            self.sent_disp,
            self.sent_rate,
            self.box_vhat,
            self.box_disp,
            self.box_rate,
            self.sent_step,
            self.age_prev,
            out_dst,
            out_vhat,
            out_disp,
            out_rate,
            irregular,
            counts,
        )
        n, n_up, n_lost = counts
        self.counts = {"links_up": np.array(n_up), "messages_lost": np.array(n_lost)}
        return Delivery(
            self._rows[:n],
            out_dst[:n],
            out_vhat[:n],
            out_disp[:n],
            leaders & ~lost_leaders,
            k,
            out_rate[:n],
            irregular,
        )


@borrowing(cache=True)
def _deliver(
    step, delay, up, lost, src, dst, sent_vhat, sent_disp, sent_rate, box_vhat, box_disp,
    box_rate, sent_step, age_prev, out_dst, out_vhat, out_disp, out_rate, irregular, counts,
):  # fmt: skip
    """One period of the mailboxes (module docstring), pair by pair in order. Writes the
    delivered messages to ``out_*`` and ``counts`` = (delivered, up, lost)."""
    depth = sent_vhat.shape[0]
    n = 0
    for p in range(src.size):
        if not up[p]:
            sent_step[p] = -1
            age_prev[p] = -1
            continue
        counts[1] += 1
        if lost[p]:
            counts[2] += 1
        elif step >= delay:
            old = (step - delay) % depth
            row1(box_vhat, p, sent_vhat[old, src[p]])
            row1(box_disp, p, sent_disp[old, src[p]])
            row1(box_rate, p, sent_rate[old, src[p]])
            sent_step[p] = step - delay
        if sent_step[p] < 0:
            age_prev[p] = -1
            continue
        age = step - sent_step[p]
        if age_prev[p] >= 0 and age != age_prev[p]:
            irregular[dst[p]] = True
        age_prev[p] = age
        out_dst[n] = dst[p]
        row1(out_vhat, n, box_vhat[p])
        row1(out_disp, n, box_disp[p])
        row1(out_rate, n, box_rate[p])
        n += 1
    counts[0] = n


@njit(cache=True, inline="always")
def plain_delivery(net, k, vhat, disp, rate):
    """What :meth:`Network.exchange` delivers through topology ``k`` without communication
    faults, of the senders' ``vhat``, ``disp`` and ``rate`` (N, d): ``(src, dst, sent_vhat,
    sent_disp, sent_rate, leaders, restart)`` as :class:`Delivery` holds them (``restart``
    its ``irregular``: none)."""
    n = net.n_messages[k]
    return net.src[k, :n], net.dst[k, :n], vhat, disp, rate, net.leaders[k], net.no_restart


@njit(cache=True)
def mailed_delivery(net, faults, step, k, vhat, disp, rate):
    """What :meth:`Network.exchange` delivers at step ``step`` through topology ``k`` and
    the mailboxes, ``faults`` a :class:`~iiwa_coop.comms.faults.FaultTable` after
    :func:`~iiwa_coop.comms.faults.faults_at`, as :func:`plain_delivery` returns it
    (``restart`` the arms whose messages' age changed); the leaders also into
    ``net.heard_leaders``."""
    mail = net.mail
    slot = step % mail.sent_vhat.shape[0]
    for i in range(vhat.shape[0]):
        row1(mail.sent_vhat[slot], i, vhat[i])
        row1(mail.sent_disp[slot], i, disp[i])
        row1(mail.sent_rate[slot], i, rate[i])
    delay = network_faults_into(
        faults, step, mail.in_topology[k], mail.up, mail.lost, mail.lost_leaders
    )
    mail.irregular[:] = False
    mail.counts[:] = 0
    _deliver(
        step, delay, mail.up, mail.lost, mail.src, mail.dst, mail.sent_vhat, mail.sent_disp,
        mail.sent_rate, mail.box_vhat, mail.box_disp, mail.box_rate, mail.sent_step,
        mail.age_prev, mail.out_dst, mail.out_vhat, mail.out_disp, mail.out_rate,
        mail.irregular, mail.counts,
    )  # fmt: skip
    n = mail.counts[0]
    for i in range(net.heard_leaders.size):
        net.heard_leaders[i] = net.leaders[k, i] and not mail.lost_leaders[i]
    return (
        mail.rows[:n], mail.out_dst[:n], mail.out_vhat[:n], mail.out_disp[:n],
        mail.out_rate[:n], net.heard_leaders, mail.irregular,
    )  # fmt: skip
