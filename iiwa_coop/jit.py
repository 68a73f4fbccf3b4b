"""numba's ``njit``, with the compile cache that importing :mod:`iiwa_coop` chose and
numpy's error model, whether a kernel's code is compiled or cached (:func:`is_compiled`),
:func:`row_or_none`, for an argument that may be None, and :func:`borrowed`, views of a
kernel's arrays without their reference counts.

Every kernel asks for ``cache=True``; where no folder can hold numba's cache
(``IIWA_COOP_NUMBA_CACHE=off``), the kernels compile without one instead of raising.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic, overload

CACHE_ON = os.environ.get("IIWA_COOP_NUMBA_CACHE") != "off"
_Tree = TypeVar("_Tree")


def njit(*args: Any, **options: Any) -> Any:
    """``numba.njit`` with ``cache`` off where the cache has no folder, and numpy's error
    model: a division by zero gives what numpy gives (inf or nan for floats) instead of
    raising. A kernel whose division may raise carries an exit that releases every array
    it holds, and numba then keeps the reference counting of all of them (see
    :func:`borrowed`). A non-finite result is caught where the loops check their commands
    and states."""
    if not CACHE_ON:
        options["cache"] = False
    options.setdefault("error_model", "numpy")
    return numba.njit(*args, **options)


def is_compiled(kernel: Any, args: tuple) -> bool:
    """Whether ``kernel``'s code for the types of ``args`` is compiled in this process or
    in numba's on-disk cache (so that a call costs no compile); False where the cache
    cannot say."""
    kinds = tuple(numba.typeof(arg) for arg in args)
    if kinds in kernel.overloads:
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


def _borrowed(typingctx: Any, tree: Any) -> Any:
    """``tree`` (an array, a tuple or named tuple of them, nested, or anything else) with
    each array replaced by a view of the same memory that carries no reference count.

    numba counts the references of every array it passes: an atomic add when a function
    binds an array argument or a tuple's member, an atomic subtract when it lets go of it.
    Its pruning pass removes such pairs only in small control flow, so a kernel of loops
    and branches pays two atomic operations an array a call: about half of the network's
    period (16) did (docs/performance.md). A view without a count costs none. It is valid
    while the arrays it views are alive: take it of a kernel's arguments, or of arrays
    that the kernel holds until it returns, and never return it or store it beyond the
    call (an array the kernel made itself: until :func:`keep_alive` of it)."""
    return tree(tree), lambda context, builder, sig, args: _borrow(
        context, builder, sig.args[0], args[0]
    )


borrowed: Callable[[_Tree], _Tree] = cast(Any, intrinsic(_borrowed))


def _borrow(context: Any, builder: Any, kind: Any, value: Any) -> Any:
    if isinstance(kind, types.Array):
        source = context.make_array(kind)(context, builder, value=value)
        view = context.make_array(kind)(context, builder)
        for field in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(view, field, getattr(source, field))
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()
    if isinstance(kind, types.BaseTuple):
        out = cgutils.get_null_value(context.get_value_type(kind))
        for i, member in enumerate(cast(Any, kind).types):
            part = _borrow(context, builder, member, builder.extract_value(value, i))
            out = builder.insert_value(out, part, i)
        return out
    context.nrt.incref(builder, kind, value)  # the caller releases what an intrinsic returns
    return value


def _keep_alive(typingctx: Any, tree: Any) -> Any:
    """Nothing; a use of ``tree``, so that numba, which lets go of a value after its last
    use, holds it until here (the arrays of a :func:`borrowed` view that a kernel made)."""
    return types.none(tree), lambda context, builder, sig, args: None


keep_alive: Callable[[Any], None] = cast(Any, intrinsic(_keep_alive))
