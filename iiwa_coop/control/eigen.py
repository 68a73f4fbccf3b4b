"""The symmetric eigensolver of the projection network's pieces (:mod:`iiwa_coop.control.rnn`):
cyclic Jacobi on the small ``K = J_F J_F^T`` (n x n, n the task dimension), cold
(:func:`sym_eig`) or warm-started from the previous piece's eigenvectors
(:func:`sym_eig_warm`, the network's), and the Gram matrix it is given
(:func:`free_gram_into`). Compiled (numba, ``fastmath`` off), deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from iiwa_coop.jit import borrowing, njit

_TINY_ANGLE_THETA = 134217728.0  # 2^27
_SMALL_ANGLE_THETA = 1e4  # series for the rotation of nearly diagonal 2 x 2 blocks
_ULP_SQUARED = 2.0**-104  # warm Jacobi's stop: sum_{p<q} a_pq^2 <= this * sum_p a_pp^2


@njit(cache=True, inline="always")
def _jacobi_rotate(a: np.ndarray, v: np.ndarray, p: int, q: int, series: bool = False) -> None:
    """One Jacobi rotation of the symmetric ``a`` (n, n) that zeroes ``a[p, q]`` (nonzero),
    accumulated into the eigenvector columns ``v`` (Rutishauser's form, ``theta = (a_qq -
    a_pp) / (2 a_pq)``, ``t = tan``).

    For ``|theta| > 2^27`` (the last sweeps' tiny angles) ``theta^2 + 1`` rounds to
    ``theta^2`` and ``t^2 + 1`` to 1, so ``t = 1 / (2 theta)``, ``cos = 1`` give the closed
    form's bits without its two square roots. With ``series`` (the warm-started sweeps,
    whose blocks are nearly diagonal), for ``|theta| > 1e4`` the closed forms are replaced
    by their series in ``x = 1 / (2 theta)`` (``|x| < 5e-5``): ``t = x - x^3``, ``sin = t
    (1 - t^2 / 2)``, ``sin / (1 + cos) = t (1/2 - t^2 / 8)``, whose next terms are below
    1e-17 relative: the same rotation to round-off, without square roots or divisions."""
    n = a.shape[0]
    app, aqq, apq = a[p, p], a[q, q], a[p, q]
    theta = (aqq - app) / (2.0 * apq)
    t: float
    sin_t: float
    tau: float
    if abs(theta) > _TINY_ANGLE_THETA:
        t = 0.5 / theta
        sin_t, tau = t, 0.5 * t
    elif series and abs(theta) > _SMALL_ANGLE_THETA:
        x = 0.5 / theta
        t = x * (1.0 - x * x)
        t2 = t * t
        sin_t = t * (1.0 - 0.5 * t2)
        tau = t * (0.5 - 0.125 * t2)
    else:
        t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
        if theta < 0.0:
            t = -t
        cos_t = 1.0 / math.sqrt(t * t + 1.0)
        sin_t = t * cos_t
        tau = sin_t / (1.0 + cos_t)
    a[p, p] = app - t * apq
    a[q, q] = aqq + t * apq
    a[p, q] = 0.0
    a[q, p] = 0.0
    for r in range(n):
        if r != p and r != q:
            g, h = a[r, p], a[r, q]
            a[r, p] = g - sin_t * (h + g * tau)
            a[p, r] = a[r, p]
            a[r, q] = h + sin_t * (g - h * tau)
            a[q, r] = a[r, q]
    for r in range(n):
        g, h = v[r, p], v[r, q]
        v[r, p] = g - sin_t * (h + g * tau)
        v[r, q] = h + sin_t * (g - h * tau)


@borrowing(cache=True)
def sym_eig(a: np.ndarray, v: np.ndarray) -> None:
    """Cyclic Jacobi on the symmetric ``a`` (overwritten: its diagonal ends as the
    eigenvalues); ``v`` receives the orthonormal eigenvectors as columns."""
    n = a.shape[0]
    for r in range(n):
        for col in range(n):
            v[r, col] = 1.0 if r == col else 0.0
    for sweep in range(64):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if off == 0.0:
            return
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                app, aqq = a[p, p], a[q, q]
                small = 100.0 * abs(apq)
                if sweep > 3 and abs(app) + small == abs(app) and abs(aqq) + small == abs(aqq):
                    a[p, q] = 0.0
                    a[q, p] = 0.0
                    continue
                _jacobi_rotate(a, v, p, q)


@njit(cache=True, inline="always")
def sym_eig_warm(jac, mode, basis, jtb, a, v):
    """The eigenproblem of ``K = J_F J_F^T`` (the columns of ``jac`` (n, m) whose ``mode``
    is 0, free) started from the orthonormal ``basis`` (n, n), the previous piece's
    eigenvectors (updated to this piece's on return): cyclic Jacobi on ``B^T K B``, formed
    as ``(J_F^T B)^T (J_F^T B)`` in the scratch ``jtb`` (m, n), which is nearly diagonal
    when K moved little. It stops once the upper off-diagonal entries' norm is below one
    ulp of the diagonal's (squared: ``2^-104`` of it), round-off for the eigenvalues and,
    for the eigenvectors, round-off over the gaps. ``a`` (n, n) ends with the eigenvalues
    on its diagonal, ``v = basis`` the eigenvectors. The start is ``basis`` made
    orthonormal again (:func:`orthonormalized_into`): each call's rotations keep it so to
    round-off, which would add up from piece to piece like a random walk, and a wound-up
    ``lam`` (1e4 and more on an infeasible QP) turns a drift of 1e-14 into errors in
    ``w = J^T lam`` beyond the network's switching band (``rnn.SWITCH_BAND_W``, 1e-10).
    The network's eigensolver on both tasks: a cold start costs about twice the sweeps."""
    n, n_joints = jac.shape
    orthonormalized_into(basis, a, v)
    for j in range(n_joints):
        if mode[j] == 0:
            for c in range(n):
                acc = 0.0
                for k in range(n):
                    acc += jac[k, j] * v[k, c]
                jtb[j, c] = acc
    for r in range(n):
        for c in range(r, n):
            acc = 0.0
            for j in range(n_joints):
                if mode[j] == 0:
                    acc += jtb[j, r] * jtb[j, c]
            a[r, c] = acc
            a[c, r] = acc
    for _ in range(64):
        off, diag = 0.0, 0.0
        for p in range(n):
            diag += a[p, p] * a[p, p]
            for q in range(p + 1, n):
                off += a[p, q] * a[p, q]
        if off <= _ULP_SQUARED * diag:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                _jacobi_rotate(a, v, p, q, True)
    for r in range(n):
        for c in range(n):
            basis[r, c] = v[r, c]


@njit(cache=True)
def orthonormalized_into(basis, gram, out):
    """``out = basis (3 I - basis^T basis) / 2``, one Newton-Schulz step towards the nearest
    orthonormal matrix: a basis off by ``e`` (``|B^T B - I|``) comes out off by about
    ``e^2``, so one whose columns are orthonormal to round-off stays so. ``gram`` (n, n)
    is scratch (it ends as ``B^T B``)."""
    n = basis.shape[0]
    for r in range(n):
        for c in range(n):
            acc = 0.0
            for k in range(n):
                acc += basis[k, r] * basis[k, c]
            gram[r, c] = acc
    for r in range(n):
        for c in range(n):
            acc = 1.5 * basis[r, c]
            for k in range(n):
                acc -= 0.5 * basis[r, k] * gram[k, c]
            out[r, c] = acc


@njit(cache=True)
def free_gram_into(jac, mode, out):
    """``out`` (n, n) = ``J_F J_F^T``, the columns of ``jac`` (n, m) whose ``mode`` is 0."""
    n_task, n_joints = jac.shape
    for r in range(n_task):
        for c in range(n_task):
            out[r, c] = 0.0
    for j in range(n_joints):
        if mode[j] == 0:
            for r in range(n_task):
                for c in range(n_task):
                    out[r, c] += jac[r, j] * jac[c, j]
