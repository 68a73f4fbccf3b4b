"""The compiled run loop: many control periods in one compiled call, MuJoCo's C API
called from inside (:mod:`iiwa_coop.world.capi`), no Python between two periods.

It runs what :class:`~iiwa_coop.run.sim.Simulation` runs, period by period and to the bit
(tests/test_compiled_loop.py): sensing, the paper's controller (the network's messages, the
observer (7), the formation feedback (9)-(10), the QP (12) and the RNN (16), one
:func:`~iiwa_coop.control.controller.rnn_period` call), the row of the recorded periods, and
the kinematic step ``q <- q + x dt`` with MuJoCo's forward kinematics. So far it covers the
kinematic mode of ``method: rnn`` and ``no_feedback`` on the position task, without faults,
avoidance or a switching topology; every other run takes the reference loop.

A period that needs Python (a QP whose certificate is unsure, decided exactly by daqp; a
command that is not finite or too fast; a solver's failure) is handed back after its
controller ran, and the Python loop ends it as it ends its own
(:meth:`~iiwa_coop.control.controller.CooperativeController.resume`, then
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

from iiwa_coop.control.controller import Sensing, rnn_period
from iiwa_coop.jit import njit
from iiwa_coop.world.capi import c_api_problem, call_model_data, function_addresses
from iiwa_coop.world.scene import Scene
from iiwa_coop.world.sensor import Sensor, rotations_to_quats_into, sense_into

CHUNK_PERIODS = 200
"""Periods per compiled call at most: the loop's progress interval; in a chunk of
circle10's (about 10 ms) a signal waits far less than the 0.5 s a stop may take."""

SERIES = (
    "t", "q", "joint_vel_cmd", "ee_pos", "r_d", "v_d", "vhat", "lam", "formation_error",
    "equality_residual", "kkt_primal", "kkt_dual", "kkt_complementarity", "infeasible",
    "leaders", "topology_index", "ee_quat",
)  # fmt: skip
"""The recorded series the compiled loop writes, in the recorder's order."""

RAN, HANDED_OVER, SENSING_FAILED = 0, 1, 2
"""How a chunk ended: every period ran; period k's controller ran and Python ends the
period; period k's sensing failed, before anything of it ran."""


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


class KinematicState(NamedTuple):
    """The MuJoCo state the kinematic periods read and write: the C calls (function, model
    and data addresses), the data's views, the scene's indices, the run's sensing and
    joints, and the period's scratch arrays."""

    kinematics: int  # mj_kinematics
    com_pos: int  # mj_comPos
    model: int
    data: int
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
    max_speed: float  # rad/s: beyond it a command has exploded
    q: np.ndarray  # (N, 7) the sensed joints
    ee_pos: np.ndarray  # (N, 3) the sensed flanges
    jac: np.ndarray  # (N, 3, 7) their Jacobians
    disp: np.ndarray  # (N, 3) scratch: the flanges' displacements
    command_rate: np.ndarray  # (3,) scratch: a_d
    ee_quat: np.ndarray  # (N, 4) scratch: the flanges' orientations


@njit(cache=True, nogil=True)
def kinematic_periods(first, last, dt_s, every, row, unrecorded, flip, q_kin, path, s, c, rec):
    """Periods ``first`` to ``last`` of a kinematic run (:class:`KinematicState` ``s``,
    :class:`~iiwa_coop.control.controller.CompiledPeriods` ``c``, the joints ``q_kin``,
    the sampled path ``(first period, d_0, v_d)``, the recorder's arrays ``rec`` in
    :data:`SERIES` order, its next ``row``, the work set ``flip`` the next period writes,
    the count of infeasible periods no row holds). Returns ``(how, k, flip, row,
    unrecorded)``: how the chunk ended (:data:`RAN`, k = last + 1, or the period k handed
    over) and the counters after it."""
    path_first, path_d, path_v = path
    for k in range(first, last + 1):
        if sense_into(
            s.xaxis, s.xanchor, s.site_xpos, s.qpos, s.qvel, s.warnings, s.joint_ids,
            s.site_ids, s.qpos_adr, False, s.max_speed, s.q, s.ee_pos, s.jac,
        ):  # fmt: skip
            return SENSING_FAILED, k, flip, row, unrecorded
        d_0, v_d = path_d[k - path_first], path_v[k - path_first]
        old, new = c.works[1 - flip], c.works[flip]
        s.disp[:] = s.ee_pos - c.ee_pos0
        for r in range(3):
            s.command_rate[r] = (v_d[r] - c.v_d_prev[r]) / dt_s
        if c.rnn_params[0].least_squares:
            c.least_squares[:] = old.infeasible
        rnn_period(
            c.src, c.dst, old.vhat, s.disp, old.rate, c.leaders,
            old.vhat, old.z, old.heard, old.weight, c.restart, c.ramp_on, c.shared,
            s.command_rate, c.coeffs, v_d, d_0, s.disp, s.q, s.jac, c.qp_params, None, 0.0,
            c.x, c.lam, c.steps, c.basis, c.linear, c.slack, c.least_squares, c.rnn_params,
            c.status, None, None, None, None,
            new.c, new.e, new.u, new.lo, new.hi, new.heard_rate, new.heard, new.weight,
            new.vhat, new.z, new.rate, new.residual, new.infeasible, new.kkt_primal,
            new.kkt_dual, new.kkt_complementarity, new.heard_vhat, new.heard_disp,
        )  # fmt: skip
        flip = 1 - flip
        c.v_d_prev[:] = v_d
        status = c.status[0]
        if (
            not status.delivered
            or status.status != 0
            or status.n_unsure > 0
            or not all_finite(c.x)
            or not all_within(c.x, s.max_speed)
        ):
            return HANDED_OVER, k, flip, row, unrecorded
        if k % every == 0:
            rotations_to_quats_into(s.site_xmat, s.site_ids, s.ee_quat)
            _record(rec, row, k * dt_s, s, c, d_0, v_d, old.vhat, new)
            row += 1
        elif new.infeasible.any():
            unrecorded += 1
        for i in range(q_kin.shape[0]):
            for j in range(q_kin.shape[1]):
                q_kin[i, j] = q_kin[i, j] + c.x[i, j] * dt_s
                s.qpos[s.qpos_adr[i, j]] = q_kin[i, j]
        call_model_data(s.kinematics, s.model, s.data)
        call_model_data(s.com_pos, s.model, s.data)
    return RAN, last + 1, flip, row, unrecorded


@njit(cache=True, nogil=True)
def _record(rec, row, t_s, s, c, d_0, v_d, vhat, work):
    """Row ``row`` of the recorder's arrays ``rec`` (:data:`SERIES`), as the Python loop
    writes it."""
    rec[0][row] = t_s
    rec[1][row] = s.q
    rec[2][row] = c.x
    rec[3][row] = s.ee_pos
    rec[4][row] = d_0
    rec[5][row] = v_d
    rec[6][row] = vhat[:, :3]
    rec[7][row] = c.lam
    rec[8][row] = work.e[:, :3]
    rec[9][row] = work.residual
    rec[10][row] = work.kkt_primal
    rec[11][row] = work.kkt_dual
    rec[12][row] = work.kkt_complementarity
    rec[13][row] = work.infeasible
    rec[14][row] = c.leaders
    rec[15][row] = c.topology_index
    rec[16][row] = s.ee_quat


def kinematic_state(
    scene: Scene, data: mujoco.MjData, sensor: Sensor, sensing: Sensing
) -> KinematicState:
    """The :class:`KinematicState` of a run on ``scene``'s ``data``, sensed into
    ``sensing``'s arrays."""
    calls = function_addresses()
    n_arms = scene.n_arms
    return KinematicState(
        calls["mj_kinematics"], calls["mj_comPos"], scene.model._address, data._address,
        data.xaxis, data.xanchor, data.site_xpos, data.site_xmat, data.qpos, data.qvel,
        data.warning.number, scene.joint_ids, scene.flange_site_ids, scene.qpos_adr,
        sensor.max_speed, sensing.q, sensing.ee_pos, sensing.jac, np.zeros((n_arms, 3)),
        np.zeros(3), np.zeros((n_arms, 4)),
    )  # fmt: skip


@functools.cache
def c_api_ready() -> bool:
    """Whether MuJoCo's C API answers from compiled code here
    (:func:`~iiwa_coop.world.capi.c_api_problem`, checked once per process); if not, one
    warning says why, and every run takes the reference loop."""
    problem = c_api_problem()
    if problem is not None:
        warnings.warn(
            f"the compiled run loop is off, every run takes the Python loop: {problem}",
            RuntimeWarning,
            stacklevel=2,
        )
    return problem is None
