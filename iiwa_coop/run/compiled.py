"""The compiled run loop: many control periods in one compiled call, MuJoCo's C API
called from inside (:mod:`iiwa_coop.world.capi`), no Python between two periods.

It runs what :class:`~iiwa_coop.run.sim.Simulation` runs, period by period and to the bit
(tests/test_compiled_loop.py, tests/test_compiled_network.py): sensing, the paper's
controller (the network's messages, the observer (7), the formation feedback (9)-(10), the
QP (12) and the RNN (16), one :func:`~iiwa_coop.control.controller.rnn_period` call), the
row of the recorded periods, and the actuation: ``mj_step2`` and ``mj_step`` (physics) or
the kinematic step ``q <- q + x dt`` with MuJoCo's forward kinematics. It covers ``method:
rnn``, ``no_feedback``, ``centralized`` and the ``pinv`` foil on the position and pose
tasks, and ``hold`` (no controller: the loop's floor) on either, in both modes, with every
fault type and a switching topology (the random faults' draws taken ahead for each chunk
from the run's own generators, :meth:`~iiwa_coop.comms.faults.FaultPlan.draw_ahead`), and
with ``controller.avoidance`` on the RNN (its damper rows sensed through MuJoCo's C API,
:func:`~iiwa_coop.control.avoidance.damper_rows_at`, as the reference loop senses them);
every other run takes the reference loop.

A period that needs Python (a QP whose certificate is unsure, decided exactly by daqp; a
command that is not finite or too fast; a solver's failure; a physics row whose welds need
the general path) is handed back after its controller ran, and the Python loop ends it as
it ends its own (:meth:`~iiwa_coop.control.controller.CooperativeController.resume`, then
:meth:`~iiwa_coop.run.sim.Simulation.finish_period`). A state whose sensing fails is
handed back before anything of its period ran. The Python loop calls the compiled one a
chunk of periods at a time (:data:`CHUNK_PERIODS`), and acts on signals and progress
between chunks.
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import NamedTuple

import mujoco
import numpy as np
from numba import carray, types
from numba.extending import overload

from iiwa_coop.comms.faults import FaultPlan, FaultTable, actuated_into, faults_at, measured_into
from iiwa_coop.comms.network import mailed_delivery, plain_delivery
from iiwa_coop.control.avoidance import DamperRows, carry_into, damper_rows_at
from iiwa_coop.control.controller import Sensing, rnn_period
from iiwa_coop.control.pose import pose_displacement_into
from iiwa_coop.control.qp import solve_exact, solve_exact_rows
from iiwa_coop.control.rnn import row_fault
from iiwa_coop.jit import borrowing, is_compiled, njit, row1, row2
from iiwa_coop.world.capi import (
    DataFields,
    c_api_problem_once,
    call_contact_force,
    call_model_data,
    data_fields,
    doubles_at,
    function_addresses,
    ints_at,
    read_address,
    read_int,
)
from iiwa_coop.world.scene import Scene
from iiwa_coop.world.sensor import (
    flange_fit_into,
    physics_signals_into,
    rotation_rows_into,
    rotations_to_quats_into,
    sense_into,
)
from iiwa_coop.world.wrench import weld_signals_into

CHUNK_PERIODS = 200
"""The loop's progress interval: a compiled call runs up to the next multiple of it (so
``CHUNK_PERIODS + 1`` periods at most, :data:`CHUNK_ROOM`); in a chunk of circle10's
(about 10 ms) a signal waits far less than the 0.5 s a stop may take."""
CHUNK_ROOM = CHUNK_PERIODS + 1
"""The periods of one compiled call at most: the room of its per-period arrays."""

ROW_HEAD = ("t", "q", "joint_vel_cmd", "ee_pos", "r_d", "v_d")
"""The recorded series every run writes first, in the recorder's order."""
SERIES = (
    *ROW_HEAD, "vhat", "lam", "formation_error", "equality_residual", "kkt_primal",
    "kkt_dual", "kkt_complementarity", "infeasible", "leaders", "topology_index",
)  # fmt: skip
"""The recorded series the compiled loop writes first, the paper's controller's after
:data:`ROW_HEAD`, in the recorder's order; then :data:`POSE_SERIES` (the pose task),
``ee_quat``, and :data:`PHYSICS_SERIES` (physics)."""
POSE_SERIES = ("omega_hat", "formation_error_rot")
"""The pose task's recorded series, after :data:`SERIES`."""
PHYSICS_SERIES = (
    "qvel", "payload_pos", "payload_quat", "weld_violation", "weld_force", "weld_wrench",
    "internal_wrench", "contact_force_n",
)  # fmt: skip
"""The physics mode's recorded series, after :data:`SERIES`, in the recorder's order."""
FAULT_SERIES = (
    "fault_active", "links_up", "messages_lost", "ee_pos_measured", "joint_vel_target"
)  # fmt: skip
"""The faults' recorded series, last, those of the run's faults (:func:`fault_series`)."""
AVOIDANCE_SERIES = ("avoidance_rows", "avoidance_dist")
"""``controller.avoidance``'s recorded series, after :data:`POSE_SERIES`: each arm's damper
rows in use and the smallest distance it senses (m)."""
MAX_JOINT_SPEED_RAD_S = 50.0
"""Beyond this joint speed (rad/s; m/s or rad/s for the payload) the state has exploded."""

UNSURE_ROOM = 1024
"""The unsure arms a chunk may leave for daqp after it (:class:`UnsureArms`); past them a
period with unsure arms is handed back."""

RAN, HANDED_OVER, SENSING_FAILED = 0, 1, 2
"""How a chunk ended: every period ran; period k's controller ran and Python ends the
period; period k's sensing (of its state, or of its damper rows) failed, before anything of
its controller ran."""


@njit(cache=True)
def all_finite(a: np.ndarray) -> bool:
    """Every entry of ``a`` finite (compiled: the per-period check of the command)."""
    for v in a.flat:  # noqa: SIM110 (numba: a plain loop, no generator)
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def all_within(a: np.ndarray, bound: float) -> bool:
    """Every entry of ``a`` within ``[-bound, bound]`` (compiled, as :func:`all_finite`)."""
    for v in a.flat:  # noqa: SIM110 (numba: a plain loop, no generator)
        if not abs(v) <= bound:
            return False
    return True


class UnsureArms(NamedTuple):
    """The arms whose QP (12) the certificate left unsure in the periods of a chunk, for
    daqp to decide after it (:func:`decide_unsure`), where the verdict steers nothing
    (``controller.infeasible: paper``): their number ``kept`` (1,), and per arm its
    ``period``, ``arm``, recorded ``row`` (-1: none) and QP: ``jac`` (., m, 7), ``u`` (.,
    m), ``lo`` and ``hi`` (., 7), and its damper rows (``controller.avoidance``; P = 0
    without): ``row_a`` (., P, 7), ``row_b`` (., P), ``row_n`` (.,) those in use, or all
    three None for no rows at all."""

    kept: np.ndarray
    period: np.ndarray
    arm: np.ndarray
    row: np.ndarray
    jac: np.ndarray
    u: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    row_a: np.ndarray | None
    row_b: np.ndarray | None
    row_n: np.ndarray | None


def unsure_arms(n_task: int, room: int = UNSURE_ROOM, n_slots: int | None = None) -> UnsureArms:
    """An empty :class:`UnsureArms` with room for ``room`` arms of ``n_task`` task rows and
    ``n_slots`` damper rows (None: no rows)."""
    period, arm, row = (np.zeros(room, np.int64) for _ in range(3))
    rows: tuple[np.ndarray | None, ...] = (None, None, None)
    if n_slots is not None:
        rows = (np.zeros((room, n_slots, 7)), np.zeros((room, n_slots)), np.zeros(room, np.int64))
    return UnsureArms(
        np.zeros(1, np.int64), period, arm, row, np.zeros((room, n_task, 7)),
        np.zeros((room, n_task)), np.zeros((room, 7)), np.zeros((room, 7)), *rows,
    )  # fmt: skip


def decide_unsure(unsure: UnsureArms, infeasible: np.ndarray) -> int:
    """Decide the arms of ``unsure`` exactly (daqp, with their rows if any, as the loop's
    certificate check does), each verdict into its recorded row of ``infeasible`` (T, N);
    empties ``unsure``. Returns the number of unrecorded periods with an infeasible arm."""
    n = int(unsure.kept[0])
    verdict = np.zeros(n, dtype=bool)
    for e in range(n):
        qp = (unsure.jac[e], unsure.u[e], unsure.lo[e], unsure.hi[e])
        if unsure.row_n is None or unsure.row_a is None or unsure.row_b is None:
            verdict[e] = solve_exact(*qp)[0] is None
        else:
            used = int(unsure.row_n[e])
            a, b = unsure.row_a[e, :used], unsure.row_b[e, :used]
            verdict[e] = solve_exact_rows(*qp, a, b)[0] is None
    row, arm, period = unsure.row[:n], unsure.arm[:n], unsure.period[:n]
    recorded = row >= 0
    infeasible[row[recorded], arm[recorded]] = verdict[recorded]
    unsure.kept[0] = 0
    return len(np.unique(period[~recorded & verdict]))


@njit(inline="always")
def _defer_unsure(unsure, period, row, jac, work, avoid):
    """Keep the unsure arms of ``period`` (its ``work`` set's flags; recorded ``row``, -1
    for none) in ``unsure``, with their QPs and damper rows (``avoid``,
    :class:`AvoidancePeriods`, or None)."""
    for i in range(work.infeasible.size):
        if work.infeasible[i]:
            e = unsure.kept[0]
            unsure.period[e], unsure.arm[e], unsure.row[e] = period, i, row
            # loops, not row copies: those compile their shape error's message
            for r in range(jac.shape[1]):
                unsure.u[e, r] = work.u[i, r]
                for j in range(jac.shape[2]):
                    unsure.jac[e, r, j] = jac[i, r, j]
            for j in range(jac.shape[2]):
                unsure.lo[e, j], unsure.hi[e, j] = work.lo[i, j], work.hi[i, j]
            if avoid is not None:  # (None: pruned; then unsure has no rows)
                a = avoid.rows.a
                for r in range(a.shape[1]):
                    unsure.row_b[e, r] = avoid.rows.b[i, r]
                    for j in range(a.shape[2]):
                        unsure.row_a[e, r, j] = a[i, r, j]
                unsure.row_n[e] = avoid.rows.n_rows[i]
            unsure.kept[0] = e + 1


class LoopState(NamedTuple):
    """The MuJoCo state the compiled periods read and write: the mode, the C calls
    (function, model and data addresses, ``mjData``'s field offsets), the data's views, the
    scene's indices, the run's sensing and joints, the actuators, and the period's scratch
    arrays."""

    physics: bool
    steps_per_period: int  # physics steps per control period
    kinematics: int  # the C functions: mj_kinematics
    com_pos: int  # mj_comPos
    step: int  # mj_step
    step1: int  # mj_step1
    step2: int  # mj_step2
    contact_force: int  # mj_contactForce
    model: int
    data: int
    fields: DataFields
    xaxis: np.ndarray
    xanchor: np.ndarray
    site_xpos: np.ndarray
    site_xmat: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    warnings: np.ndarray
    joint_ids: np.ndarray
    site_ids: np.ndarray
    qpos_adr: np.ndarray
    max_speed: float  # rad/s: beyond it a state or a kinematic command has exploded
    q: np.ndarray  # (N, 7) the sensed joints
    ee_pos: np.ndarray  # (N, 3) the sensed flanges
    jac: np.ndarray  # (N, 3, 7) their Jacobians ((N, 6, 7) with the pose task)
    ee_rot: np.ndarray  # (N, 3, 3) the flanges' rotations (the pose task; else unused)
    ctrl: np.ndarray  # (N, 7) the velocity servos' targets (a view of data.ctrl)
    load_ctrl: np.ndarray  # (N, 7) the load motors' torques (a view of data.ctrl)
    load_share_n: float
    load_limit_nm: np.ndarray  # (N, 7)
    dof_adr: np.ndarray
    grasp_ids: np.ndarray
    welds_in_order: bool
    first_rows: np.ndarray  # (N,) each weld's first efc row when all are active in order
    payload_dof: int
    payload_rot: np.ndarray  # (3, 3) a view of the payload's xmat
    payload_pos: np.ndarray  # (3,) a view of its xpos
    payload_quat: np.ndarray  # (4,) a view of its xquat
    rigid: bool
    sparse: bool
    nv: int
    disp: np.ndarray  # (N, 3) scratch: the flanges' displacements ((N, 6): the pose's)
    command_rate: np.ndarray  # (3,) scratch: a_d ((6,) with the pose task)
    ee_quat: np.ndarray  # (N, 4) scratch: the flanges' orientations
    qvel_arms: np.ndarray  # (N, 7) scratch: the recorded physics signals
    weld_gap: np.ndarray  # (N,)
    weld_force: np.ndarray  # (N,)
    weld_wrench: np.ndarray  # (N, 6)
    internal: np.ndarray  # (N, 6)
    grasp_offset: np.ndarray  # (N, 3)
    contact: np.ndarray  # (6,) one contact's force


class AvoidancePeriods(NamedTuple):
    """``controller.avoidance`` as the compiled periods sense it: the damper rows' call
    (:class:`~iiwa_coop.control.avoidance.DamperRows`), the RNN's row multipliers ``mu``
    (N, P), which follow their pairs (:func:`~iiwa_coop.control.avoidance.carry_into`); the
    payload's pose (7,) as sensed, scratch: in physics mode the simulated one at its
    ``payload_adr`` in qpos, in kinematic mode the rigid fit of the grasp points to the
    flanges (:class:`~iiwa_coop.world.sensor.FlangeFit`'s ``fit``: start, offset, home
    rotation)."""

    rows: DamperRows
    mu: np.ndarray
    pose: np.ndarray
    payload_adr: int
    fit: tuple[np.ndarray, np.ndarray, np.ndarray]


class FaultPeriods(NamedTuple):
    """The faults as the compiled periods apply them: the run's
    :class:`~iiwa_coop.comms.faults.FaultTable` (none: an empty one) and the period's
    flanges as measured (N, 3) (sensor noise added), the noise's scratch, and the
    joint-velocity targets as actuated (N, 7) (stuck joints at zero)."""

    table: FaultTable
    seen: np.ndarray
    noise: np.ndarray
    target: np.ndarray


def fault_periods(faults: FaultPlan | None, n_arms: int) -> FaultPeriods:
    """The :class:`FaultPeriods` of a run with ``faults`` (None: none), chunks of up to
    :data:`CHUNK_ROOM` periods."""
    table = FaultPlan.none(n_arms) if faults is None else faults.table(CHUNK_ROOM)
    return FaultPeriods(table, np.zeros((n_arms, 3)), np.zeros((n_arms, 3)), np.zeros((n_arms, 7)))


def fault_series(faults: FaultPlan | None, mailed: bool) -> tuple[str, ...]:
    """The series of :data:`FAULT_SERIES` a run with ``faults`` records (``mailed``: its
    network routes messages through mailboxes, communication faults)."""
    if faults is None:
        return ()
    kept = (True, mailed, mailed, faults.has_sensor, faults.has_actuator)
    return tuple(name for name, kept in zip(FAULT_SERIES, kept, strict=True) if kept)


@njit(inline="always")
def period_args(s, c, old, new, heard, ramp_on, d_0, v_d, lever, k_r, rows):
    """The arguments of :func:`~iiwa_coop.control.controller.rnn_period` for a period that
    reads the work set ``old`` and writes ``new``, as the controller's command passes them
    (:class:`LoopState` ``s``, :class:`~iiwa_coop.control.controller.CompiledPeriods` ``c``;
    what the network delivered, ``heard`` (:func:`~iiwa_coop.comms.network.plain_delivery`),
    whether the hold extrapolates; the reference ``d_0`` and ``v_d``, or the pose task's
    ``s_d`` and ``xi_d`` with its ``lever`` and ``k_r``: None and 0 for the position
    task; the damper rows ``rows``, :class:`~iiwa_coop.control.rnn.Rows`' four arrays, or
    four None)."""
    src, dst, sent_vhat, sent_disp, sent_rate, leaders, restart = heard
    return (
        src, dst, sent_vhat, sent_disp, sent_rate, leaders,
        old.vhat, old.z, old.heard, old.weight, restart, ramp_on, c.shared,
        s.command_rate, c.coeffs, v_d, d_0, s.disp, s.q, s.jac, c.qp_params, lever, k_r,
        c.x, c.lam, c.steps, c.basis, c.linear, c.slack, c.least_squares, c.rnn_params,
        c.status, rows[0], rows[1], rows[2], rows[3],
        new.c, new.e, new.u, new.lo, new.hi, new.heard_rate, new.heard, new.weight,
        new.vhat, new.z, new.rate, new.residual, new.infeasible, new.kkt_primal,
        new.kkt_dual, new.kkt_complementarity, new.heard_vhat, new.heard_disp,
    )  # fmt: skip


@borrowing(cache=True, nogil=True)
def run_periods(
    first, last, dt_s, every, row, flip, q_kin, path, reference, s, c, pose, rec, f, unsure,
    avoid,
):  # fmt: skip
    """Periods ``first`` to ``last`` of a run (:class:`LoopState` ``s``,
    :class:`~iiwa_coop.control.controller.CompiledPeriods` ``c``, the kinematic joints
    ``q_kin``, the sampled path ``(first period, d_0, v_d)`` that the rows record, the
    controller's sampled reference: the same, or with the pose task (``pose``, its
    :class:`~iiwa_coop.control.controller.PosePeriods`; None for the position task)
    ``(first period, s_d, xi_d)``; the recorder's arrays ``rec`` as
    :func:`recorded_arrays` orders them, its next ``row``, the work set ``flip`` the next
    period writes; the faults ``f``,
    :class:`FaultPeriods`, their draws taken ahead from ``first``; ``unsure`` the arms that
    the certificate leaves unsure, :class:`UnsureArms`, their rows flagged infeasible until
    :func:`decide_unsure`); ``avoid`` the damper rows, :class:`AvoidancePeriods`, or None).
    The arrays arrive borrowed (:func:`iiwa_coop.jit.borrowing`).
    Returns ``(how, k, flip, row)``: how the chunk ended (:data:`RAN`, k =
    last + 1, or the period k handed over), the next work set and row."""
    path_first, path_d, path_v = path
    ref_first, ref_d, ref_v = reference
    held = np.zeros(q_kin.shape)  # hold's command
    for k in range(first, last + 1):
        if s.physics:
            call_model_data(s.step1, s.model, s.data)
        if pose is not None:
            rotation_rows_into(s.xaxis, s.site_xmat, s.joint_ids, s.site_ids, s.jac, s.ee_rot)
        if sense_into(
            s.xaxis, s.xanchor, s.site_xpos, s.qpos, s.qvel, s.warnings, s.joint_ids,
            s.site_ids, s.qpos_adr, s.physics, s.max_speed, s.q, s.ee_pos, s.jac,
        ):  # fmt: skip
            return _ended(s, SENSING_FAILED, k, flip, row)
        seen = s.ee_pos  # without sensor noise: as sensed
        faulty = f.table.start.size > 0
        if faulty:
            faults_at(f.table, k)
            measured_into(f.table, k, s.ee_pos, f.noise, f.seen)
            seen = f.seen
        if avoid is not None and not sense_rows(s, avoid):  # (None: numba prunes it)
            return _ended(s, SENSING_FAILED, k, flip, row)
        rows = row_arrays(avoid)
        d_0, v_d = path_d[k - path_first], path_v[k - path_first]
        if c is None:  # hold: zero joint velocity (numba prunes the branches on c)
            cmd = held
        else:
            old, new = c.works[1 - flip], c.works[flip]
            target_d, target_v = ref_d[k - ref_first], ref_v[k - ref_first]
            leaders = _control(s, c, pose, f.table, k, k - first, old, new, seen, target_d,
                               target_v, dt_s, rows)  # fmt: skip
            flip = 1 - flip
            cmd = c.x
        target = cmd  # without a stuck joint: as commanded
        if faulty:
            actuated_into(f.table, cmd, f.target)
            target = f.target
        record = k % every == 0
        if _needs_python(s, c, cmd, target, record, unsure):
            return _ended(s, HANDED_OVER, k, flip, row)
        if c is not None and c.status[0].n_unsure > 0:
            _defer_unsure(unsure, k, row if record else -1, s.jac, new, avoid)
        if record:
            rotations_to_quats_into(s.site_xmat, s.site_ids, s.ee_quat)
            _record(rec, row, k * dt_s, s, cmd, d_0, v_d)
            if c is not None:
                _record_controller(rec, row, c, old.vhat, new, leaders)
                if pose is not None:
                    row2(rec[16], row, old.vhat[:, 3:])
                    row2(rec[17], row, new.e[:, 3:])
            if avoid is not None:
                row1(rec[32], row, avoid.rows.n_rows)
                row1(rec[33], row, avoid.rows.min_dist)
            if s.physics:
                record_physics(rec, row, s)
            _record_faults(rec, row, f.table.active, seen, target)
            row += 1
        if s.physics:
            actuate(s, target)
        else:
            for i in range(q_kin.shape[0]):
                for j in range(q_kin.shape[1]):
                    q_kin[i, j] = q_kin[i, j] + target[i, j] * dt_s
                    s.qpos[s.qpos_adr[i, j]] = q_kin[i, j]
            call_model_data(s.kinematics, s.model, s.data)
    return _ended(s, RAN, last + 1, flip, row)


@njit(inline="always")
def _ended(s, how, k, flip, row):
    """The end of a chunk, :func:`run_periods`'s return: in kinematic mode ``mj_comPos``
    first, which the periods leave out (nothing they measure reads the bodies' inertias
    and motion axes about the centre of mass), so that ``mjData`` is the reference loop's
    (:meth:`~iiwa_coop.world.scene.Scene.set_arm_joints`) wherever Python takes over."""
    if not s.physics:
        call_model_data(s.com_pos, s.model, s.data)
    return how, k, flip, row


def pose_terms(pose):
    """The pose stage's ``lever`` rows and rotation gain ``k_r`` that
    :func:`~iiwa_coop.control.controller.rnn_period` takes: ``(None, 0.0)`` without
    ``pose`` (in a kernel chosen by its type, as :func:`row_arrays`)."""
    return (None, 0.0) if pose is None else (pose.lever, pose.k_r)


@overload(pose_terms)
def _pose_terms(pose):
    if isinstance(pose, types.NoneType):
        return lambda pose: (None, 0.0)
    return lambda pose: (pose.lever, pose.k_r)


def row_arrays(avoid):
    """The damper rows' arrays that :func:`~iiwa_coop.control.controller.rnn_period` takes
    (:class:`~iiwa_coop.control.rnn.Rows`' four), four None without ``avoid`` (in a kernel
    chosen by its type: a test ``avoid is None`` would make them optional arrays, and
    ``rnn_period`` a second specialization; :func:`iiwa_coop.jit.row_or_none`)."""
    if avoid is None:
        return (None, None, None, None)
    return (avoid.rows.a, avoid.rows.b, avoid.mu, avoid.rows.n_rows)


@overload(row_arrays)
def _row_arrays(avoid):
    if isinstance(avoid, types.NoneType):
        return lambda avoid: (None, None, None, None)
    return lambda avoid: (avoid.rows.a, avoid.rows.b, avoid.mu, avoid.rows.n_rows)


@njit(inline="always")
def sense_rows(s, avoid):
    """The period's damper rows (:class:`AvoidancePeriods` ``avoid``), as the reference
    loop senses them: the payload's pose, the rows at the sensed joints
    (:func:`~iiwa_coop.control.avoidance.damper_rows_at`), the multipliers moved with their
    pairs. False if the rows are not finite (the reference loop's error then)."""
    if s.physics:
        for r in range(7):
            avoid.pose[r] = s.qpos[avoid.payload_adr + r]
    else:
        flange_fit_into(avoid.fit[0], avoid.fit[1], avoid.fit[2], s.ee_pos, avoid.pose)
    damper_rows_at(avoid.rows, s.q, avoid.pose)
    carry_into(avoid.mu, avoid.rows.source)
    return row_fault(avoid.rows.a, avoid.rows.b, avoid.rows.n_rows) == 0


@njit(inline="always")
def _control(s, c, pose, faults, step, period, old, new, seen, target_d, target_v, dt_s, rows):
    """The controller's period ``step`` (``period`` of the chunk) from the work set ``old``
    into ``new``, the flanges as ``seen``, as
    :meth:`~iiwa_coop.control.controller.CooperativeController.command` runs it:
    the displacements, the network's delivery, a switch restarting the hold, the command
    node's rate, then :func:`~iiwa_coop.control.controller.rnn_period` with the damper
    ``rows`` (four None for none). Returns the leaders of the period."""
    if pose is None:  # loops, not slice copies: those compile their shape error's message
        for i in range(seen.shape[0]):
            for r in range(seen.shape[1]):
                s.disp[i, r] = seen[i, r] - c.ee_pos0[i, r]
    else:
        pose_displacement_into(seen, pose.ee_pos0, s.ee_rot, pose.ee_rot0, pose.lever, s.disp)
    topology = c.network.topology[period]
    if c.network.mailed:
        heard = mailed_delivery(c.network, faults, step, topology, old.vhat, s.disp, old.rate)
    else:
        heard = plain_delivery(c.network, topology, old.vhat, s.disp, old.rate)
    ramp_on = c.ramp_on
    if topology != c.topology_index[0]:  # a switch: the hold restarts
        c.topology_index[0] = topology
        ramp_on = False
    for r in range(target_v.shape[0]):
        s.command_rate[r] = (target_v[r] - c.v_d_prev[r]) / dt_s
    if c.rnn_params[0].least_squares:
        for i in range(old.infeasible.size):
            c.least_squares[i] = old.infeasible[i]
    lever, k_r = pose_terms(pose)
    args = period_args(s, c, old, new, heard, ramp_on, target_d, target_v, lever, k_r, rows)
    rnn_period(*args, c.pinv)
    for r in range(target_v.shape[0]):
        c.v_d_prev[r] = target_v[r]
    return heard[5]


@njit(inline="always")
def _needs_python(s, c, cmd, target, record, unsure):
    """Whether the Python loop ends this period: its solver failed, its certificate left
    arms unsure that ``unsure`` cannot keep (no room, or ``controller.infeasible:
    least_squares``, whose next period reads the verdict), its command ``cmd`` is not
    finite (or, kinematic, its ``target`` too fast), or a physics row needs the welds'
    general path (not all active in arm order)."""
    if c is not None:
        status = c.status[0]
        if not status.delivered or status.status != 0:
            return True
        no_room = unsure.kept[0] + status.n_unsure > unsure.period.size
        if status.n_unsure > 0 and (no_room or c.rnn_params[0].least_squares):
            return True
    if command_needs_python(cmd, target, s.physics, s.max_speed):
        return True
    return (
        record and s.physics and welds_need_python(s.data, s.fields, s.first_rows, s.welds_in_order)
    )


@njit(inline="always")
def command_needs_python(cmd, target, physics, max_speed):
    """Whether the Python loop's checks end a period or step: its command ``cmd`` is not
    finite, or (kinematic) its ``target`` is beyond ``max_speed`` (rad/s)."""
    return not all_finite(cmd) or not (physics or all_within(target, max_speed))


@njit(inline="always")
def welds_need_python(data, fields, first_rows, welds_in_order):
    """Whether a physics row's weld signals need the Python loop's general path: the welds
    are not all active (``ne`` rows, :class:`~iiwa_coop.world.capi.DataFields`) in arm
    order."""
    all_active = read_int(data + fields.ne) == 6 * first_rows.shape[0]
    return not (welds_in_order and all_active)


@njit(inline="always")
def _record(rec, row, t_s, s, cmd, d_0, v_d):
    """Row ``row`` of the recorder's arrays ``rec``, as the Python loop writes it: the
    time, the arms, the command ``cmd`` and the path (:data:`ROW_HEAD`), ``ee_quat``."""
    record_head(rec, row, t_s, s.q, cmd, s.ee_pos, d_0, v_d)
    row2(rec[18], row, s.ee_quat)


@njit(inline="always")
def record_head(rec, row, t_s, q, cmd, ee_pos, d_0, v_d):
    """The head of row ``row`` (:data:`ROW_HEAD`), as
    :meth:`~iiwa_coop.run.sim.Simulation.finish_period` writes it: the state the period
    started from, its command and the path."""
    rec[0][row] = t_s
    row2(rec[1], row, q)
    row2(rec[2], row, cmd)
    row2(rec[3], row, ee_pos)
    row1(rec[4], row, d_0)
    row1(rec[5], row, v_d)


@njit(inline="always")
def _record_controller(rec, row, c, vhat, work, leaders):
    """The controller's part of row ``row`` (:data:`SERIES` after :data:`ROW_HEAD`): the
    estimates the period started from, ``vhat``, and what it wrote, ``work``."""
    row2(rec[6], row, vhat[:, :3])
    row2(rec[7], row, c.lam)
    row2(rec[8], row, work.e[:, :3])
    row1(rec[9], row, work.residual)
    row1(rec[10], row, work.kkt_primal)
    row1(rec[11], row, work.kkt_dual)
    row1(rec[12], row, work.kkt_complementarity)
    row1(rec[13], row, work.infeasible)
    row1(rec[14], row, leaders)
    rec[15][row] = c.topology_index[0]
    if rec[28].shape[0] > 0:  # the mailboxes' counts (FAULT_SERIES)
        rec[28][row] = c.network.mail.counts[1]
        rec[29][row] = c.network.mail.counts[2]


@njit(inline="always")
def _record_faults(rec, row, active, seen, target):
    """The faults' part of row ``row`` (:data:`FAULT_SERIES`, the mailboxes' counts left to
    :func:`_record_controller`): those in force, the flanges as measured and the targets as
    actuated, of the series the run records (the others stand in empty)."""
    if rec[27].shape[0] > 0:
        row1(rec[27], row, active)
    if rec[30].shape[0] > 0:
        row2(rec[30], row, seen)
    if rec[31].shape[0] > 0:
        row2(rec[31], row, target)


@njit(inline="always")
def record_physics(rec, row, s):
    """The physics part of row ``row`` (:data:`PHYSICS_SERIES`), read from the data's
    ``efc_*`` arrays and contacts where MuJoCo's arena holds them this step."""
    f, data = s.fields, s.data
    ne, nefc, n_jac = read_int(data + f.ne), read_int(data + f.nefc), read_int(data + f.nJ)
    efc_force = carray(doubles_at(read_address(data + f.efc_force)), nefc)
    physics_signals_into(
        s.qvel, s.site_xpos, efc_force, ne, s.dof_adr, s.site_ids, s.grasp_ids,
        s.welds_in_order, s.qvel_arms, s.weld_gap, s.weld_force,
    )  # fmt: skip
    weld_signals_into(
        carray(doubles_at(read_address(data + f.efc_J)), n_jac),
        carray(ints_at(read_address(data + f.efc_J_rownnz)), nefc),
        carray(ints_at(read_address(data + f.efc_J_rowadr)), nefc),
        carray(ints_at(read_address(data + f.efc_J_colind)), n_jac),
        s.sparse, s.nv, efc_force, s.first_rows, s.payload_dof, s.payload_rot,
        s.payload_pos, s.site_xpos, s.grasp_ids, s.rigid, s.grasp_offset, s.weld_wrench,
        s.internal,
    )  # fmt: skip
    largest = 0.0
    contacts = read_address(data + f.contact)
    for k in range(read_int(data + f.ncon)):
        if read_int(contacts + k * f.contact_bytes + f.contact_efc_address) >= 0:
            call_contact_force(s.contact_force, s.model, data, k, s.contact.ctypes.data)
            if s.contact[0] > largest:
                largest = s.contact[0]
    row2(rec[19], row, s.qvel_arms)
    row1(rec[20], row, s.payload_pos)
    row1(rec[21], row, s.payload_quat)
    row1(rec[22], row, s.weld_gap)
    row1(rec[23], row, s.weld_force)
    row2(rec[24], row, s.weld_wrench)
    row2(rec[25], row, s.internal)
    rec[26][row] = largest


@njit(inline="always")
def actuate(s, x):
    """The command ``x`` to the velocity servos, each arm's load torque
    (:meth:`~iiwa_coop.world.scene.Scene.load_torques_into`) to its motors, then the
    physics over the period: ``mj_step2``, then ``mj_step``."""
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            s.ctrl[i, j] = x[i, j]
            torque = s.jac[i, 2, j] * s.load_share_n
            limit = s.load_limit_nm[i, j]
            if torque < -limit:
                torque = -limit
            elif torque > limit:
                torque = limit
            s.load_ctrl[i, j] = torque
    call_model_data(s.step2, s.model, s.data)
    for _ in range(s.steps_per_period - 1):
        call_model_data(s.step, s.model, s.data)


def recorded_names(
    pose: bool,
    physics: bool,
    faults: tuple[str, ...] = (),
    controller: bool = True,
    avoidance: bool = False,
) -> tuple[str, ...]:
    """The series a run records, in the recorder's order: :data:`SERIES` (only
    :data:`ROW_HEAD` without a ``controller``: ``hold``), the pose task's
    :data:`POSE_SERIES`, the damper rows' :data:`AVOIDANCE_SERIES`, ``ee_quat``, in physics
    mode :data:`PHYSICS_SERIES`, then the faults' (:func:`fault_series`)."""
    head: tuple[str, ...] = ROW_HEAD
    if controller:
        head = SERIES + (POSE_SERIES if pose else ()) + (AVOIDANCE_SERIES if avoidance else ())
    return head + ("ee_quat",) + (PHYSICS_SERIES if physics else ()) + faults


def recorded_arrays(arrays: dict[str, np.ndarray], n_arms: int) -> tuple[np.ndarray, ...]:
    """The recorder's ``arrays`` as :func:`run_periods` writes them, every run's layout
    (``recorded_names(True, True, FAULT_SERIES)``, then :data:`AVOIDANCE_SERIES`): a series
    the run does not record (the controller's with ``hold``, the pose task's, the
    physics', the faults', the damper rows') stands in as an empty array of its kind, so
    that one compiled kernel serves every run of a kind."""
    shapes = {
        "vhat": (n_arms, 3), "lam": (n_arms, 3), "formation_error": (n_arms, 3),
        "equality_residual": (n_arms,), "kkt_primal": (n_arms,), "kkt_dual": (n_arms,),
        "kkt_complementarity": (n_arms,), "infeasible": (n_arms,), "leaders": (n_arms,),
        "topology_index": (), "omega_hat": (n_arms, 3), "formation_error_rot": (n_arms, 3),
        "qvel": (n_arms, 7), "payload_pos": (3,), "payload_quat": (4,), "weld_violation": (n_arms,),
        "weld_force": (n_arms,), "weld_wrench": (n_arms, 6), "internal_wrench": (n_arms, 6),
        "contact_force_n": (), "fault_active": (0,), "links_up": (), "messages_lost": (),
        "ee_pos_measured": (n_arms, 3), "joint_vel_target": (n_arms, 7),
        "avoidance_rows": (n_arms,), "avoidance_dist": (n_arms,),
    }  # fmt: skip
    kinds = {
        "infeasible": np.bool_, "leaders": np.bool_, "topology_index": np.int64,
        "fault_active": np.bool_, "links_up": np.int64, "messages_lost": np.int64,
        "avoidance_rows": np.int64,
    }  # fmt: skip
    return tuple(
        arrays[name] if name in arrays else np.zeros((0, *shapes[name]), kinds.get(name, float))
        for name in recorded_names(True, True, FAULT_SERIES) + AVOIDANCE_SERIES
    )


def loop_state(
    scene: Scene,
    data: mujoco.MjData,
    sensing: Sensing,
    physics: bool,
    steps_per_period: int,
    actuators: tuple[np.ndarray, np.ndarray],
) -> LoopState:
    """The :class:`LoopState` of a run on ``scene``'s ``data``, sensed into ``sensing``'s
    arrays; ``actuators``: the (N, 7) views of ``data.ctrl`` of its servos and motors."""
    calls = function_addresses()
    model, n_arms, body = scene.model, scene.n_arms, scene.payload_body_id
    dim = sensing.jac.shape[1]  # 3, or 6 with the pose task
    return LoopState(
        physics, steps_per_period, calls["mj_kinematics"], calls["mj_comPos"],
        calls["mj_step"], calls["mj_step1"], calls["mj_step2"], calls["mj_contactForce"],
        model._address, data._address, data_fields(), data.xaxis, data.xanchor,
        data.site_xpos, data.site_xmat, data.qpos, data.qvel, data.warning.number,
        scene.joint_ids, scene.flange_site_ids, scene.qpos_adr, MAX_JOINT_SPEED_RAD_S,
        sensing.q, sensing.ee_pos, sensing.jac,
        np.zeros((n_arms, 3, 3)) if sensing.ee_rot is None else sensing.ee_rot, *actuators,
        float(scene.load_share_n),
        scene.load_torque_limit_nm, scene.dof_adr, scene.grasp_site_ids,
        bool(scene.welds_in_arm_order), 6 * np.arange(n_arms, dtype=np.int64),
        int(model.jnt_dofadr[model.body_jntadr[body]]), data.xmat[body].reshape(3, 3),
        data.xpos[body], data.xquat[body], scene.config.grasp == "rigid",
        bool(mujoco.mj_isSparse(model)), int(model.nv), np.zeros((n_arms, dim)), np.zeros(dim),
        np.zeros((n_arms, 4)), np.zeros((n_arms, 7)), np.zeros(n_arms), np.zeros(n_arms),
        np.zeros((n_arms, 6)), np.zeros((n_arms, 6)), np.zeros((n_arms, 3)), np.zeros(6),
    )  # fmt: skip


COMPILE_PAYS_PERIODS = 400_000
"""Control periods from which a run wins back the compiled loop's compile, which numba's
cache then keeps (about 9 s on this project's 2-core machine on a quiet day of the
seventh session, about 31 s in a slow hour of the tenth, against 14 to 27 us saved per
period on circle10)."""


def compile_pays(n_periods: int, chunk: tuple) -> bool:
    """Whether a run of ``n_periods`` takes the compiled loop when asked for ``auto``:
    :func:`run_periods` for the types of ``chunk`` (its arguments) is compiled or in
    numba's cache already, or the run is long enough to win the compile back
    (:data:`COMPILE_PAYS_PERIODS`). So a first short run is never slower for it."""
    return n_periods >= COMPILE_PAYS_PERIODS or is_compiled(run_periods, chunk)


@functools.cache
def c_api_ready() -> bool:
    """Whether MuJoCo's C API answers from compiled code here
    (:func:`~iiwa_coop.world.capi.c_api_problem`, checked once per process); if not, one
    warning says why, every run takes the reference loop, and the clearance is measured
    row by row."""
    problem = c_api_problem_once()
    if problem is not None:
        warnings.warn(
            f"the compiled run loop is off, every run takes the Python loop: {problem}",
            RuntimeWarning,
            stacklevel=2,
        )
    return problem is None
