"""numba's ``njit``, with the compile cache that importing :mod:`iiwa_coop` chose, numpy's
error model and no Python wrapper for code that only other kernels call (:class:`Kernel`),
whether a kernel's code is compiled or cached (:func:`is_compiled`),
:func:`row_or_none`, for an argument that may be None, :func:`borrowed`, views of a
kernel's arrays without their reference counts (:class:`BorrowedArray`),
:func:`borrowing`, a kernel whose arrays from Python arrive borrowed, and :func:`row1` and
:func:`row2`, a row copied entry by entry.

Every kernel asks for ``cache=True``; where no folder can hold numba's cache
(``IIWA_COOP_NUMBA_CACHE=off``), the kernels compile without one instead of raising.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
from llvmlite import ir
from numba import types
from numba.core import caching, cgutils, sigutils
from numba.core.compiler_lock import global_compiler_lock
from numba.core.datamodel.models import StructModel
from numba.core.registry import CPUDispatcher
from numba.extending import NativeValue, intrinsic, lower_cast, overload, register_model, unbox

CACHE_ON = os.environ.get("IIWA_COOP_NUMBA_CACHE") != "off"
_Tree = TypeVar("_Tree")


def njit(*args: Any, **options: Any) -> Any:
    """``numba.njit`` as a :class:`Kernel`, with ``cache`` off where the cache has no
    folder, and numpy's error model: a division by zero gives what numpy gives (inf or nan
    for floats) instead of raising. A kernel whose division may raise carries an exit that
    releases every array it holds, and numba then keeps the reference counting of all of
    them (see :func:`borrowed`). A non-finite result is caught where the loops check their
    commands and states. No C callback is compiled for a kernel (``no_cfunc_wrapper``):
    nothing takes a kernel's address, and each cost a cold start about 15 ms."""
    return _dispatcher(Kernel, args, options)


def borrowing(*args: Any, **options: Any) -> Any:
    """:func:`njit` for a kernel that Python calls with arrays (in tuples and named tuples
    too): it compiles for their :func:`borrowed` types, so that its arguments themselves
    carry no reference counts (:class:`BorrowingKernel`)."""
    return _dispatcher(BorrowingKernel, args, options)


def _dispatcher(kind: type[CPUDispatcher], args: tuple, options: dict) -> Any:
    """A ``kind`` of each function in ``args``, or the decorator that makes one."""
    cache = options.pop("cache", False) and CACHE_ON
    target_options = {
        "nopython": True, "boundscheck": None, "error_model": "numpy", "no_cfunc_wrapper": True,
        **options,
    }  # fmt: skip

    def kernel(function: Callable) -> CPUDispatcher:
        dispatcher = kind(function, targetoptions=target_options)
        if cache:
            dispatcher.enable_caching()
        return dispatcher

    return kernel(*args) if args else kernel


class _KernelCache(caching.FunctionCache):
    """numba's cache of a kernel's code, with the code compiled for other kernels alone
    (:class:`Kernel`) in files of its own (``<kernel>.callers.nbi`` and its data): a call
    from Python never loads it, and processes that save the two at once never write one
    index (numba numbers a kernel's entries from the index each process read last)."""

    def __init__(self, py_func: Any) -> None:
        super().__init__(py_func)
        self._files_for_python = self._cache_file
        self._files_for_callers = caching.IndexDataCacheFile(
            cache_path=self._cache_path,
            filename_base=f"{self._impl.filename_base}.callers",
            source_stamp=self._impl.locator.get_source_stamp(),
        )

    def for_callers(self, on: bool) -> None:
        """Read and write the callers' files (``on``) or Python's."""
        self._cache_file = self._files_for_callers if on else self._files_for_python


class Kernel(CPUDispatcher):
    """numba's dispatcher (:func:`njit`'s), but a signature that another kernel's typing
    asks for compiles without the wrapper that converts Python's objects into the kernel's
    arguments and its result back (numba's "cpython wrapper"). Most kernels are called by
    kernels alone, and their wrappers were about a twentieth of a cold start's compile.

    Code compiled for callers never goes into the table that Python's calls look up, whose
    entry would call a wrapper that is not there, nor into the cache's files for Python
    (:class:`_KernelCache`). A call from Python of such a signature compiles it again, as
    numba would have (a wrapper added to the same code read a null environment for its
    arrays' types): kernels that Python calls are under :func:`borrowing`, which keeps
    numba's wrappers."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._typing_callers = 0
        self._adding_for_callers = False
        self._callers_only: set[tuple] = set()

    def enable_caching(self) -> None:
        self._cache = _KernelCache(self.py_func)

    def get_call_template(self, args: Any, kws: Any) -> Any:
        """numba's call template, for a caller's typing: its compiles are for callers."""
        self._typing_callers += 1
        try:
            return super().get_call_template(args, kws)
        finally:
            self._typing_callers -= 1

    def compile(self, sig: Any) -> Any:
        """numba's compile, for Python or, within a caller's typing, for callers. Under
        numba's compile lock, which the caller's typing holds: a Python call from another
        thread waits until that typing is done."""
        kinds = tuple(sigutils.normalize_signature(sig)[0])
        with global_compiler_lock:
            if not self._typing_callers:
                if kinds in self._callers_only:  # a Python call: compiled again, wrapped
                    self._callers_only.discard(kinds)
                    del self.overloads[kinds]
                return super().compile(sig)
            if kinds not in self.overloads and not self._loaded_for_python(kinds):
                self._compile_for_callers(sig)
            return cast(Any, self.overloads[kinds]).entry_point

    def _loaded_for_python(self, kinds: tuple) -> bool:
        """Whether numba's cache had the code compiled for Python, which callers link as
        well (a cached kernel costs no compile, whoever calls it)."""
        cres = self._cache.load_overload(kinds, self.targetctx)
        if cres is None:
            return False
        self.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
        super().add_overload(cres)
        return True

    def _compile_for_callers(self, sig: Any) -> None:
        """numba's compile (or its cache's code) of ``sig`` without the Python wrapper."""
        compiler = cast(Any, self)._compiler
        options = compiler.targetoptions
        compiler.targetoptions = {**options, "no_cpython_wrapper": True}
        self._set_for_callers(True)
        try:
            super().compile(sig)
        finally:
            compiler.targetoptions = options
            self._set_for_callers(False)

    def _set_for_callers(self, on: bool) -> None:
        """Whether the overload being added, and the cache's files, are for callers alone."""
        self._adding_for_callers = on
        if isinstance(self._cache, _KernelCache):
            self._cache.for_callers(on)

    def add_overload(self, cres: Any) -> None:
        if not self._adding_for_callers:
            super().add_overload(cres)
            return
        kinds = tuple(cres.signature.args)
        self.overloads[kinds] = cres  # the callers' typing reads it; Python's table does not
        self._callers_only.add(kinds)


class BorrowingKernel(CPUDispatcher):
    """A kernel whose arrays arrive borrowed (:func:`borrowing`): numba's dispatcher,
    which compiles each call's argument types with :class:`BorrowedArray` for their
    arrays and files the code under the types Python's values have.

    - Its arguments are views that the caller holds for the call, as :func:`borrowed` of
      them in the kernel would be, but they stay arguments: numba prunes a branch on
      ``x is None`` only where ``x`` is an argument (a kernel that borrowed its arguments
      into new names had to call an inner kernel, whose code numba then optimized and
      compiled a second time in the outer one's).
    - A kernel's call passes its arrays, borrowed or its own, as borrowed too (the same
      value), so one compile serves Python and every kernel that calls it. numba does not
      convert named tuples: a kernel borrows a named tuple of its own arrays first. A kernel under
      :func:`njit` that both call compiles once more for borrowed arrays, and each compile
      optimizes the code of all its callees again.
    - Never return an argument, or a view of one, to Python: it is not the kernel's."""

    def compile(self, sig: Any) -> Any:
        kinds, return_kind = sigutils.normalize_signature(sig)
        lent = tuple(_with_arrays(kind, _as_borrowed) for kind in kinds)
        entry = super().compile(lent if return_kind is None else return_kind(*lent))
        dispatch = cast(Any, self)._insert  # numba's C dispatcher's table of types
        dispatch([kind._code for kind in kinds], entry, False)  # filed under Python's types
        return entry


def is_compiled(kernel: Any, args: tuple) -> bool:
    """Whether ``kernel``'s code for the types of ``args`` is compiled in this process or
    in numba's on-disk cache (so that a call costs no compile); False where the cache
    cannot say."""
    kinds = tuple(numba.typeof(arg) for arg in args)
    if isinstance(kernel, BorrowingKernel):
        kinds = tuple(_with_arrays(kind, _as_borrowed) for kind in kinds)
    if kinds in kernel.overloads and kinds not in getattr(kernel, "_callers_only", ()):
        return True
    try:
        cache = kernel._cache
        key = cache._index_key(kinds, kernel.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except (AttributeError, OSError, ValueError, EOFError):
        return False


def row_or_none(array: Any, i: int) -> Any:
    """``array[i]``, or None where ``array`` is None. In a kernel numba chooses between the
    two by the argument's type. A test ``if array is None`` in the kernel would not do:
    numba prunes its branch only where the argument is None, so with an array both branches
    are compiled, and a call in each compiles its callee twice."""
    return None if array is None else array[i]


@overload(row_or_none)
def _row_or_none(array, i):  # numba compares the names, unannotated, with the lambdas'
    if isinstance(array, types.NoneType):
        return lambda array, i: None
    return lambda array, i: array[i]


class BorrowedArray(types.Array):
    """numba's type of an array that :func:`borrowed` made: an ordinary array whose
    meminfo (its reference count) is a plain null pointer, so that numba emits no
    reference counting for it at all, wherever it is passed or bound. Its views and
    slices are ordinary arrays, with a null meminfo (their counting is a call that finds
    no count)."""

    def __init__(self, dtype: Any, ndim: int, layout: Any, readonly: bool = False,
                 aligned: bool = True) -> None:  # fmt: skip
        name = f"borrowed {types.Array(dtype, ndim, layout, readonly, aligned=aligned)}"
        super().__init__(dtype, ndim, layout, readonly=readonly, name=name, aligned=aligned)


@register_model(BorrowedArray)
class _BorrowedArrayModel(StructModel):
    """numba's array layout (``ArrayModel``'s members), with the meminfo a plain
    pointer: the same machine type, without the reference count."""

    def __init__(self, dmm: Any, fe_type: Any) -> None:
        members = [
            ("meminfo", types.voidptr),
            ("parent", types.pyobject),
            ("nitems", types.intp),
            ("itemsize", types.intp),
            ("data", types.CPointer(fe_type.dtype)),
            ("shape", types.UniTuple(types.intp, fe_type.ndim)),
            ("strides", types.UniTuple(types.intp, fe_type.ndim)),
        ]
        super().__init__(dmm, fe_type, members)


@lower_cast(BorrowedArray, types.Array)
@lower_cast(types.Array, BorrowedArray)
def _same_array(context: Any, builder: Any, from_kind: Any, to_kind: Any, value: Any) -> Any:
    """A borrowed array as an ordinary one (where numba unifies the two: its meminfo is
    null, or its owner's), or an ordinary one as borrowed (a kernel's array that it
    passes to a :class:`BorrowingKernel`, counted by the caller): the same value."""
    return value


@unbox(BorrowedArray)
def _unbox_borrowed(kind: Any, obj: Any, c: Any) -> NativeValue:
    """A numpy array from Python as a :class:`BorrowedArray`: numba's own unboxing, but
    with numba's adaptor for arrays without a meminfo (the caller holds the array)."""
    view = c.context.make_array(kind)(c.context, c.builder)
    adapt = cgutils.get_or_insert_function(
        c.builder.module, ir.FunctionType(ir.IntType(32), [c.pyapi.pyobj, c.pyapi.voidptr]),
        "numba_adapt_ndarray",
    )  # fmt: skip
    code = c.builder.call(adapt, (obj, c.builder.bitcast(view._getpointer(), c.pyapi.voidptr)))
    itemsize = view.itemsize.type(numba.np.numpy_support.as_dtype(kind.dtype).itemsize)
    failed = c.builder.or_(
        cgutils.is_not_null(c.builder, code), c.builder.icmp_unsigned("!=", view.itemsize, itemsize)
    )
    with c.builder.if_then(failed, likely=False):
        c.pyapi.err_set_string("PyExc_TypeError", "not an array of the kernel's type")
    return NativeValue(c.builder.load(view._getpointer()), is_error=failed)


def _borrowed(typingctx: Any, tree: Any) -> Any:
    """``tree`` (an array, a tuple or named tuple of them, nested, or anything else) with
    each array replaced by a view of the same memory that carries no reference count, of
    type :class:`BorrowedArray`.

    numba counts the references of every array it passes: an atomic add when a function
    binds an array argument or a tuple's member, an atomic subtract when it lets go of it.
    Its pruning pass removes such pairs only in small control flow, so a kernel of loops
    and branches pays two atomic operations an array a call: about half of the network's
    period (16) did (docs/performance.md). A borrowed array costs none. It is valid while
    the arrays it views are alive: take it of a kernel's arguments, or of arrays that the
    kernel holds until it returns, and never return it or store it beyond the call (an
    array the kernel made itself: until :func:`keep_alive` of it)."""
    return _with_arrays(tree, _as_borrowed)(tree), lambda context, builder, sig, args: _borrow(
        context, builder, sig.args[0], sig.return_type, args[0]
    )


borrowed: Callable[[_Tree], _Tree] = cast(Any, intrinsic(_borrowed))


def _with_arrays(kind: Any, array_kind: Callable[[Any], Any]) -> Any:
    """``kind`` with each array type, in tuples and named tuples too, ``array_kind`` of it."""
    if isinstance(kind, types.Array):
        return array_kind(kind)
    if isinstance(kind, types.NamedUniTuple):
        member = _with_arrays(kind.dtype, array_kind)
        return types.NamedUniTuple(member, kind.count, kind.instance_class)
    if isinstance(kind, types.NamedTuple):
        members = [_with_arrays(t, array_kind) for t in kind.types]
        return types.NamedTuple(members, kind.instance_class)
    if isinstance(kind, types.UniTuple):
        return types.UniTuple(_with_arrays(kind.dtype, array_kind), kind.count)
    if isinstance(kind, types.Tuple):
        return types.Tuple([_with_arrays(t, array_kind) for t in kind.types])
    return kind


def _as_borrowed(kind: Any) -> BorrowedArray:
    return BorrowedArray(kind.dtype, kind.ndim, kind.layout, not kind.mutable, kind.aligned)


def _borrow(context: Any, builder: Any, kind: Any, out_kind: Any, value: Any) -> Any:
    """The value of ``kind`` as ``out_kind`` (borrowed arrays): each array's fields
    but its meminfo and parent, which are null."""
    if isinstance(kind, types.Array):
        source = context.make_array(kind)(context, builder, value=value)
        view = context.make_array(out_kind)(context, builder)
        for field in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(view, field, getattr(source, field))
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()
    if isinstance(kind, types.BaseTuple):
        out = cgutils.get_null_value(context.get_value_type(out_kind))
        pairs = zip(cast(Any, kind).types, cast(Any, out_kind).types, strict=True)
        for i, (member, out_member) in enumerate(pairs):
            part = _borrow(context, builder, member, out_member, builder.extract_value(value, i))
            out = builder.insert_value(out, part, i)
        return out
    context.nrt.incref(builder, kind, value)  # the caller releases what an intrinsic returns
    return value


def _keep_alive(typingctx: Any, tree: Any) -> Any:
    """Nothing; a use of ``tree``, so that numba, which lets go of a value after its last
    use, holds it until here (the arrays of a :func:`borrowed` view that a kernel made)."""
    return types.none(tree), lambda context, builder, sig, args: None


keep_alive: Callable[[Any], None] = cast(Any, intrinsic(_keep_alive))


@njit(inline="always")
def row1(dest, row, src):
    """``dest[row] = src`` for a 1-D ``src``, entry by entry. A copy into a slice or a row
    (``a[k] = b``, ``a[:] = b``) compiles numba's shape error with its formatted message:
    1.5 to 5 s the first time a process needs it (CONTRIBUTING.md)."""
    for i in range(src.shape[0]):
        dest[row, i] = src[i]


@njit(inline="always")
def row2(dest, row, src):
    """``dest[row] = src`` for a 2-D ``src``, entry by entry (:func:`row1`)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dest[row, i, j] = src[i, j]
