"""The wrenches the arms' welds exert on the payload, and their internal part.

Each weld ``i`` is an ``mjEQ_WELD`` equality with six constraint rows (three translational,
three rotational, the latter scaled by the weld's torquescale: 0 for a point grasp).
The generalized force of those rows on the payload's free joint is
``g_i = J_i[:, payload]^T f_i`` (``efc_J``, ``efc_force``), exactly the part of
``qfrc_constraint`` that weld puts on the payload. A free joint's first three dofs are
world translations of the body's origin, its last three rotations about the body's own axes,
so ``g_i`` is the force (world) and the torque about the payload's origin (payload frame).

:func:`weld_wrenches_into` turns them into ``w_i = (f_i, tau_i)``: world frame, the torque
taken about the grasp point ``p_i``. With ``r_i = p_i - x`` (``x`` the payload's origin, the
point the trajectory moves), the resultant on the payload is ``W = G w``, with the grasp
matrix ``G = [G_1 ... G_N]``,

    G_i = [[I, 0], [[r_i]x, I]]   (rigid grasp: force and torque)
    G_i = [[I], [[r_i]x]]          (point grasp: force only),

and Newton-Euler ``W + m g = m a_com`` (about the centre of mass, for the torque). The
INTERNAL wrench is the part of the stacked ``w`` that ``G`` maps to zero: the squeeze and
twist that cancel on the payload rather than moving it,

    w_int = (I - G^+ G) w,   G^+ = G^T (G G^T)^+,

the projection onto ``G``'s null space (with the Euclidean metric on (N, N m), metres as the
length unit). ``w - w_int = G^+ W`` is the least-norm distribution of the resultant.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from iiwa_coop.jit import borrowing, njit


@njit(cache=True)
def _wrenches_kernel(
    efc_j, rownnz, rowadr, colind, sparse, nv, efc_force, first_rows, dof0, rot, origin,
    site_xpos, grasp_ids, out,
):  # fmt: skip
    """out[i] = (f_i, tau_i): the generalized force ``J[r, dof0:dof0+6]^T efc_force[r]``
    of weld i's six rows r on the payload's free joint (zero where ``first_rows[i] < 0``:
    the weld is inactive), its torque turned from the payload's frame (``rot``, 3 x 3) to
    the world and taken about the grasp point. ``efc_j`` dense (nefc * nv) or sparse (rows
    ``rowadr``/``rownnz``, columns ``colind``)."""
    g = np.zeros(6)
    for i in range(first_rows.shape[0]):
        g[:] = 0.0
        r0 = first_rows[i]
        if r0 >= 0:
            for r in range(r0, r0 + 6):
                f = efc_force[r]
                if sparse:
                    a = rowadr[r]
                    for k in range(rownnz[r]):
                        col = colind[a + k]
                        if dof0 <= col < dof0 + 6:
                            g[col - dof0] += efc_j[a + k] * f
                else:
                    for c in range(6):
                        g[c] += efc_j[r * nv + dof0 + c] * f
        p = site_xpos[grasp_ids[i]]
        ox, oy, oz = p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]
        fx, fy, fz = g[0], g[1], g[2]
        for a in range(3):
            out[i, a] = g[a]
            out[i, 3 + a] = rot[a, 0] * g[3] + rot[a, 1] * g[4] + rot[a, 2] * g[5]
        out[i, 3] -= oy * fz - oz * fy  # minus offset x force: about the grasp point
        out[i, 4] -= oz * fx - ox * fz
        out[i, 5] -= ox * fy - oy * fx


@borrowing(cache=True)
def weld_signals_into(
    efc_j, rownnz, rowadr, colind, sparse, nv, efc_force, first_rows, dof0, rot, origin,
    site_xpos, grasp_ids, rigid, offset, wrench, internal,
):  # fmt: skip
    """The weld wrenches (:func:`_wrenches_kernel`) into ``wrench`` (N, 6), the grasp
    offsets into ``offset`` (N, 3) and the internal wrench (:func:`internal_wrench_into`)
    into ``internal`` (N, 6), in one compiled call (every recorded period)."""
    _wrenches_kernel(
        efc_j, rownnz, rowadr, colind, sparse, nv, efc_force, first_rows, dof0, rot, origin,
        site_xpos, grasp_ids, wrench,
    )  # fmt: skip
    for i in range(grasp_ids.shape[0]):
        for a in range(3):
            offset[i, a] = site_xpos[grasp_ids[i], a] - origin[a]
    internal_wrench_into(wrench, offset, rigid, internal)


def weld_first_rows(data: mujoco.MjData, weld_ids: np.ndarray) -> np.ndarray:
    """(N,) the first ``efc`` row of each weld equality (-1 where it has none this step),
    found through ``efc_type`` and ``efc_id``."""
    nefc = data.nefc
    rows = np.flatnonzero(data.efc_type[:nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
    first = np.full(len(weld_ids), -1, dtype=np.int64)
    if rows.size == 0:
        return first
    eq_ids = data.efc_id[rows]
    is_first = np.ones(rows.size, dtype=bool)
    is_first[1:] = eq_ids[1:] != eq_ids[:-1]
    where = {int(e): int(r) for e, r in zip(eq_ids[is_first], rows[is_first], strict=True)}
    for i, weld in enumerate(weld_ids):
        first[i] = where.get(int(weld), -1)
    return first


def weld_wrenches_into(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    first_rows: np.ndarray,
    payload_body_id: int,
    grasp_site_ids: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """(N, 6) into ``out``: the wrench ``(f_i, tau_i)`` weld ``i`` exerts on the payload,
    world frame, the torque about its grasp point, from the rows ``first_rows``
    (:func:`weld_first_rows`) of MuJoCo's last constraint solve."""
    dof0 = int(model.jnt_dofadr[model.body_jntadr[payload_body_id]])
    _wrenches_kernel(
        data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind,
        bool(mujoco.mj_isSparse(model)), model.nv, data.efc_force, first_rows, dof0,
        data.xmat[payload_body_id].reshape(3, 3), data.xpos[payload_body_id], data.site_xpos,
        grasp_site_ids, out,
    )  # fmt: skip
    return out


@njit(cache=True)
def internal_wrench_into(wrench, offset, rigid, out):
    """out (N, 6) <- ``w - G^+ G w`` for one instant: weld wrenches (N, 6) about the grasp
    points, offsets (N, 3) from the payload's origin (compiled: every recorded period).

    With ``S_i = [r_i]x``: ``G G^T = sum_i [[I, -S_i], [S_i, c I - S_i S_i]]`` (``c`` = 1
    rigid, 0 point; ``S S = r r^T - |r|^2 I``) and ``G_i^T y = (y_f - r_i x y_t, y_t)``
    (rigid; the force alone for a point grasp), so no (6, 6N) matrix is formed. For point
    grasps only the forces enter (G is 6 x 3N) and the internal torque is zero."""
    n = wrench.shape[0]
    c = 1.0 if rigid else 0.0
    gram = np.zeros((6, 6))
    total = np.zeros(6)
    for i in range(n):
        rx, ry, rz = offset[i, 0], offset[i, 1], offset[i, 2]
        fx, fy, fz = wrench[i, 0], wrench[i, 1], wrench[i, 2]
        r = (rx, ry, rz)
        r2 = rx * rx + ry * ry + rz * rz
        for a in range(3):
            gram[a, a] += 1.0
            gram[3 + a, 3 + a] += c + r2
            for b in range(3):
                gram[3 + a, 3 + b] -= r[a] * r[b]
        # [r]x in the lower left, -[r]x in the upper right
        gram[3, 1] -= rz
        gram[3, 2] += ry
        gram[4, 0] += rz
        gram[4, 2] -= rx
        gram[5, 0] -= ry
        gram[5, 1] += rx
        gram[1, 3] -= rz
        gram[2, 3] += ry
        gram[0, 4] += rz
        gram[2, 4] -= rx
        gram[0, 5] -= ry
        gram[1, 5] += rx
        total[0] += fx
        total[1] += fy
        total[2] += fz
        total[3] += ry * fz - rz * fy + (wrench[i, 3] if rigid else 0.0)
        total[4] += rz * fx - rx * fz + (wrench[i, 4] if rigid else 0.0)
        total[5] += rx * fy - ry * fx + (wrench[i, 5] if rigid else 0.0)
    # rigid: G G^T is positive definite (its force block is N I); point: it may be singular
    y = np.zeros(6)
    solve_psd_into(gram, total, y)
    for i in range(n):
        rx, ry, rz = offset[i, 0], offset[i, 1], offset[i, 2]
        lever = (ry * y[5] - rz * y[4], rz * y[3] - rx * y[5], rx * y[4] - ry * y[3])
        for a in range(3):
            out[i, a] = wrench[i, a] - (y[a] - lever[a])
            out[i, 3 + a] = wrench[i, 3 + a] - y[3 + a] if rigid else 0.0


#: Pivots of G G^T below this share of its largest diagonal are its null directions.
PIVOT_TOL = 1e-10


@njit(cache=True, inline="always")
def solve_psd_into(a, b, y):
    """y <- a solution of ``a y = b`` for a symmetric positive semi-definite ``a`` and a
    ``b`` in its range (``G G^T y = G w``: any solution gives the same ``G^T y``), by
    Cholesky with diagonal pivoting (LAPACK's ``pstrf``, written out: no LAPACK call to
    compile). The pivots below :data:`PIVOT_TOL` of the largest diagonal are the null
    directions, whose components of ``y`` are zero. ``a`` and ``b`` are overwritten."""
    n = a.shape[0]
    perm = np.arange(n)
    scale = 0.0
    for i in range(n):
        scale = max(scale, a[i, i])
    rank = n
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if a[i, i] > a[p, p]:
                p = i
        if a[p, p] <= PIVOT_TOL * scale:
            rank = k
            break
        if p != k:  # swap rows and columns k and p (a stays symmetric)
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
            for i in range(n):
                a[i, k], a[i, p] = a[i, p], a[i, k]
            b[k], b[p] = b[p], b[k]
            perm[k], perm[p] = perm[p], perm[k]
        d = math.sqrt(a[k, k])
        a[k, k] = d
        for i in range(k + 1, n):
            a[i, k] /= d
            a[k, i] = a[i, k]
        for j in range(k + 1, n):
            for i in range(j, n):
                a[i, j] -= a[i, k] * a[j, k]
                a[j, i] = a[i, j]
    for i in range(rank):  # L z = b, then L^T x = z, on the first ``rank`` pivots
        for j in range(i):
            b[i] -= a[i, j] * b[j]
        b[i] /= a[i, i]
    for i in range(rank - 1, -1, -1):
        for j in range(i + 1, rank):
            b[i] -= a[j, i] * b[j]
        b[i] /= a[i, i]
    y[:] = 0.0
    for i in range(rank):
        y[perm[i]] = b[i]


def resultant(wrench: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(..., 6) ``W = G w``: the welds' total force and torque about the payload's origin,
    from the wrenches (..., N, 6) about the grasp points and the offsets (..., N, 3)."""
    force = wrench[..., :3]
    torque = wrench[..., 3:] + np.cross(offset, force)
    return np.concatenate([force.sum(-2), torque.sum(-2)], -1)


def internal_wrench(wrench: np.ndarray, offset: np.ndarray, rigid: bool) -> np.ndarray:
    """(..., N, 6) :func:`internal_wrench_into` of weld wrenches (..., N, 6) and grasp
    offsets (..., N, 3), instant by instant."""
    rows = wrench.reshape(-1, *wrench.shape[-2:])
    levers = offset.reshape(-1, *offset.shape[-2:])
    out = np.empty(rows.shape)
    for k in range(len(rows)):
        internal_wrench_into(rows[k], levers[k], rigid, out[k])
    return out.reshape(wrench.shape)
