"""Clearance: how close the arms come to one another, to the payload and to the pedestals,
measured by MuJoCo's own collision pipeline.

:class:`Clearance` keeps a copy of the scene's model in which every pair that counts can
collide (:func:`~iiwa_coop.world.scene.contact_bits` with contacts on, whatever the run's
own model has) within a margin a little beyond ``horizon_m`` (MuJoCo adds the two geoms'
margins, so each gets :data:`PROBE_MARGIN_SHARE` of it), and the floor none.
:meth:`Clearance.measure` poses that copy (``mj_kinematics``) and runs ``mj_collision`` as
the broad phase on a second copy, :func:`_broad_model`, which shares the posed data and in
which each cylinder collides as the capsule of its radius and half-length. The capsule
holds the cylinder, so a pair within the horizon is never lost, and MuJoCo collides
capsules in closed form (cylinders with an iterative convex solver, to 1e-6 m, about twice
the cost). Each pair that the broad phase keeps then gets ``mj_geomDistance`` on the probe
itself, with ``distmax = horizon_m`` and its ``fromto`` segment: the signed distance
(negative: interpenetrating) and the two closest points. (For convex pairs, MuJoCo's
contacts inside a margin and ``mj_geomDistance`` run different solvers, which differ by up
to 1e-4 m when geoms interpenetrate: the distance is always ``mj_geomDistance``'s.) No
force is ever computed: the copies are never stepped.

The pairs that count: geoms of two different arms; an arm and the payload, leaving out the
arm's links welded to the payload (:data:`~iiwa_coop.world.scene.WELDED_LINKS`, whose
contact is the grasp); an arm and a pedestal. The links of one arm never count (MuJoCo's
parent-child filter and the scene's <exclude> pairs), nor two bodies fixed to the world.
A distance is reported up to ``horizon_m``: a pair farther apart reads ``horizon_m``, as
``mj_geomDistance`` reads ``distmax``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import mujoco
import numpy as np

from iiwa_coop.jit import borrowing, is_compiled, njit, row1
from iiwa_coop.world.capi import (
    c_api_problem_once,
    call_geom_distance,
    call_model_data,
    data_fields,
    function_addresses,
    read_address,
    read_int,
)
from iiwa_coop.world.scene import Scene, contact_bits

CLEARANCE_HORIZON_M = 0.05
"""Distances are measured up to this (m); beyond it a pair reads this."""
SAFETY_DISTANCE_M = 0.01
"""The clearance a run should keep between any two arms and between arm and payload (m)."""
ARM_REACH_M = 1.36
"""Bound on the distance from an arm's base to any point of its collision geoms, at any
joint angles (m): the DH offsets 0.34 + 0.4 + 0.4 + 0.126 m plus the largest geom radius,
0.078 m. Two arms whose bases are farther apart than twice this plus the horizon never
come within the horizon, so their pair is not recorded."""
PROBE_MARGIN_SHARE = 0.6
"""Each probe geom's margin, as a share of the horizon: a pair's margin is 1.2 horizons, so
no pair within the horizon is missed by the broad phase's own distance tolerance."""
ARM_ARM, ARM_PAYLOAD, ARM_PEDESTAL = 1, 2, 3
"""The kinds of a counted geom pair (:attr:`Proximity.kind`)."""
ANCHOR_HORIZONS = 3.0
"""How far :meth:`Clearance.minima` looks at the states it anchors its bounds on, in
horizons (0.15 m at the default horizon)."""
BOUND_SLACK_M = 1e-3
"""Taken off every lower bound of :meth:`Clearance.minima` (m): a thousand times MuJoCo's
distance tolerance (``ccd_tolerance``, 1e-6 m), so that a distance computed a little low
is never skipped."""
ROWS_BEFORE_COMPILING = 1_000
"""Rows a process measures row by row, in all, before :meth:`Clearance.measure_rows` and
:meth:`Clearance.minima` take their compiled kernel, unless it is compiled already, in the
process or in numba's cache. So a short first run does not pay that kernel's first compile
(about 2 s of a cold start on this project's 2-core machine, in a slow hour), and many
short ones pay it after at most this many rows row by row (0.35 ms a row against 0.04 ms
compiled: about 0.3 s); numba's cache then keeps it for every later run."""
_rows_measured_row_by_row = 0
"""The rows this process has measured row by row (:func:`_takes_kernel`)."""


@dataclass(frozen=True)
class Proximity:
    """The counted geom pairs within the horizon at one state, each once, in the order of
    their geom ids: ``geom`` (k, 2) the two geom ids, an arm's first (of two arms, the
    lower-numbered), ``arm`` (k, 2) their arms (0-based; -1 for the payload or a
    pedestal), ``kind`` (k,) :data:`ARM_ARM`, :data:`ARM_PAYLOAD` or :data:`ARM_PEDESTAL`,
    ``dist_m`` (k,) the signed distance, ``point_m`` (k, 2, 3) the closest point on each
    geom (world frame, ``fromto``) and ``normal`` (k, 3) the unit normal from the first
    geom towards the second, ``(point_2 - point_1) / dist`` (zero where the geoms just
    touch)."""

    geom: np.ndarray
    arm: np.ndarray
    kind: np.ndarray
    dist_m: np.ndarray
    point_m: np.ndarray
    normal: np.ndarray


@dataclass(frozen=True)
class ClearanceMinima:
    """A run's closest approaches over its recorded rows, without the rows: for each kind of
    pair (arm-arm, arm-payload, arm-pedestal, in that order), ``min_m`` the smallest
    clearance (m; the horizon where no pair came within it; None where the kind has no
    pair or no row is finite) and ``at`` its row and column (of arm-arm, the pair of arms
    ``Clearance.arm_pairs``; else the arm), the first in row order (None where no pair came
    within the horizon); ``penetrating_rows`` the rows with any two bodies interpenetrating.
    The same figures as the series' (:func:`series_minima`), to the bit."""

    min_m: tuple[float | None, float | None, float | None]
    at: tuple[tuple[int, int] | None, tuple[int, int] | None, tuple[int, int] | None]
    penetrating_rows: int


def series_minima(
    series: tuple[np.ndarray, np.ndarray, np.ndarray], horizon_m: float
) -> ClearanceMinima:
    """The :class:`ClearanceMinima` of the series of :meth:`Clearance.measure_rows`."""
    mins: list[float | None] = []
    ats: list[tuple[int, int] | None] = []
    inside = np.zeros(len(series[0]), bool)
    for values in series:
        finite = np.isfinite(values)
        if not finite.any():
            mins.append(None)
            ats.append(None)
            continue
        inside |= np.where(finite, values, np.inf).min(axis=1) < 0.0
        mins.append(float(values[finite].min()))
        row, col = np.unravel_index(int(np.nanargmin(values)), values.shape)
        ats.append((int(row), int(col)) if mins[-1] < horizon_m else None)  # type: ignore[operator]
    return ClearanceMinima((mins[0], mins[1], mins[2]), (ats[0], ats[1], ats[2]), int(inside.sum()))


class PairTracker(NamedTuple):
    """What :func:`tracked_pairs` keeps from one state to the next: the anchor's broad
    model (address; margin ``anchor_m``), the counted pairs of the last anchor state
    within ``anchor_m`` (the first ``state[0]`` of ``pairs`` (M, 2) in the order of their
    geom ids, their ``kind``, distance ``dist_then`` and relative pose ``rel_then`` (M,
    12)), whether an anchor is set (``state[1]``), the geoms' poses then and how far each
    moved since (``motion``); and what the bounds read: the geoms that collide, their
    bounding radii, the probe data's geom poses, the recorded pairs of arms."""

    anchor: int
    anchor_m: float
    counted: np.ndarray
    geom_rbound: np.ndarray
    geom_pos: np.ndarray
    geom_mat: np.ndarray
    pair_index: np.ndarray
    pos_then: np.ndarray
    mat_then: np.ndarray
    motion: np.ndarray
    pairs: np.ndarray
    kind: np.ndarray
    dist_then: np.ndarray
    rel_then: np.ndarray
    state: np.ndarray


class Clearance:
    """The clearance of a scene's arms, state by state (see the module's docstring).

    After :meth:`measure`: ``arm_arm_m`` (P,) the smallest distance of each recorded pair
    of arms ``arm_pairs`` (P, 2) (0-based, ``i < j``); ``arm_payload_m`` (N,) each arm's
    to the payload; ``arm_pedestal_m`` (N,) each arm's to any pedestal; and for each, the
    geom ids of the closest pair (``*_geoms``, (., 2), -1 where beyond the horizon), the
    arm's geom first."""

    def __init__(self, scene: Scene, horizon_m: float = CLEARANCE_HORIZON_M) -> None:
        self.scene, self.horizon_m = scene, float(horizon_m)
        self.model = _probe_model(scene.model, self.horizon_m)
        self.broad = _broad_model(self.model)
        self.data = mujoco.MjData(self.model)
        model, n = self.model, scene.n_arms
        names = [model.geom(g).name for g in range(model.ngeom)]
        self.geom_arm = np.array([_arm_of(name) for name in names])
        self._payload_geom = model.geom_bodyid == scene.payload_body_id
        base = np.array([model.body(f"arm{i}/link0").id for i in range(1, n + 1)])
        mujoco.mj_kinematics(model, self.data)
        base_pos = self.data.xpos[base]
        i, j = np.triu_indices(n, 1)
        near = np.linalg.norm(base_pos[i] - base_pos[j], axis=1) <= 2 * ARM_REACH_M + horizon_m
        self.arm_pairs = np.column_stack([i[near], j[near]])
        self._pair_index = np.full((n, n), -1)
        self._pair_index[self.arm_pairs[:, 0], self.arm_pairs[:, 1]] = np.arange(near.sum())
        self.arm_arm_m = np.full(len(self.arm_pairs), self.horizon_m)
        self.arm_payload_m, self.arm_pedestal_m = (
            np.full(n, self.horizon_m),
            np.full(n, self.horizon_m),
        )
        self.arm_arm_geoms = np.full((len(self.arm_pairs), 2), -1)
        self.arm_payload_geoms, self.arm_pedestal_geoms = np.full((n, 2), -1), np.full((n, 2), -1)
        self._anchor: mujoco.MjModel | None = None  # minima's broad phase, made when needed

    def measure(self, qpos: np.ndarray) -> Proximity:
        """Pose the scene at ``qpos`` (the scene's whole qpos: payload, then arms), find the
        counted geom pairs within the horizon and their distances, and fill the per-pair
        minima. Returns those geom pairs."""
        model, data = self.model, self.data
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(self.broad, data)
        found = self._distances(*self._candidates())
        self._reduce(found)
        return found

    def _candidates(self) -> tuple[np.ndarray, np.ndarray]:
        """The counted geom pairs that ``mj_collision`` found within the broad model's
        margin, each once, the arm's geom first (of two arms, the lower arm's): (k, 2), and
        their kinds (k,); in the order of their geom ids, not of MuJoCo's contacts (which
        its broad phase may change)."""
        geoms = np.ascontiguousarray(self.data.contact.geom)  # the compiled calls' layout
        pairs, kind = counted_pairs(geoms, self.geom_arm, self._payload_geom)
        order = np.argsort(pairs[:, 0] * self.model.ngeom + pairs[:, 1])
        return pairs[order], kind[order]

    def _distances(self, pairs: np.ndarray, kind: np.ndarray) -> Proximity:
        """``mj_geomDistance`` (``distmax`` the horizon) of each candidate pair; those
        within the horizon."""
        model, data, h = self.model, self.data, self.horizon_m
        dist, fromto = np.empty(len(pairs)), np.zeros((len(pairs), 6))
        for k, (g1, g2) in enumerate(pairs.tolist()):
            dist[k] = mujoco.mj_geomDistance(model, data, g1, g2, h, fromto[k])
        near = dist < h
        pairs, dist, point = pairs[near], dist[near], fromto[near].reshape(-1, 2, 3)
        normal = np.empty((len(pairs), 3))
        normals_into(point, dist, normal)
        return Proximity(pairs, self.geom_arm[pairs], kind[near], dist, point, normal)

    def _reduce(self, found: Proximity) -> None:
        """Each pair's smallest distance and its geoms; the horizon and -1 where none."""
        if np.any(self._pair_index[found.arm[:, 0], found.arm[:, 1]][found.kind == ARM_ARM] < 0):
            raise AssertionError("two arms closer than ARM_REACH_M allows")
        _reduce_into(
            found.kind, found.arm, found.geom, found.dist_m, self._pair_index, self.horizon_m,
            self.arm_arm_m, self.arm_arm_geoms, self.arm_payload_m, self.arm_payload_geoms,
            self.arm_pedestal_m, self.arm_pedestal_geoms,
        )  # fmt: skip

    def measure_rows(
        self, qpos: np.ndarray, compiled: bool | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`measure` for each row of ``qpos`` (T, nq): the per-pair minima
        ``arm_arm_m`` (T, P), ``arm_payload_m`` (T, N) and ``arm_pedestal_m`` (T, N), NaN
        where a row is not finite. One compiled call, without Python's lock, through MuJoCo's
        C API (:mod:`iiwa_coop.world.capi`) where it answers and :func:`_takes_kernel` says
        so for ``compiled``; else row by row, the same to the bit."""
        rows, n = len(qpos), self.scene.n_arms
        out = (
            np.full((rows, len(self.arm_pairs)), np.nan),
            np.full((rows, n), np.nan),
            np.full((rows, n), np.nan),
        )
        finite = np.isfinite(qpos).all(axis=1)
        if c_api_problem_once() is None:
            calls = function_addresses()
            functions = calls["mj_kinematics"], calls["mj_collision"], calls["mj_geomDistance"]
            args = (
                np.ascontiguousarray(qpos, dtype=np.float64), finite, functions,
                self.model._address, self.broad._address, self.data._address, data_fields(),
                self.data.qpos, self.geom_arm, self._payload_geom, self._pair_index,
                self.horizon_m, *out,
            )  # fmt: skip
            if _takes_kernel(_measure_rows, args, compiled):
                if not _measure_rows(*args):
                    raise AssertionError("two arms closer than ARM_REACH_M allows")
                return out
        global _rows_measured_row_by_row
        _rows_measured_row_by_row += rows
        measured = (self.arm_arm_m, self.arm_payload_m, self.arm_pedestal_m)
        for k in np.flatnonzero(finite):
            self.measure(qpos[k])
            for dest, now in zip(out, measured, strict=True):
                dest[k] = now
        return out

    def minima(self, qpos: np.ndarray, compiled: bool | None = None) -> ClearanceMinima:
        """The :class:`ClearanceMinima` of :meth:`measure_rows`'s series of ``qpos`` (T,
        nq), to the bit, without measuring each pair at each row: only those that a bound
        leaves able to set a new minimum or to interpenetrate.

        An anchor row lists the counted pairs within :data:`ANCHOR_HORIZONS` horizons (the
        broad phase on a third copy of the probe, with that margin) and their distances d_a.
        Distance is 1-Lipschitz in a rigid motion of either geom, so at a later row a
        pair's distance is at least ``d_a`` less the most any point of either geom moved
        since (``|c - c_a| + rbound |R - R_a|_F`` each, world frame: 2 sin(theta/2) <= the
        Frobenius norm), and at least ``d_a - |r - r_a| - rbound_1 |R - R_a|_F``, with
        ``(R, r)`` the first geom's pose in the second's frame, which a team moving
        together hardly changes. A pair whose bound, less :data:`BOUND_SLACK_M`, is above
        its kind's minimum so far and above zero is skipped, and every other gets
        ``mj_geomDistance`` as the series do. An unlisted pair is at least the anchor
        horizon less twice the most any geom moved; when that falls to a kind's minimum,
        the row is a new anchor. Compiled as :func:`_takes_kernel` says for ``compiled``;
        else the minima of :meth:`measure_rows`."""
        if c_api_problem_once() is not None:
            return series_minima(self.measure_rows(qpos), self.horizon_m)
        anchor_m = ANCHOR_HORIZONS * self.horizon_m
        anchor = self._anchor_model()
        calls = function_addresses()
        functions = calls["mj_kinematics"], calls["mj_collision"], calls["mj_geomDistance"]
        model, data, n = self.model, self.data, self.scene.n_arms
        n_cols = np.array([len(self.arm_pairs), n, n])
        best, at = np.full(3, self.horizon_m), np.full((3, 2), -1)
        finite = np.isfinite(qpos).all(axis=1)
        args = (
            np.ascontiguousarray(qpos, dtype=np.float64), finite, functions, model._address,
            anchor._address, data._address, data_fields(), data.qpos, data.geom_xpos,
            data.geom_xmat, model.geom_rbound, np.flatnonzero(model.geom_contype != 0),
            self.geom_arm, self._payload_geom, self._pair_index, self.horizon_m,
            anchor_m, n_cols, best, at,
        )  # fmt: skip
        if not _takes_kernel(_minima_rows, args, compiled):
            return series_minima(self.measure_rows(qpos), self.horizon_m)
        penetrating = _minima_rows(*args)
        if penetrating < 0:
            raise AssertionError("two arms closer than ARM_REACH_M allows")
        measured = finite.any() & (n_cols > 0)
        mins = [float(best[k]) if measured[k] else None for k in range(3)]
        ats = [(int(at[k, 0]), int(at[k, 1])) if at[k, 0] >= 0 else None for k in range(3)]
        return ClearanceMinima((mins[0], mins[1], mins[2]), (ats[0], ats[1], ats[2]), penetrating)

    def _anchor_model(self) -> mujoco.MjModel:
        """The broad phase of the anchor states (:meth:`minima`, :func:`tracked_pairs`): the
        probe's, with a margin of :data:`ANCHOR_HORIZONS` horizons; made on first use."""
        if self._anchor is None:
            anchor_m = ANCHOR_HORIZONS * self.horizon_m
            self._anchor = _broad_model(_probe_model(self.scene.model, anchor_m))
        return self._anchor

    def tracker(self) -> PairTracker:
        """A :class:`PairTracker` of this probe, without an anchor yet, with room for every
        counted pair."""
        model, data = self.model, self.data
        return PairTracker(
            self._anchor_model()._address, ANCHOR_HORIZONS * self.horizon_m,
            np.flatnonzero(model.geom_contype != 0), model.geom_rbound, data.geom_xpos,
            data.geom_xmat, self._pair_index, data.geom_xpos.copy(), data.geom_xmat.copy(),
            np.zeros(model.ngeom), *_pair_room(self._count_pairs()), np.zeros(2, np.int64),
        )  # fmt: skip

    def _count_pairs(self) -> int:
        """How many counted pairs the scene has: of two recorded arms, an arm and the
        payload, an arm and a pedestal (a bound on :class:`PairTracker`'s pairs)."""
        model, arm = self.model, self.geom_arm
        colliding = model.geom_contype != 0
        g1, g2 = np.triu_indices(model.ngeom, 1)
        both = colliding[g1] & colliding[g2]
        g1, g2 = g1[both], g2[both]
        a1, a2 = np.minimum(arm[g1], arm[g2]), np.maximum(arm[g1], arm[g2])
        two_arms = (a1 >= 0) & (a1 != a2)
        recorded = self._pair_index[np.maximum(a1, 0), np.maximum(a2, 0)] >= 0
        return int(((two_arms & recorded) | ((a1 < 0) & (a2 >= 0))).sum())

    def link_name(self, geom: int) -> str:
        """The body that a geom belongs to, e.g. ``arm3/link5`` or ``payload``; a
        pedestal's own name."""
        body = self.model.geom_bodyid[geom]
        return self.model.body(body).name if body else self.model.geom(geom).name


def _takes_kernel(kernel: Any, args: tuple, compiled: bool | None) -> bool:
    """Whether the probe measures a series by ``kernel(*args)`` (``args[0]`` its qpos rows)
    rather than row by row: as ``compiled`` asks, or with None where ``kernel`` is compiled
    for ``args`` already (:func:`~iiwa_coop.jit.is_compiled`) or the process has measured
    :data:`ROWS_BEFORE_COMPILING` rows row by row with these."""
    if compiled is None:
        rows = _rows_measured_row_by_row + len(args[0])
        return rows >= ROWS_BEFORE_COMPILING or is_compiled(kernel, args)
    return compiled


PROBE_MULTIPLIER = 40503
"""Spreads the pair codes over :func:`counted_pairs`' table (an odd multiplier, the low
bits kept; codes up to 2e14, ngeom up to 1e7, stay within int64)."""


@borrowing(cache=True)
def counted_pairs(contact_geom, geom_arm, payload_geom):
    """The distinct counted geom pairs among the contacts' (ncon, 2) geoms, oriented (an
    arm's geom first; of two arms, the lower arm's), in the order they first come, and
    their kinds. The pairs seen are kept in an open-addressing table of codes
    ``g1 * ngeom + g2`` (linear probing, at most half full), not in a numba set, whose
    hashing takes about 1 s of a cold start to compile."""
    n_contacts = len(contact_geom)
    pairs = np.empty((n_contacts, 2), np.int64)
    kind = np.empty(n_contacts, np.int64)
    mask = 1
    while mask < 2 * n_contacts:
        mask *= 2
    mask -= 1
    seen = np.empty(mask + 1, np.int64)
    for slot in range(mask + 1):
        seen[slot] = -1
    count = 0
    for k in range(n_contacts):
        g1, g2 = contact_geom[k, 0], contact_geom[k, 1]
        a1, a2 = geom_arm[g1], geom_arm[g2]
        if a1 < 0 or (a2 >= 0 and a2 < a1):
            g1, g2, a1, a2 = g2, g1, a2, a1
        if a1 < 0 or a1 == a2:
            continue
        code = g1 * len(geom_arm) + g2
        slot = (code * PROBE_MULTIPLIER) & mask
        while seen[slot] >= 0 and seen[slot] != code:
            slot = (slot + 1) & mask
        if seen[slot] == code:
            continue
        seen[slot] = code
        pairs[count, 0], pairs[count, 1] = g1, g2
        kind[count] = ARM_ARM if a2 >= 0 else (ARM_PAYLOAD if payload_geom[g2] else ARM_PEDESTAL)
        count += 1
    return pairs[:count], kind[:count]


@njit(cache=True, nogil=True)
def normals_into(point, dist, normal):
    """:attr:`Proximity.normal` (k, 3) from the closest points ``point`` (k, 2, 3) and the
    signed distances ``dist`` (k,): ``sign(d) (p_2 - p_1) / |p_2 - p_1|``, zero where the
    points coincide."""
    for k in range(dist.size):
        gap = point[k, 1] - point[k, 0]
        length = math.sqrt(gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2])
        sign = 1.0 if dist[k] > 0.0 else (-1.0 if dist[k] < 0.0 else 0.0)
        scale = sign / length if length > 0.0 else sign
        for r in range(3):
            normal[k, r] = gap[r] * scale


def _pair_room(room: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:class:`PairTracker`'s pairs, kinds, distances and relative poses, for ``room``."""
    return (
        np.zeros((room, 2), np.int64), np.zeros(room, np.int64), np.zeros(room),
        np.zeros((room, 12)),
    )  # fmt: skip


@njit(cache=True, nogil=True)
def tracked_pairs(functions, model, data, fields, geom_arm, payload_geom, horizon_m, tracker):
    """:meth:`Clearance.measure`'s pairs through MuJoCo's C API, the same to the bit, at the
    probe ``model``'s data's qpos (the ``mjData`` at ``data``, read through ``fields``):
    the counted pairs within ``horizon_m``, in the order of their geom ids, each with its
    ``mj_geomDistance``, which only the pairs that :meth:`Clearance.minima`'s bounds leave
    able to come within ``horizon_m`` get. The bounds start from the anchor state that
    ``tracker`` (:class:`PairTracker`) keeps, set anew when a pair it did not list could
    come within the horizon. A pair left out is beyond the horizon (by more than
    :data:`BOUND_SLACK_M`), where the measure drops it. Returns :class:`Proximity`'s
    arrays: ``(geom, arm, kind, dist_m, point_m, normal)``."""
    kinematics, collision, geom_distance = functions
    t = tracker
    call_model_data(kinematics, model, data)
    if t.state[1]:
        for g in t.counted:
            t.motion[g] = _moved(t.geom_pos, t.geom_mat, t.pos_then, t.mat_then, g, t.geom_rbound)
        t.state[1] = t.anchor_m - 2.0 * t.motion.max() - BOUND_SLACK_M > horizon_m
    if not t.state[1]:
        call_model_data(collision, t.anchor, data)
        _anchor_into(t, contact_geoms(data, fields), geom_distance, model, data, geom_arm,
                     payload_geom, horizon_m)  # fmt: skip
    n, limit = t.state[0], horizon_m + BOUND_SLACK_M
    found, dist, fromto = np.empty(n, np.int64), np.empty(n), np.zeros((n, 6))
    rel = np.empty(12)
    m = 0
    for p in range(n):
        g1, g2 = t.pairs[p, 0], t.pairs[p, 1]
        if t.dist_then[p] - t.motion[g1] - t.motion[g2] > limit:  # the world frame's bound
            continue
        _relative_pose_into(t.geom_pos, t.geom_mat, g1, g2, rel)
        if t.dist_then[p] - _distance_moved(rel, t.rel_then[p], t.geom_rbound[g1]) > limit:
            continue
        d = call_geom_distance(geom_distance, model, data, (g1, g2), horizon_m,
                               fromto[m].ctypes.data)  # fmt: skip
        if d < horizon_m:
            found[m], dist[m] = p, d
            m += 1
    pairs, point = t.pairs[found[:m]], fromto[:m].copy().reshape((m, 2, 3))
    normal = np.empty((m, 3))
    normals_into(point, dist[:m], normal)
    arms = np.empty_like(pairs)
    for p in range(m):
        arms[p, 0], arms[p, 1] = geom_arm[pairs[p, 0]], geom_arm[pairs[p, 1]]
    return pairs, arms, t.kind[found[:m]], dist[:m].copy(), point, normal


@njit(cache=True, nogil=True)
def _anchor_into(t, contact_geom, geom_distance, model, data, geom_arm, payload_geom, horizon_m):
    """A new anchor for :func:`tracked_pairs`' tracker ``t`` at the posed state: the counted
    pairs among the anchor's contacts ``contact_geom`` within its distance, in the order of
    their geom ids (:func:`_anchor_pairs`)."""
    clear, pairs, kind, _, dist, rel = _anchor_pairs(
        contact_geom, geom_distance, model, data, t.geom_pos, t.geom_mat, geom_arm,
        payload_geom, t.pair_index, horizon_m, t.anchor_m,
    )  # fmt: skip
    if not clear:
        raise AssertionError("two arms closer than ARM_REACH_M allows")
    if len(pairs) > t.pairs.shape[0]:
        raise AssertionError("more counted pairs than Clearance._count_pairs counts")
    order = np.argsort(pairs[:, 0] * geom_arm.size + pairs[:, 1])
    for p in range(order.size):
        src = order[p]
        t.pairs[p, 0], t.pairs[p, 1], t.kind[p] = pairs[src, 0], pairs[src, 1], kind[src]
        t.dist_then[p] = dist[src]
        for r in range(rel.shape[1]):
            t.rel_then[p, r] = rel[src, r]
    t.state[0], t.state[1] = order.size, 1
    for g in range(t.geom_pos.shape[0]):
        row1(t.pos_then, g, t.geom_pos[g])
        row1(t.mat_then, g, t.geom_mat[g])
    t.motion[:] = 0.0


@njit(cache=True, inline="always")
def _reduce_into(
    kind, arm, geom, dist, pair_index, horizon_m,
    arm_arm_m, arm_arm_geoms, arm_payload_m, arm_payload_geoms, arm_pedestal_m,
    arm_pedestal_geoms,
):  # fmt: skip
    """The smallest distance per pair of arms (``pair_index`` its slot), per arm with the
    payload and with the pedestals, and its geom pair; the horizon and -1 where none."""
    arm_arm_m[:], arm_payload_m[:], arm_pedestal_m[:] = horizon_m, horizon_m, horizon_m
    arm_arm_geoms[:], arm_payload_geoms[:], arm_pedestal_geoms[:] = -1, -1, -1
    for k in range(len(kind)):
        if kind[k] == ARM_ARM:
            slot, best, geoms = pair_index[arm[k, 0], arm[k, 1]], arm_arm_m, arm_arm_geoms
        elif kind[k] == ARM_PAYLOAD:
            slot, best, geoms = arm[k, 0], arm_payload_m, arm_payload_geoms
        else:
            slot, best, geoms = arm[k, 0], arm_pedestal_m, arm_pedestal_geoms
        if dist[k] < best[slot]:
            best[slot] = dist[k]
            geoms[slot, 0], geoms[slot, 1] = geom[k, 0], geom[k, 1]


@njit(cache=True, nogil=True)
def _measure_rows(
    qpos_rows, finite, functions, model, broad, data, fields, qpos, geom_arm, payload_geom,
    pair_index, horizon_m, arm_arm_m, arm_payload_m, arm_pedestal_m,
):  # fmt: skip
    """:meth:`Clearance.measure`'s minima for each finite row of ``qpos_rows`` into row k of
    the three outputs: the probe ``model`` posed (``mj_kinematics``), the ``broad`` model's
    ``mj_collision`` contacts read from ``data`` (:class:`~iiwa_coop.world.capi.DataFields`),
    their counted pairs' ``mj_geomDistance`` within the horizon, reduced per pair. False if
    two arms that the scene does not record come within the horizon."""
    kinematics, collision, geom_distance = functions
    fromto = np.zeros(6)
    aa_geoms = np.empty((arm_arm_m.shape[1], 2), np.int64)
    ap_geoms = np.empty((arm_payload_m.shape[1], 2), np.int64)
    pd_geoms = np.empty((arm_pedestal_m.shape[1], 2), np.int64)
    for k in range(qpos_rows.shape[0]):
        if not finite[k]:
            continue
        for j in range(qpos.size):  # a loop: numba's array-to-slice copy compiles its
            qpos[j] = qpos_rows[k, j]  # shape error's message, 1.5 s of a cold start
        call_model_data(kinematics, model, data)
        call_model_data(collision, broad, data)
        pairs, kind = counted_pairs(contact_geoms(data, fields), geom_arm, payload_geom)
        near = np.empty(len(pairs), np.bool_)
        dist = np.empty(len(pairs))
        for p in range(len(pairs)):
            pair = (pairs[p, 0], pairs[p, 1])
            dist[p] = call_geom_distance(geom_distance, model, data, pair, horizon_m,
                                         fromto.ctypes.data)  # fmt: skip
            near[p] = dist[p] < horizon_m
        geoms, kinds = pairs[near], kind[near]
        arms = np.empty_like(geoms)
        for p in range(len(geoms)):
            arms[p, 0], arms[p, 1] = geom_arm[geoms[p, 0]], geom_arm[geoms[p, 1]]
            if kinds[p] == ARM_ARM and pair_index[arms[p, 0], arms[p, 1]] < 0:
                return False
        _reduce_into(
            kinds, arms, geoms, dist[near], pair_index, horizon_m, arm_arm_m[k], aa_geoms,
            arm_payload_m[k], ap_geoms, arm_pedestal_m[k], pd_geoms,
        )  # fmt: skip
    return True


@njit(cache=True, nogil=True)
def contact_geoms(data, fields):
    """The (ncon, 2) geom ids of the contacts in the ``mjData`` at address ``data``."""
    n_contacts, contacts = read_int(data + fields.ncon), read_address(data + fields.contact)
    contact_geom = np.empty((n_contacts, 2), np.int32)
    for c in range(n_contacts):
        where = contacts + c * fields.contact_bytes + fields.contact_geom
        contact_geom[c, 0], contact_geom[c, 1] = read_int(where), read_int(where + 4)
    return contact_geom


@borrowing(cache=True, nogil=True)
def _minima_rows(
    qpos_rows, finite, functions, model, anchor, data, fields, qpos, geom_pos, geom_mat,
    geom_rbound, counted, geom_arm, payload_geom, pair_index, horizon_m, anchor_m, n_cols,
    best, at,
):  # fmt: skip
    """:meth:`Clearance.minima`'s rows: ``best`` (3,) each kind's minimum (from the
    horizon) and ``at`` (3, 2) its row and column (-1 while none is below the horizon),
    updated in place; returns the rows with a negative distance, or -1 if two arms that
    the scene does not record come within the horizon. ``model`` and ``anchor``: the probe
    and the anchor's broad model, sharing the ``mjData`` at ``data`` (``qpos``,
    ``geom_pos``, ``geom_mat`` its views)."""
    kinematics, collision, geom_distance = functions
    fromto = np.zeros(6)
    pos_then, mat_then = geom_pos.copy(), geom_mat.copy()
    motion = np.zeros(geom_pos.shape[0])  # each geom's, since the anchor (_moved)
    row_min = np.empty((3, max(n_cols.max(), 1)))
    pairs, kinds, cols = np.empty((0, 2), np.int64), np.empty(0, np.int64), np.empty(0, np.int64)
    dist_then, rel_then = np.empty(0), np.empty((0, 12))
    rel = np.empty(12)
    anchored, penetrating = False, 0
    for k in range(qpos_rows.shape[0]):
        if not finite[k]:
            continue
        for j in range(qpos.size):
            qpos[j] = qpos_rows[k, j]
        call_model_data(kinematics, model, data)
        if anchored:
            for g in counted:
                motion[g] = _moved(geom_pos, geom_mat, pos_then, mat_then, g, geom_rbound)
            anchored = anchor_m - 2.0 * motion.max() - BOUND_SLACK_M > best.max()
        if not anchored:
            call_model_data(collision, anchor, data)
            found = _anchor_pairs(
                contact_geoms(data, fields), geom_distance, model, data, geom_pos, geom_mat,
                geom_arm, payload_geom, pair_index, horizon_m, anchor_m,
            )  # fmt: skip
            clear, pairs, kinds, cols, dist_then, rel_then = found
            if not clear:
                return -1
            for g in range(geom_pos.shape[0]):
                row1(pos_then, g, geom_pos[g])
                row1(mat_then, g, geom_mat[g])
            motion[:] = 0.0
            anchored = True
        row_min[:] = horizon_m
        for p in range(len(pairs)):
            g1, g2, kind = pairs[p, 0], pairs[p, 1], kinds[p] - 1
            floor = max(best[kind], 0.0) + BOUND_SLACK_M
            if dist_then[p] - motion[g1] - motion[g2] > floor:  # the world frame's bound
                continue
            _relative_pose_into(geom_pos, geom_mat, g1, g2, rel)
            if dist_then[p] - _distance_moved(rel, rel_then[p], geom_rbound[g1]) > floor:
                continue
            d = call_geom_distance(geom_distance, model, data, (g1, g2), horizon_m,
                                   fromto.ctypes.data)  # fmt: skip
            row_min[kind, cols[p]] = min(row_min[kind, cols[p]], d)
        inside = False
        for kind in range(3):
            for c in range(n_cols[kind]):
                inside |= row_min[kind, c] < 0.0
                if row_min[kind, c] < best[kind]:
                    best[kind], at[kind, 0], at[kind, 1] = row_min[kind, c], k, c
        penetrating += inside
    return penetrating


@njit(cache=True, nogil=True)
def _anchor_pairs(
    contact_geom, geom_distance, model, data, geom_pos, geom_mat, geom_arm, payload_geom,
    pair_index, horizon_m, anchor_m,
):  # fmt: skip
    """The counted pairs among the anchor's contacts within ``anchor_m``: their geoms (k,
    2), kinds, columns, distances and relative poses (:func:`_relative_pose_into`), after
    a flag: False if two arms that the scene does not record are within ``horizon_m``."""
    fromto, clear = np.zeros(6), True
    pairs, kind = counted_pairs(contact_geom, geom_arm, payload_geom)
    keep, cols = np.zeros(len(pairs), np.bool_), np.empty(len(pairs), np.int64)
    dist = np.empty(len(pairs))
    for p in range(len(pairs)):
        pair = (pairs[p, 0], pairs[p, 1])
        arm1, arm2 = geom_arm[pair[0]], geom_arm[pair[1]]
        cols[p] = pair_index[arm1, arm2] if kind[p] == ARM_ARM else arm1
        limit = horizon_m if cols[p] < 0 else anchor_m
        dist[p] = call_geom_distance(geom_distance, model, data, pair, limit, fromto.ctypes.data)
        clear = clear and not (cols[p] < 0 and dist[p] < horizon_m)
        keep[p] = cols[p] >= 0 and dist[p] < anchor_m
    pairs, kind, cols, dist = pairs[keep], kind[keep], cols[keep], dist[keep]
    rel = np.empty((len(pairs), 12))
    for p in range(len(pairs)):
        _relative_pose_into(geom_pos, geom_mat, pairs[p, 0], pairs[p, 1], rel[p])
    return clear, pairs, kind, cols, dist, rel


@njit(cache=True, nogil=True)
def _relative_pose_into(geom_pos, geom_mat, g1, g2, out):
    """Geom ``g1``'s centre and axes in geom ``g2``'s frame, ``R2^T (c1 - c2)`` and ``R2^T
    R1`` (row-major), into ``out`` (12,)."""
    for i in range(3):
        acc = 0.0
        for j in range(3):
            acc += geom_mat[g2, 3 * j + i] * (geom_pos[g1, j] - geom_pos[g2, j])
        out[i] = acc
        for c in range(3):
            acc = 0.0
            for j in range(3):
                acc += geom_mat[g2, 3 * j + i] * geom_mat[g1, 3 * j + c]
            out[3 + 3 * i + c] = acc


@njit(cache=True, nogil=True)
def _distance_moved(pose, pose_then, rbound):
    """Bound on how far any point of a geom of bounding radius ``rbound`` moved between two
    of its poses (12,) in one frame: ``|r - r_then| + rbound |R - R_then|_F``."""
    shift = turn = 0.0
    for i in range(3):
        shift += (pose[i] - pose_then[i]) ** 2
    for i in range(3, 12):
        turn += (pose[i] - pose_then[i]) ** 2
    return math.sqrt(shift) + rbound * math.sqrt(turn)


@njit(cache=True, nogil=True)
def _moved(geom_pos, geom_mat, pos_then, mat_then, g, geom_rbound):
    """:func:`_distance_moved` of geom ``g`` in the world frame."""
    shift = turn = 0.0
    for i in range(3):
        shift += (geom_pos[g, i] - pos_then[g, i]) ** 2
    for i in range(9):
        turn += (geom_mat[g, i] - mat_then[g, i]) ** 2
    return math.sqrt(shift) + geom_rbound[g] * math.sqrt(turn)


def _arm_of(geom_name: str) -> int:
    """The 0-based arm of a geom named ``arm{i}/...``, else -1."""
    head, _, _ = geom_name.partition("/")
    return int(head[3:]) - 1 if head.startswith("arm") and head[3:].isdigit() else -1


def _probe_model(model: mujoco.MjModel, horizon_m: float) -> mujoco.MjModel:
    """A copy of ``model`` in which the counted pairs collide within the margin
    ``horizon_m``, one contact each, and nothing touches the floor. The bodies' contact
    bits and margins, which MuJoCo's broad phase reads, are the union and the largest of
    their geoms' ones, as the compiler makes them."""
    probe = copy.deepcopy(model)
    for g in range(probe.ngeom):
        bits = contact_bits(probe.geom(g).name, True)
        if bits is None:
            probe.geom_contype[g] = probe.geom_conaffinity[g] = 0
        else:
            probe.geom_contype[g], probe.geom_conaffinity[g] = bits
            probe.geom_margin[g] = PROBE_MARGIN_SHARE * horizon_m
            probe.geom_gap[g] = 0.0
    # One contact a pair is enough to name it a candidate: MuJoCo's extra contacts on flat
    # faces (multi-CCD) only cost time (38 against 47 us a circle10 state).
    probe.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MULTICCD
    probe.body_contype[:] = probe.body_conaffinity[:] = probe.body_margin[:] = 0
    for g, body in enumerate(probe.geom_bodyid):
        probe.body_contype[body] |= probe.geom_contype[g]
        probe.body_conaffinity[body] |= probe.geom_conaffinity[g]
        probe.body_margin[body] = max(probe.body_margin[body], probe.geom_margin[g])
    return probe


def _broad_model(probe: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of the ``probe`` in which each cylinder is the capsule of its radius and
    half-length, for the broad phase only: it holds the cylinder, so it is never farther
    from another geom, and MuJoCo collides capsules in closed form (16 against 34 us a
    circle10 state). The bounding spheres and boxes stay the cylinders': a pair that they
    drop has its cylinders beyond the margin, and the cylinders are what counts."""
    broad = copy.deepcopy(probe)
    broad.geom_type[broad.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER] = (
        mujoco.mjtGeom.mjGEOM_CAPSULE
    )
    return broad
