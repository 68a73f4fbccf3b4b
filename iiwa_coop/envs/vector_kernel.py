"""One compiled call that steps many episodes: the vector environment's kernel
(:mod:`iiwa_coop.envs.vector_env`).

For every sub-environment it runs, :func:`step_episodes` does what
:meth:`~iiwa_coop.envs.episode.Episode.advance` and the single environment's observation
and reward do, to the bit, with no Python between two sub-environments: the recorded row of
the period (``t``, ``q``, ``joint_vel_cmd``, ``ee_pos``, ``r_d``, ``v_d``, ``ee_quat`` and,
in physics mode, the physics series), the action to the velocity servos and each arm's load
torque, ``mj_step2`` and ``mj_step`` (physics) or the kinematic step ``q <- q + x dt`` with
``mj_kinematics``, then the next period's ``mj_step1`` and sensing, the observation, and the
reward's terms with :func:`~iiwa_coop.envs.gym_env.default_reward`. It calls the compiled
run loop's parts (:mod:`iiwa_coop.run.compiled`, :mod:`iiwa_coop.world.sensor`,
:mod:`iiwa_coop.world.capi`). In kinematic mode it leaves out what nothing it measures
reads: the geoms' poses (it hides the bodies' geoms from ``mj_kinematics`` for its call,
where :func:`twin_problem` found that this changes nothing else) and ``mj_comPos`` (the
bodies' inertias and motion axes about the centre of mass). The vector environment computes
both when it brings an episode's Python side up to date.

Each episode is one row of addresses (:func:`episode_addresses`: its ``mjModel`` and
``mjData``, the data's arrays, its sensing, joints and recorder), read in the kernel as
arrays without reference counts; what every episode of the scenario shares (the scene's
indices, MuJoCo's functions, scratch space) is one :class:`Shared`. So the kernel compiles
once for any number of sub-environments, and a sub-environment costs a few loads.

A step that needs Python is left alone before anything of it ran (:data:`LEFT`): an
action that is not finite (or, kinematic, faster than the loop allows: the loop's own
checks then end the episode with its message), or a physics row whose welds need the
general path. A state whose sensing fails after the step is flagged
(:data:`SENSING_FAILED`): Python then takes the loop's own message.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import mujoco
import numpy as np
from numba import carray

from iiwa_coop.envs.episode import Episode, reward_terms_into
from iiwa_coop.jit import borrowing, njit, row1, row2
from iiwa_coop.run.compiled import (
    MAX_JOINT_SPEED_RAD_S,
    PHYSICS_SERIES,
    ROW_HEAD,
    actuate,
    command_needs_python,
    record_head,
    record_physics,
    welds_need_python,
)
from iiwa_coop.trajectory import SampledTrajectory
from iiwa_coop.world.arm import ARM_DOF
from iiwa_coop.world.capi import (
    DataFields,
    call_model_data,
    data_fields,
    doubles_at,
    function_addresses,
    ints_at,
)
from iiwa_coop.world.sensor import SENSED_FINE, rotations_to_quats_into, sense_into

RAN, LEFT, SENSING_FAILED = 0, 1, 2
"""What :func:`step_episodes` did with a sub-environment: stepped it; left it to Python
before anything of its step ran; stepped it, and the sensing after the step failed."""

ADDRESSES = (
    "model", "body_geomnum", "data", "xaxis", "xanchor", "site_xpos", "site_xmat", "qpos",
    "qvel", "warning", "ctrl", "xpos", "xquat", "xmat", "q", "ee_pos", "jac", "q_kin",
    "ee_pos0", "dist0", "payload_home",
)  # fmt: skip
"""An episode's row of addresses (:func:`episode_addresses`), then its recorder's arrays in
:func:`recorded_series` order (0 for the physics series in kinematic mode)."""
(
    MODEL, BODY_GEOMNUM, DATA, XAXIS, XANCHOR, SITE_XPOS, SITE_XMAT, QPOS, QVEL, WARNING,
    CTRL, XPOS, XQUAT, XMAT, Q, EE_POS, JAC, Q_KIN, EE_POS0, DIST0, PAYLOAD_HOME,
) = range(len(ADDRESSES))  # fmt: skip
REC = len(ADDRESSES)  # the first recorded series' address


def recorded_series(physics: bool) -> tuple[str, ...]:
    """The series an episode records, in its recorder's order (the agents have no
    telemetry)."""
    return (*ROW_HEAD, "ee_quat", *(PHYSICS_SERIES if physics else ()))


class Shared(NamedTuple):
    """What every episode of a scenario shares, as the kernel reads it: the mode, MuJoCo's
    functions and ``mjData``'s field offsets, the sizes of the arrays behind an episode's
    addresses, the scene's indices and constants, and the scratch arrays of one step. The
    field names the run loop's parts read are :class:`~iiwa_coop.run.compiled.LoopState`'s."""

    physics: bool
    steps_per_period: int
    kinematics: int
    step: int
    step1: int
    step2: int
    contact_force: int
    fields: DataFields
    n_joints: int  # the model's njnt
    n_sites: int
    n_qpos: int
    n_dof: int
    n_bodies: int
    n_warnings: int
    n_rows: int  # the recorder's rows
    body: int  # the payload's body id
    joint_ids: np.ndarray
    site_ids: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    grasp_ids: np.ndarray
    load_limit_nm: np.ndarray
    welds_in_order: bool
    first_rows: np.ndarray
    payload_dof: int
    rigid: bool
    sparse: bool
    nv: int
    max_speed: float
    hide_geoms: bool  # mj_kinematics without the geoms' poses (module docstring)
    ee_quat: np.ndarray  # scratch, (N, 4)
    qvel_arms: np.ndarray  # scratch, the recorded physics signals
    weld_gap: np.ndarray
    weld_force: np.ndarray
    weld_wrench: np.ndarray
    internal: np.ndarray
    grasp_offset: np.ndarray
    contact: np.ndarray
    geom_counts: np.ndarray  # scratch, (n_bodies,) the bodies' geom counts while hidden


def shared_of(episode: Episode, hide_geoms: bool) -> Shared:
    """The :class:`Shared` of ``episode``'s scenario (another episode of it shares it if
    :func:`shares` says so); ``hide_geoms``: kinematics without the geoms' poses."""
    loop, scene = episode.loop, episode.scene
    model, n = scene.model, scene.n_arms
    calls = function_addresses()
    return Shared(
        loop.physics, loop.s.steps_per_control if loop.physics else 1, calls["mj_kinematics"],
        calls["mj_step"], calls["mj_step1"], calls["mj_step2"], calls["mj_contactForce"],
        data_fields(), model.njnt, model.nsite, model.nq, model.nv, model.nbody,
        loop.data.warning.number.size, loop.rec.n_rows, scene.payload_body_id,
        scene.joint_ids, scene.flange_site_ids, scene.qpos_adr, scene.dof_adr,
        scene.grasp_site_ids, scene.load_torque_limit_nm,
        bool(scene.welds_in_arm_order), 6 * np.arange(n, dtype=np.int64),
        int(model.jnt_dofadr[model.body_jntadr[scene.payload_body_id]]),
        scene.config.grasp == "rigid", bool(mujoco.mj_isSparse(model)), int(model.nv),
        MAX_JOINT_SPEED_RAD_S, hide_geoms, np.zeros((n, 4)), np.zeros((n, ARM_DOF)),
        np.zeros(n), np.zeros(n), np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 3)),
        np.zeros(6), np.zeros(model.nbody, np.int32),
    )  # fmt: skip


def shares(a: Shared, b: Shared) -> bool:
    """Whether the kernel can read two episodes with one :class:`Shared` (every field but
    the scratch arrays equal)."""
    keep = Shared._fields.index("ee_quat")
    return all(
        np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y
        for x, y in zip(a[:keep], b[:keep], strict=True)
    )


def kinematics_twin(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of ``model`` whose bodies own no geoms (``body_geomnum`` 0), as the kernel
    makes ``model`` for its ``mj_kinematics`` call (:func:`twin_problem`'s): the bodies,
    joints and sites posed as on ``model``, to the bit, the geoms' poses left as they were
    (circle10: 3.3 us a call instead of 4.4)."""
    twin = copy.copy(model)
    twin.body_geomnum[:] = 0
    return twin


TWIN_FIELDS = (
    "qpos", "xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis", "site_xpos",
    "site_xmat",
)  # fmt: skip
"""What ``mj_kinematics`` writes but the geoms' poses."""


def twin_problem(model: mujoco.MjModel, twin: mujoco.MjModel, data: mujoco.MjData) -> str | None:
    """None if ``mj_kinematics`` on ``twin`` poses what it does on ``model``
    (:data:`TWIN_FIELDS`, to the bit) from ``data``'s state with every joint moved by 0.1
    rad, and leaves the geoms; else what differs (another MuJoCo may not loop over the
    bodies' geoms)."""
    full, skipped = copy.copy(data), copy.copy(data)
    full.qpos[:] += 0.1
    skipped.qpos[:] = full.qpos
    mujoco.mj_kinematics(model, full)
    mujoco.mj_kinematics(twin, skipped)
    for name in TWIN_FIELDS:
        if not np.array_equal(getattr(full, name), getattr(skipped, name)):
            return f"mj_kinematics without the geoms gives another {name}"
    if model.ngeom and np.array_equal(full.geom_xpos, skipped.geom_xpos):
        return "mj_kinematics without the geoms still poses them"
    return None


def episode_addresses(episode: Episode) -> tuple[np.ndarray, np.ndarray] | None:
    """``episode``'s row of addresses (:data:`ADDRESSES`, then its recorder's arrays) and
    the payload's home pose it points to (to be kept alive with the episode), or None where
    the kernel does not cover it: faults, a payload pose in the sensing
    (``controller.avoidance``), a timing hook, arrays not laid out as the kernel reads them,
    or a recorder not yet started (the episode's first step starts it)."""
    loop = episode.loop
    data, sensing = loop.data, loop.sensing
    if (
        loop.faults is not None
        or sensing.payload_pose is not None
        or loop.part_times is not None
        or tuple(loop.rec.arrays) != recorded_series(loop.physics)
    ):
        return None
    arrays = [
        data.xaxis, data.xanchor, data.site_xpos, data.site_xmat, data.qpos, data.qvel,
        data.ctrl, data.xpos, data.xquat, data.xmat, sensing.q, sensing.ee_pos, sensing.jac,
        loop.q_kin, episode.ee_pos0, episode.dist0, *loop.rec.arrays.values(),
    ]  # fmt: skip
    if not all(a.flags.c_contiguous and a.dtype == np.float64 for a in arrays):
        return None
    geom_counts = loop.scene.model.body_geomnum
    if not (geom_counts.flags.c_contiguous and geom_counts.dtype == np.int32):
        return None
    adr = loop.scene.payload_qpos_adr
    home = loop.scene.model.key("home").qpos[adr : adr + 7].copy()
    row = [
        loop.scene.model._address, geom_counts.ctypes.data, data._address,
        data.xaxis.ctypes.data, data.xanchor.ctypes.data, data.site_xpos.ctypes.data,
        data.site_xmat.ctypes.data,
        data.qpos.ctypes.data, data.qvel.ctypes.data, data.warning.lastinfo.ctypes.data,
        data.ctrl.ctypes.data, data.xpos.ctypes.data, data.xquat.ctypes.data,
        data.xmat.ctypes.data, sensing.q.ctypes.data, sensing.ee_pos.ctypes.data,
        sensing.jac.ctypes.data, loop.q_kin.ctypes.data, episode.ee_pos0.ctypes.data,
        episode.dist0.ctypes.data, home.ctypes.data,
        *(a.ctypes.data for a in loop.rec.arrays.values()),
    ]  # fmt: skip
    row += [0] * (REC + len(recorded_series(True)) - len(row))  # kinematic: no physics series
    return np.array(row, np.int64), home


def path_table(episode: Episode) -> tuple[np.ndarray, np.ndarray]:
    """``d_0`` and ``v_d`` (T + 1, 3) of every period of ``episode``'s scenario, sampled in
    the blocks a :class:`~iiwa_coop.trajectory.SampledTrajectory` samples as an episode
    steps from period 0 (so the same numbers as the episode's own)."""
    s = episode.s
    path = SampledTrajectory(episode.loop.trajectory.trajectory, s.control_dt)
    d, v = np.empty((episode.n_steps + 1, 3)), np.empty((episode.n_steps + 1, 3))
    k = 0
    while k <= episode.n_steps:
        first, block_d, block_v = path.block(k)
        rows = min(len(block_d), episode.n_steps + 1 - k)
        d[k : k + rows], v[k : k + rows] = block_d[:rows], block_v[:rows]
        k = first + rows
    return d, v


class Batch(NamedTuple):
    """The kernel's outputs, one row per sub-environment: the observation's arrays, the
    reward's terms, the default reward, and what it did (:data:`RAN`, ...)."""

    q: np.ndarray  # (K, N, 7) rad
    qvel: np.ndarray  # (K, N, 7) rad/s
    ee_pos: np.ndarray  # (K, N, 3) m
    jac: np.ndarray  # (K, N, 3, 7) m/rad
    payload_pos: np.ndarray  # (K, 3) m
    payload_quat: np.ndarray  # (K, 4)
    r_d: np.ndarray  # (K, 3) m
    v_d: np.ndarray  # (K, 3) m/s
    tracking_m: np.ndarray  # (K, N)
    excess_rad: np.ndarray  # (K, N)
    stretch_m: np.ndarray  # (K,)
    reward: np.ndarray  # (K,)
    how: np.ndarray  # (K,) int64


def empty_batch(num_envs: int, n_arms: int) -> Batch:
    """A :class:`Batch` of zeros for ``num_envs`` sub-environments of ``n_arms`` arms."""
    k, n = num_envs, n_arms
    return Batch(
        np.zeros((k, n, 7)), np.zeros((k, n, 7)), np.zeros((k, n, 3)), np.zeros((k, n, 3, 7)),
        np.zeros((k, 3)), np.zeros((k, 4)), np.zeros((k, 3)), np.zeros((k, 3)),
        np.zeros((k, n)), np.zeros((k, n)), np.zeros(k), np.zeros(k), np.zeros(k, np.int64),
    )  # fmt: skip


class EpisodeView(NamedTuple):
    """One episode as the kernel reads it: the fields of
    :class:`~iiwa_coop.run.compiled.LoopState` that the run loop's parts it calls read
    (``actuate``, ``record_physics``), its joints, start and recorder."""

    physics: bool
    steps_per_period: int
    step: int
    step2: int
    contact_force: int
    model: int
    data: int
    fields: DataFields
    site_xpos: np.ndarray
    qvel: np.ndarray
    dof_adr: np.ndarray
    site_ids: np.ndarray
    grasp_ids: np.ndarray
    welds_in_order: bool
    qvel_arms: np.ndarray
    weld_gap: np.ndarray
    weld_force: np.ndarray
    sparse: bool
    nv: int
    first_rows: np.ndarray
    payload_dof: int
    payload_rot: np.ndarray
    payload_pos: np.ndarray
    payload_quat: np.ndarray
    rigid: bool
    grasp_offset: np.ndarray
    weld_wrench: np.ndarray
    internal: np.ndarray
    contact: np.ndarray
    ctrl: np.ndarray
    load_ctrl: np.ndarray
    jac: np.ndarray
    load_share_n: float
    load_limit_nm: np.ndarray


@njit(inline="always")
def _doubles(address, shape):
    """The float64 array of ``shape`` at ``address``, C order (no reference count)."""
    return carray(doubles_at(address), shape)


@njit(inline="always")
def _view(h, row, load_share_n, n):
    """The :class:`EpisodeView` of the episode at the addresses ``row`` (``h``: the
    :class:`Shared`; its load share, N; ``n`` arms)."""
    body, dofs = h.body, n * 7
    ctrl = row[CTRL]
    return EpisodeView(
        h.physics, h.steps_per_period, h.step, h.step2, h.contact_force, row[MODEL],
        row[DATA], h.fields, _doubles(row[SITE_XPOS], (h.n_sites, 3)),
        _doubles(row[QVEL], h.n_dof), h.dof_adr, h.site_ids, h.grasp_ids, h.welds_in_order,
        h.qvel_arms, h.weld_gap, h.weld_force, h.sparse, h.nv, h.first_rows, h.payload_dof,
        _doubles(row[XMAT] + 8 * 9 * body, (3, 3)), _doubles(row[XPOS] + 8 * 3 * body, 3),
        _doubles(row[XQUAT] + 8 * 4 * body, 4), h.rigid, h.grasp_offset, h.weld_wrench,
        h.internal, h.contact, _doubles(ctrl, (n, 7)), _doubles(ctrl + 8 * dofs, (n, 7)),
        _doubles(row[JAC], (n, 3, 7)), load_share_n, h.load_limit_nm,
    )  # fmt: skip


@njit(inline="always")
def _recorder(h, row, n):
    """The episode's recorder arrays in the run loop's order (its
    :func:`~iiwa_coop.run.compiled.recorded_names` with the pose task and physics); a series
    the episode does not record stands in as its first array, never written."""
    rows, p = h.n_rows, h.n_rows if h.physics else 0
    t = _doubles(row[REC], rows)
    d = _doubles(row[REC], 0)  # a stand-in
    return (
        t, _doubles(row[REC + 1], (rows, n, 7)), _doubles(row[REC + 2], (rows, n, 7)),
        _doubles(row[REC + 3], (rows, n, 3)), _doubles(row[REC + 4], (rows, 3)),
        _doubles(row[REC + 5], (rows, 3)), d, d, d, d, d, d, d, d, d, d, d, d,
        _doubles(row[REC + 6], (rows, n, 4)), _doubles(row[REC + 7], (p, n, 7)),
        _doubles(row[REC + 8], (p, 3)), _doubles(row[REC + 9], (p, 4)),
        _doubles(row[REC + 10], (p, n)), _doubles(row[REC + 11], (p, n)),
        _doubles(row[REC + 12], (p, n, 6)), _doubles(row[REC + 13], (p, n, 6)),
        _doubles(row[REC + 14], p),
    )  # fmt: skip


@borrowing(cache=True, nogil=True)
def step_episodes(
    h, addresses, load_share_n, run, actions, steps, rows, every, dt_s, path_d, path_v, limits,
    out,
):  # fmt: skip
    """One step of each sub-environment ``i`` with ``run[i]``: the episode at the addresses
    ``addresses[i]`` (:func:`episode_addresses`; ``h`` their :class:`Shared`; its scene's
    ``load_share_n[i]``, N: its payload's weight per arm, which the seed moves) at period
    ``steps[i]``, its recorder at row ``rows[i]``, the joint-velocity action ``actions[i]``
    (N, 7); ``every`` the scenario's ``output.record_every``, ``path_d`` and ``path_v``
    :func:`path_table`'s, ``limits`` ``(q_min, q_max)`` rad. Writes ``out``
    (:class:`Batch`) and advances ``steps`` and ``rows`` of the sub-environments stepped."""
    n = actions.shape[1]
    for i in range(addresses.shape[0]):
        if not run[i]:
            continue
        row, x, k = addresses[i], actions[i], steps[i]
        s = _view(h, row, load_share_n[i], n)
        record = k % every == 0
        if _needs_python(h, s, x, record):
            out.how[i] = LEFT
            continue
        q, ee_pos = _doubles(row[Q], (n, 7)), _doubles(row[EE_POS], (n, 3))
        site_xmat = _doubles(row[SITE_XMAT], (h.n_sites, 9))
        if record:
            rec = _recorder(h, row, n)
            record_head(rec, rows[i], k * dt_s, q, x, ee_pos, path_d[k], path_v[k])
            rotations_to_quats_into(site_xmat, h.site_ids, h.ee_quat)
            row2(rec[18], rows[i], h.ee_quat)
            if h.physics:
                record_physics(rec, rows[i], s)
            rows[i] += 1
        qpos = _doubles(row[QPOS], h.n_qpos)
        if h.physics:
            actuate(s, x)
            call_model_data(h.step1, s.model, s.data)
        else:
            _integrate(h, qpos, _doubles(row[Q_KIN], (n, 7)), x, dt_s)
            _kinematics(h, row, s)
        k += 1
        steps[i] = k
        warnings = carray(ints_at(row[WARNING]), (h.n_warnings, 2))[:, 1]
        sensed = sense_into(
            _doubles(row[XAXIS], (h.n_joints, 3)), _doubles(row[XANCHOR], (h.n_joints, 3)),
            s.site_xpos, qpos, s.qvel, warnings, h.joint_ids, h.site_ids, h.qpos_adr,
            h.physics, h.max_speed, q, ee_pos, s.jac,
        )  # fmt: skip
        out.how[i] = RAN if sensed == SENSED_FINE else SENSING_FAILED
        ee_pos0 = _doubles(row[EE_POS0], (n, 3))
        _observe_into(s, q, ee_pos, ee_pos0, _doubles(row[PAYLOAD_HOME], 7), x, i, out)
        row1(out.r_d, i, path_d[k])
        row1(out.v_d, i, path_v[k])
        dist0 = _doubles(row[DIST0], (n, n))
        _reward_into(q, ee_pos, ee_pos0, dist0, path_d[k], limits, i, out)


@njit(inline="always")
def _needs_python(h, s, x, record):
    """Whether Python runs this step (nothing of it run here): an action that is not
    finite, in kinematic mode one beyond the speed limit, or a physics row whose welds
    need the general path (not all active in arm order)."""
    if command_needs_python(x, x, h.physics, h.max_speed):
        return True
    return (
        record and h.physics and welds_need_python(s.data, h.fields, h.first_rows, h.welds_in_order)
    )


@njit(inline="always")
def _integrate(h, qpos, q_kin, x, dt_s):
    """Kinematic mode: the action integrated into the joints, ``q <- q + x dt``, and
    written to ``qpos``."""
    for i in range(q_kin.shape[0]):
        for j in range(q_kin.shape[1]):
            q_kin[i, j] = q_kin[i, j] + x[i, j] * dt_s
            qpos[h.qpos_adr[i, j]] = q_kin[i, j]


@njit(inline="always")
def _kinematics(h, row, s):
    """``mj_kinematics`` of the episode; with ``h.hide_geoms`` its bodies' geom counts zeroed
    for the call (the geoms' poses left as they were) and put back."""
    if not h.hide_geoms:
        call_model_data(h.kinematics, s.model, s.data)
        return
    counts = carray(ints_at(row[BODY_GEOMNUM]), h.n_bodies)
    for b in range(h.n_bodies):
        h.geom_counts[b] = counts[b]
        counts[b] = 0
    call_model_data(h.kinematics, s.model, s.data)
    for b in range(h.n_bodies):
        counts[b] = h.geom_counts[b]


@njit(inline="always")
def _observe_into(s, q, ee_pos, ee_pos0, home, x, i, out):
    """Row ``i`` of the observation, as the single environment's: the sensing, the joint
    speeds (measured, or the targets ``x`` in kinematic mode), the payload's pose (MuJoCo's,
    or the home pose moved by the flanges' mean displacement, summed arm by arm as numpy's
    mean over the arms sums them)."""
    n = q.shape[0]
    row2(out.q, i, q)
    row2(out.ee_pos, i, ee_pos)
    for a in range(n):
        row2(out.jac[i], a, s.jac[a])
    if s.physics:
        for a in range(n):
            for j in range(q.shape[1]):
                out.qvel[i, a, j] = s.qvel[s.dof_adr[a, j]]
        row1(out.payload_pos, i, s.payload_pos)
        row1(out.payload_quat, i, s.payload_quat)
        return
    row2(out.qvel, i, x)
    for r in range(3):
        total = ee_pos[0, r] - ee_pos0[0, r]
        for a in range(1, n):
            total += ee_pos[a, r] - ee_pos0[a, r]
        out.payload_pos[i, r] = home[r] + total / n
    for r in range(4):
        out.payload_quat[i, r] = home[3 + r]


@njit(inline="always")
def _reward_into(q, ee_pos, ee_pos0, dist0, d_0, limits, i, out):
    """Row ``i`` of the reward's terms (the episode's own kernel) and of
    :func:`~iiwa_coop.envs.gym_env.default_reward`, summed in its order."""
    tracking, excess = out.tracking_m[i], out.excess_rad[i]
    stretch = reward_terms_into(
        ee_pos, ee_pos0, d_0, dist0, q, limits[0], limits[1], tracking, excess
    )
    out.stretch_m[i] = stretch
    n = tracking.shape[0]
    total_tracking, total_excess = 0.0, 0.0
    for a in range(n):
        total_tracking += tracking[a]
        total_excess += excess[a]
    out.reward[i] = -(total_tracking / n + stretch + total_excess)
