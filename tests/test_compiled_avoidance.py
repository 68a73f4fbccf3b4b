"""The compiled run loop (iiwa_coop.run.compiled) against the reference loop with
``controller.avoidance``: the damper rows sensed in the loop, on a kernel specialization of
its own (so in the slow tier, and in a file of its own, which pytest-xdist's ``loadfile``
gives a worker of its own). The shipped crowded8 in both modes, with every fault and a
rigid grasp; the same periods to the bit. Then that no kernel compiled both for borrowed
and for ordinary arrays."""

from __future__ import annotations

import gc

import pytest
from numba import types
from numba.core.registry import CPUDispatcher

from iiwa_coop.jit import BorrowedArray
from iiwa_coop.run.sim import simulate
from tests.test_compiled_loop import EVERY_FAULT_IN_1_S, _assert_same, _compiled_run, _scenario

AVOIDANCE_CASES = {
    "crowded8 kinematic": ("crowded8", ["duration=3.0"], 0),
    "crowded8 physics": ("crowded8", ["mode=physics", "duration=0.6"], 0),
    "crowded8, every fault, rigid grasp": (
        "crowded8",
        ["duration=1.0", EVERY_FAULT_IN_1_S.replace("[4, 9]", "[4, 5]"), "payload.grasp=rigid"],
        0,
    ),
    "clearance200's settings, seed 7": (
        "circle10",
        [
            "mode=kinematic",
            "duration=2.0",
            "seed=7",
            "arms.initial_joints.reachable=true",
            "controller.redundancy=centring",
            "controller.infeasible=least_squares",
            "controller.avoidance={type: damper, safety_m: 0.012}",
        ],
        250,
    ),
}
"""Each case's scenario, overrides, and the periods it hands back to Python (least squares
reads each verdict in its next period: 250 of 2000, as measured)."""


@pytest.mark.slow  # the damper rows' kernel specialization
@pytest.mark.parametrize(
    ("name", "overrides", "handed_back"), AVOIDANCE_CASES.values(), ids=AVOIDANCE_CASES.keys()
)
def test_avoidance_runs_the_same_in_both_loops(name, overrides, handed_back):
    """``controller.avoidance``: the damper rows sensed through MuJoCo's C API (the payload
    fitted to the flanges in kinematic mode, simulated in physics), their multipliers
    carried with their pairs, the unsure arms decided with their rows after the chunk
    (crowded8 kinematic: arm 3's link 5 within 12 mm of arm 4's link 3 from 2.6 s), or
    handed back and decided with them in Python (least squares, with centring and the
    reachable start: sweeps/clearance200.yaml's settings), and the rows' series, as the
    reference loop does them."""
    s = _scenario(name, *overrides)
    rollout, periods_compiled = _compiled_run(s)
    assert periods_compiled == rollout.control_steps - 1 - handed_back
    assert rollout.series["avoidance_rows"].any()
    _assert_same(simulate(s, loop="reference"), rollout)


def _kernels_compiled_both_ways() -> list[str]:
    """The project's kernels that this process compiled both for borrowed arrays
    (:class:`iiwa_coop.jit.BorrowedArray`) and for ordinary ones."""

    def lends(kind) -> bool:
        if isinstance(kind, BorrowedArray):
            return True
        return isinstance(kind, types.BaseTuple) and any(lends(t) for t in kind.types)

    both = []
    # by type(): isinstance() of a weak proxy whose object is gone raises ReferenceError
    for kernel in (k for k in gc.get_objects() if issubclass(type(k), CPUDispatcher)):
        name = f"{kernel.py_func.__module__}.{kernel.py_func.__qualname__}"
        kinds = {any(lends(t) for t in sig) for sig in kernel.signatures}
        if name.startswith("iiwa_coop.") and kinds == {True, False}:
            both.append(name)
    return sorted(both)


@pytest.mark.slow  # the pose task's and the pinv foil's specializations
def test_no_kernel_compiles_for_both_borrowed_and_ordinary_arrays():
    """Each compile of a kernel optimizes the code of all its callees again, so a kernel
    that both Python and a borrowing kernel call is itself one
    (``iiwa_coop.jit.borrowing``): it compiles for borrowed arrays only. Checked after
    this file's runs (avoidance, every fault, least squares, both modes) and the position
    and pose tasks, ``rnn`` and ``pinv``, each in both loops. numba sees a callee's
    types only where it compiles the caller: a caller loaded from its cache brings its
    callees' code along, so the check bites with an empty cache (CI's first run), and a
    warm one, or one that another worker fills, finds less."""
    cases = [
        ("circle10", "mode=physics"), ("circle10_pose",), ("circle10", "controller.method=pinv")
    ]  # fmt: skip
    for name, *overrides in cases:
        s = _scenario(name, "duration=0.1", *overrides)
        assert simulate(s, loop="reference").status == "completed"
        assert _compiled_run(s)[0].status == "completed"
    assert _kernels_compiled_both_ways() == []
