"""numba's ``njit``, with the compile cache that importing :mod:`iiwa_coop` chose, and
calls between kernels by address (:data:`call_by_address`).

Every kernel asks for ``cache=True``; where no folder can hold numba's cache
(``IIWA_COOP_NUMBA_CACHE=off``), the kernels compile without one instead of raising.
"""

from __future__ import annotations

import os
from typing import Any

import numba
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

CACHE_ON = os.environ.get("IIWA_COOP_NUMBA_CACHE") != "off"


def njit(*args: Any, **options: Any) -> Any:
    """``numba.njit`` with ``cache`` off where the cache has no folder."""
    if not CACHE_ON:
        options["cache"] = False
    return numba.njit(*args, **options)


def _call_by_address(typingctx: Any, address: Any, args: Any) -> Any:
    """``f(*args)``: the compiled kernel at ``address`` (:func:`address_of`), ``args`` a
    tuple of its arguments; an exception it raises is raised here."""
    signature = types.void(types.intp, args)

    def codegen(context: Any, builder: Any, sig: Any, llargs: Any) -> Any:
        address_value, packed = llargs
        kinds = list(args.types)
        values = [builder.extract_value(packed, i) for i in range(len(kinds))]
        function = builder.inttoptr(
            address_value, context.call_conv.get_function_type(types.none, kinds).as_pointer()
        )
        status, _ = context.call_conv.call_function(builder, function, types.none, kinds, values)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return context.get_dummy_value()

    return signature, codegen


call_by_address: Any = intrinsic(_call_by_address)
"""A call of one kernel from another through the callee's native address, which numba
neither links into the caller nor optimizes again with it: a kernel that calls a large one
(the compiled run loop calls the controller's period) then compiles in a fraction of the
time, and the callee's own compiled code (in the cache) is the one that runs."""


def address_of(kernel: Any, args: tuple) -> int:
    """The native address of ``kernel``'s compiled code for the types of ``args`` (compiled
    or loaded from the cache first), for :data:`call_by_address` with those ``args``."""
    kinds = tuple(numba.typeof(arg) for arg in args)
    kernel.compile(kinds)
    compiled = kernel.overloads[kinds]
    return int(compiled.library.get_pointer_to_function(compiled.fndesc.llvm_func_name))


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
