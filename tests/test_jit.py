"""iiwa_coop.jit: ``Kernel``, code that only kernels call compiled without its Python
wrapper; ``row_or_none``, a kernel argument that may be None, with its callee
compiled once for the argument's type; ``borrowed``, views of a kernel's arrays without
reference counts (of a type numba counts no references of), and ``keep_alive``;
``borrowing``, a kernel whose arguments from Python arrive borrowed, compiled once for
Python's calls and kernels'."""

from __future__ import annotations

import importlib.util
import sys
from typing import NamedTuple

import numba
import numpy as np
from numba import types
from numba.core import event
from numba.extending import intrinsic

from iiwa_coop.jit import (
    BorrowedArray,
    BorrowingKernel,
    Kernel,
    borrowed,
    borrowing,
    is_compiled,
    keep_alive,
    njit,
    row_or_none,
)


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


@intrinsic
def _meminfo(typingctx, array):
    """The address of ``array``'s reference count (its meminfo), 0 for none."""

    def codegen(context, builder, sig, args):
        view = context.make_array(sig.args[0])(context, builder, value=args[0])
        return builder.ptrtoint(view.meminfo, context.get_value_type(types.intp))

    return types.intp(array), codegen


class _Pair(NamedTuple):
    a: np.ndarray
    b: np.ndarray


@numba.njit
def _write_through(tree):
    a, pair, nothing, count = borrowed(tree)
    a[0] = 1.0
    pair.b[1, 0] = 2.0
    counts = (_meminfo(tree[0]), _meminfo(a), _meminfo(pair.a), _meminfo(pair.b))
    return counts, nothing is None, count, pair.a.sum(), pair.b.shape, pair.b.strides


def test_a_borrowed_tree_views_the_same_memory_without_reference_counts():
    a, pair = np.zeros(2), _Pair(np.arange(3.0), np.zeros((4, 3))[::2])  # a strided view
    counts, nothing, count, total, shape, strides = _write_through((a, pair, None, 7))
    assert counts[0] != 0 and counts[1:] == (0, 0, 0)  # the argument is counted, its views not
    assert nothing and count == 7 and total == 3.0
    assert shape == pair.b.shape and strides == pair.b.strides
    assert a[0] == 1.0 and pair.b[1, 0] == 2.0 and pair.b.base[2, 0] == 2.0


@numba.njit
def _weighted(pair, n):
    """A callee that binds its arguments, with control flow that numba's pruning of
    reference counts leaves alone."""
    t = 0.0
    for i in range(n):
        if pair.a[i % pair.a.shape[0]] > 0.5:
            t += pair.b[i % pair.b.shape[0], 0]
        else:
            t -= 1.0
    return t


@numba.njit
def _passes(pair, n):
    return _weighted(pair, n)


@numba.njit
def _passes_borrowed(pair, n):
    return _weighted(borrowed(pair), n)


def test_a_callee_of_borrowed_arrays_counts_no_references():
    """``borrowed`` arrays are of a type (``BorrowedArray``) that numba counts no
    references of: its callee's code has none of the atomic adds and subtracts that the
    same callee of ordinary arrays has."""
    pair = _Pair(np.array([1.0, 0.0, 1.0]), np.ones((2, 2)))
    assert _passes(pair, 10) == _passes_borrowed(pair, 10) == 4.0
    plain, lent = _weighted.signatures
    assert isinstance(lent[0][0], BorrowedArray) and not isinstance(plain[0][0], BorrowedArray)
    counts = {}
    for sig in (plain, lent):
        code = _weighted.inspect_llvm(sig)
        counts[sig] = (code.count("call void @NRT_incref"), code.count("call void @NRT_decref"))
    assert sum(counts[plain]) > 0 and counts[lent] == (0, 0)  # numba 0.59 prunes the increfs


def _total(x):
    return x.sum()


def test_a_borrowing_kernel_compiles_once_for_python_and_for_kernels():
    """A kernel that Python calls and kernels call too has one signature, borrowed, for
    Python's arrays, a kernel's borrowed views and a kernel's own arrays, which the call
    passes as borrowed (the caller holds them; in a named tuple, which numba does not
    convert, borrowed first): numba compiles and optimizes its code once, where a kernel
    under ``njit`` would compile once more for borrowed arrays (and each compile
    optimizes the code of all its callees again)."""
    callee, total = borrowing(_weighted.py_func), borrowing(_total)

    @numba.njit
    def lends(pair, n):
        return callee(borrowed(pair), n)

    @numba.njit
    def owns(n):
        pair = _Pair(np.array([1.0, 0.0, 1.0]), np.ones((2, 2)))
        weighted = callee(borrowed(pair), n)
        keep_alive(pair)
        return weighted + total(np.ones(3))  # an array of its own, passed as it is

    pair = _Pair(np.array([1.0, 0.0, 1.0]), np.ones((2, 2)))
    assert callee(pair, 10) == lends(pair, 10) == owns(10) - 3.0 == 4.0
    assert total(np.ones(3)) == 3.0
    assert len(callee.signatures) == len(total.signatures) == 1
    plain = numba.njit(_weighted.py_func)
    assert plain(pair, 10) == numba.njit(lambda p, n: plain(borrowed(p), n))(pair, 10)
    assert len(plain.signatures) == 2


@numba.njit
def _held_until_kept(n):
    owned = (np.ones(n), np.ones((n, 2)))
    ones, twos = borrowed(owned)
    other = (np.full(n, 7.0), np.full((n, 2), 7.0))  # would take the memory of a freed owner
    twos *= 2.0
    total = ones.sum() + twos.sum()
    keep_alive(owned)
    return total, other[0][0]


def test_a_kernels_own_borrowed_arrays_hold_their_values_until_keep_alive():
    """numba lets go of a value after its last use: without ``keep_alive`` the owner of
    the views would be freed at ``borrowed``, and the next arrays of its sizes would be
    allocated in its memory."""
    for n in (1, 5, 64, 1000):
        assert _held_until_kept(n) == (5.0 * n, 7.0)


def test_the_kernels_use_numpys_error_model():
    """A float division by zero in a kernel is IEEE's inf, as in numpy, not an exception
    (the exception's exit would keep every array's reference count, see ``borrowed``)."""

    @njit
    def ratio(a, b):
        return a / b

    assert ratio(1.0, 0.0) == np.inf and np.isnan(ratio(0.0, 0.0))


def test_the_kernels_compile_no_c_callback():
    """numba's C callback of a kernel (``cfunc.`` in its code) is left out: nothing takes a
    kernel's address, and each costs a cold start about 15 ms. ``numba.njit`` compiles
    one."""

    def twice(a):
        return 2.0 * a

    kinds = (types.float64[::1],)
    for kernel in (njit(twice), borrowing(twice)):
        kernel.compile(kinds)
        code = kernel.inspect_llvm(kernel.signatures[0])
        assert "define" in code and "cfunc." not in code
    plain = numba.njit(twice)
    plain.compile(kinds)
    assert "cfunc." in plain.inspect_llvm(plain.signatures[0])


def _lends(pair, n, weight):
    """What a kernel sees of its arguments: their reference counts (0: none), the callee's
    total, plus ``weight[0]`` where it is given (``weight[0]`` does not type for None, so
    the branch must be pruned), and the strides of ``pair.b``, after a write to it."""
    counts = (_meminfo(pair.a), _meminfo(pair.b))
    pair.b[1, 0] = 2.0
    if weight is None:
        return counts, _weighted(pair, n), pair.b.strides
    return counts, _weighted(pair, n) + weight[0], pair.b.strides


def test_a_borrowing_kernel_takes_pythons_arrays_without_reference_counts():
    """Its arguments are Python's arrays, typed borrowed: the same memory (a strided view
    too), no count in the kernel's code, none taken of Python's objects, and a branch on
    an argument's None pruned, as for any argument; the same function under ``njit``
    counts its arrays."""
    kernel, plain = borrowing(_lends), njit(_lends)
    pair = _Pair(np.array([1.0, 0.0, 1.0]), np.zeros((4, 2))[::2])  # b: every other row
    held = sys.getrefcount(pair.a), sys.getrefcount(pair.b)
    counts, total, strides = kernel(pair, 10, None)
    assert counts == (0, 0) and total == 3 * 2.0 - 3.0  # b[1, 0] at i = 3, 5, 9; a 0 at 1, 4, 7
    assert strides == pair.b.strides and pair.b.base[2, 0] == 2.0
    assert (sys.getrefcount(pair.a), sys.getrefcount(pair.b)) == held
    assert kernel(pair, 10, np.array([0.5]))[1] == total + 0.5
    assert plain(pair, 10, None)[1] == total and plain(pair, 10, None)[0] != (0, 0)
    assert len(kernel.signatures) == 2
    for sig in kernel.signatures:
        assert isinstance(sig[0][0], BorrowedArray)
        assert "@NRT_incref" not in kernel.inspect_llvm(sig).replace("declare void @NRT_i", "")
    assert "call void @NRT_incref" in plain.inspect_llvm(plain.signatures[0])


@borrowing(cache=True)
def _cached_sum(pair):
    return pair.a.sum() + pair.b.sum()


def test_a_borrowing_kernels_code_is_cached_and_loaded_for_pythons_types():
    """Compiled with the cache on, its borrowed signature is in numba's index, found by
    ``is_compiled`` for Python's values; a fresh dispatcher of the same function loads it
    from there and runs it without compiling."""
    pair = _Pair(np.ones(3), np.ones((2, 2)))
    assert _cached_sum(pair) == 7.0
    fresh = BorrowingKernel(_cached_sum.py_func, targetoptions=_cached_sum.targetoptions)
    fresh.enable_caching()
    assert is_compiled(fresh, (pair,))
    assert not is_compiled(fresh, (_Pair(np.ones(3, dtype=np.int8), np.ones((2, 2))),))
    assert fresh(pair) == 7.0 and sum(fresh._cache_hits.values()) == 1
    assert not fresh._cache_misses


WRAPPER = "@_ZN7cpython"  # the name numba gives a kernel's Python wrapper


def _compiles(run):
    """``run()`` and the kernels (``Kernel``) numba compiled meanwhile, by name."""
    with event.install_recorder("numba:compile") as recorded:
        result = run()
    kernels = [ev.data["dispatcher"] for _, ev in recorded.buffer if ev.is_start]
    return result, [kernel.py_func.__name__ for kernel in kernels if isinstance(kernel, Kernel)]


def test_code_that_only_kernels_call_has_no_python_wrapper_until_python_calls_it():
    """A kernel that a caller's typing compiles has no wrapper for Python in its code
    (numba's ``cpython`` function, which ``numba.njit`` compiles in every kernel); a call
    from Python then compiles it again with the wrapper, and gets what the caller got, an
    array too."""

    def tripled(a):
        return 3.0 * a

    callee = njit(tripled)
    caller = njit(lambda a: callee(a).sum() + 1.0)
    x = np.array([1.0, 2.0])
    assert _compiles(lambda: caller(x)) == (10.0, ["<lambda>", "tripled"])
    (sig,) = callee.signatures
    assert "define" in callee.inspect_llvm(sig) and WRAPPER not in callee.inspect_llvm(sig)
    tripled_x, compiled = _compiles(lambda: callee(x))
    assert tripled_x.tolist() == [3.0, 6.0] and compiled == ["tripled"]
    assert WRAPPER in callee.inspect_llvm(sig) and callee.signatures == [sig]
    assert callee(np.array([2.0])).tolist() == [6.0]  # Python's signature first: as numba's
    plain = numba.njit(tripled)
    plain(x)
    assert WRAPPER in plain.inspect_llvm(plain.signatures[0])


def _indexes(folder):
    """The kinds of numba's index files in ``folder``: ``nbi`` (Python's code),
    ``callers.nbi``."""
    return sorted(path.name.split(".py", 1)[1].split(".", 1)[1] for path in folder.rglob("*.nbi"))


CACHED_CALLEE = """
def scaled_sum(a):
    return 5.0 * a.sum()
"""


def test_code_compiled_for_callers_is_cached_apart_from_the_code_for_python(tmp_path, monkeypatch):
    """numba's cache files a kernel's code for callers under keys of its own: a Python call
    in a later process never loads it (it would call a wrapper that is not there), it
    compiles and caches the code for Python, which a later caller loads in turn, compiling
    nothing."""
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "cache"))
    source = tmp_path / "cached_callee.py"
    source.write_text(CACHED_CALLEE)
    spec = importlib.util.spec_from_file_location("cached_callee", source)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    x = np.array([1.0, 2.0])

    def fresh():  # a later process's dispatcher: nothing compiled, the same cache
        return njit(cache=True)(module.scaled_sum)

    first = fresh()
    assert _compiles(lambda: njit(lambda a: first(a) - 1.0)(x)) == (
        14.0,
        ["<lambda>", "scaled_sum"],
    )
    assert list(first._cache_misses.values()) == [1] and not is_compiled(fresh(), (x,))
    assert _indexes(tmp_path / "cache") == ["callers.nbi"]  # files of their own
    second = fresh()
    assert _compiles(lambda: second(x)) == (15.0, ["scaled_sum"])  # compiled for Python
    assert list(second._cache_misses.values()) == [1] and is_compiled(fresh(), (x,))
    assert _indexes(tmp_path / "cache") == ["callers.nbi", "nbi"]
    third = fresh()
    assert _compiles(lambda: njit(lambda a: third(a) + 1.0)(x)) == (16.0, ["<lambda>"])
    assert isinstance(third, Kernel) and third(x) == 15.0
