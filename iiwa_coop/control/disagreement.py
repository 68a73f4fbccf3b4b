"""The local disagreement sums of (7) and (9), over the messages each arm received.

Row i of ``sum_j a_ij (own_i - received_ij) + b_i (own_i - reference)`` uses only arm i's
own value and the messages addressed to it (``dst``), so the sums are as distributed as
the network that delivered them; the graph itself is :mod:`iiwa_coop.comms.topology`.
"""

from __future__ import annotations

import numpy as np

from iiwa_coop.jit import njit


def local_disagreement(
    own: np.ndarray,
    received: np.ndarray,
    dst: np.ndarray,
    leaders: np.ndarray,
    reference: np.ndarray,
) -> np.ndarray:
    """Row i: sum_j a_ij (own_i - received_ij) + b_i (own_i - reference), the form of (7), (9).

    ``received[p]`` is what message p's sender sent, as delivered to ``dst[p]``: (E, d).
    ``leaders`` is b, (N,) bool or 0/1 float. ``reference`` is (d,) or (N, d); a row with
    b_i = 0 never reads it, so non-leaders may hold NaN there. Each arm's row uses only its
    own value and the messages addressed to it. Cost O(E + N) per component.
    """
    own = np.asarray(own, dtype=float)
    dim = own.shape[1]
    dst, b = _message_args(dst, leaders, own.shape[0])
    received = np.asarray(received, dtype=float).reshape(dst.size, dim)
    reference = np.asarray(reference, dtype=float).reshape(-1, dim)
    out, degree = np.empty_like(own), np.empty(own.shape[0])
    if not in_degrees_into(dst, degree):
        raise _bad_dst(own.shape[0])
    disagreement_into(own, received, dst, degree, b, reference, out)
    return out


def local_disagreement_pair(
    own_a: np.ndarray,
    received_a: np.ndarray,
    reference_a: np.ndarray,
    own_b: np.ndarray,
    received_b: np.ndarray,
    reference_b: np.ndarray,
    dst: np.ndarray,
    leaders: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two :func:`local_disagreement` over the same messages, and ``own_weight``, in
    one pass: the controller's ``c`` (7) and ``e`` (9) of one period, bit for bit.

    ``own_*`` (N, d), ``received_*`` (E, d) and ``reference_*`` ((d,) or (N, d)) are float64
    arrays (not converted: this is the per-period path).
    Returns ``(disagreement_a, disagreement_b, own_weight)``.
    """
    n_arms = own_a.shape[0]
    dst, b = _message_args(dst, leaders, n_arms)
    out_a, out_b, weight = np.empty_like(own_a), np.empty_like(own_b), np.empty(n_arms)
    delivered = disagreement_pair_into(
        own_a,
        received_a,
        reference_a.reshape(-1, own_a.shape[1]),
        own_b,
        received_b,
        reference_b.reshape(-1, own_b.shape[1]),
        dst,
        b,
        out_a,
        out_b,
        weight,
    )
    if not delivered:
        raise _bad_dst(n_arms)
    return out_a, out_b, weight


def _message_args(dst: np.ndarray, leaders: np.ndarray, n_arms: int) -> tuple[np.ndarray, ...]:
    dst = np.asarray(dst, dtype=np.int64)
    leaders = np.asarray(leaders)
    b = leaders if leaders.dtype == np.bool_ else leaders.astype(np.float64)
    if b.shape != (n_arms,):
        raise ValueError(f"leaders has shape {b.shape}, expected ({n_arms},)")
    return dst, b


def _bad_dst(n_arms: int) -> ValueError:
    return ValueError(f"a message is addressed outside arms 0..{n_arms - 1}")


@njit(cache=True)
def in_degrees_into(dst, degree):
    """degree[i] = the number of messages addressed to arm i (sum_j a_ij); False if a
    message is addressed to no arm."""
    degree[:] = 0.0
    for p in range(dst.size):
        if not 0 <= dst[p] < degree.size:
            return False
        degree[dst[p]] += 1.0
    return True


@njit(cache=True)
def disagreement_into(own, received, dst, degree, b, reference, out):
    """out = degree * own - (sum of the messages received) + b (own - reference).

    The sums run over the messages in order, from 0, as ``np.bincount`` does."""
    n_arms, dim = own.shape
    out[:] = 0.0
    for p in range(dst.size):
        for k in range(dim):
            out[dst[p], k] += received[p, k]
    for i in range(n_arms):
        r = 0 if reference.shape[0] == 1 else i
        b_i = 1.0 * b[i]
        for k in range(dim):
            lead = b_i * (own[i, k] - reference[r, k]) if b_i != 0.0 else 0.0
            out[i, k] = degree[i] * own[i, k] - out[i, k] + lead


@njit(cache=True)
def disagreement_pair_into(own_a, rec_a, ref_a, own_b, rec_b, ref_b, dst, b, out_a, out_b, weight):
    """:func:`local_disagreement_pair` into ``out_a``, ``out_b``, ``weight``; references
    (1, d) or (N, d); False if a message is addressed to no arm (compiled: for callers
    inside a compiled kernel)."""
    if not in_degrees_into(dst, weight):
        return False
    disagreement_into(own_a, rec_a, dst, weight, b, ref_a, out_a)
    disagreement_into(own_b, rec_b, dst, weight, b, ref_b, out_b)
    for i in range(weight.size):
        weight[i] += 1.0 * b[i]
    return True
