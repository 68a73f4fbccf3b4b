"""numba's ``njit``, with the compile cache that importing :mod:`iiwa_coop` chose, and
whether a kernel's code is compiled or cached (:func:`is_compiled`), and
:func:`row_or_none`, for an argument that may be None.

Every kernel asks for ``cache=True``; where no folder can hold numba's cache
(``IIWA_COOP_NUMBA_CACHE=off``), the kernels compile without one instead of raising.
"""

from __future__ import annotations

import os
from typing import Any

import numba
from numba import types
from numba.extending import overload

CACHE_ON = os.environ.get("IIWA_COOP_NUMBA_CACHE") != "off"


def njit(*args: Any, **options: Any) -> Any:
    """``numba.njit`` with ``cache`` off where the cache has no folder."""
    if not CACHE_ON:
        options["cache"] = False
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
