"""iiwa_coop.jit's ``row_or_none``: a kernel argument that may be None, with its callee
compiled once for the argument's type."""

from __future__ import annotations

import numba
import numpy as np

from iiwa_coop.jit import row_or_none


def _leaf():
    @numba.njit
    def leaf(x, weight):
        if weight is None:
            return x.sum()
        return x.sum() + weight.sum()

    return leaf


def test_a_row_or_none_compiles_its_callee_once_for_the_arguments_type():
    leaf = _leaf()

    @numba.njit
    def total(x, weights):
        t = 0.0
        for i in range(x.shape[0]):
            t += leaf(x[i], row_or_none(weights, i))
        return t

    x, weights = np.arange(6.0).reshape(3, 2), np.full((3, 2), 0.5)
    assert total(x, weights) == 15.0 + 3.0
    assert len(leaf.signatures) == 1  # (x, a row): no None version
    assert total(x, None) == 15.0
    assert len(leaf.signatures) == 2
    assert row_or_none(weights, 1) is not None and row_or_none(None, 1) is None  # in Python


def test_a_test_is_none_compiles_its_callee_twice_where_the_argument_is_an_array():
    """Why ``row_or_none`` is there: numba prunes ``if weights is None`` only where the
    argument is None, so the call in the dead branch compiles a None version too."""
    leaf = _leaf()

    @numba.njit
    def total(x, weights):
        if weights is None:
            return leaf(x[0], None)
        return leaf(x[0], weights[0])

    assert total(np.ones((1, 2)), np.ones((1, 2))) == 4.0
    assert len(leaf.signatures) == 2
