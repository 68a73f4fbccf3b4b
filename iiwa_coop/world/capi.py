"""MuJoCo's C functions, called from compiled code (the compiled run loop,
:mod:`iiwa_coop.run.compiled`).

A numba kernel cannot call the Python bindings, but it can call MuJoCo's shared library
directly, given the C addresses of the ``mjModel`` and ``mjData`` behind a binding's
objects. The bindings hold those as ``MjModel._address`` and ``MjData._address``, which
are not part of MuJoCo's documented API: :func:`c_api_problem` checks, once per process,
that a call made through them does to the Python views what the binding's own call does,
and the compiled loop is used only if it does.

The calls pass the function's address as an argument (:func:`call_model_data`), not as a
ctypes object baked into the kernel, so that the kernels stay in numba's on-disk cache.
"""

from __future__ import annotations

import ctypes
import glob
import os
from typing import Any

import mujoco
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from iiwa_coop.jit import njit

_LIBRARY_NAMES = ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
_FUNCTIONS = ("mj_kinematics", "mj_comPos", "mj_step")


def _call_model_data(typingctx: Any, function: Any, model: Any, data: Any) -> Any:
    """``function(model, data)``: a C function ``void f(const mjModel*, mjData*)`` at
    address ``function``, called on the structs at addresses ``model`` and ``data`` (all
    three integers)."""
    signature = types.void(types.intp, types.intp, types.intp)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        function_addr, model_addr, data_addr = args
        pointer = ir.IntType(8).as_pointer()
        kind = ir.FunctionType(ir.VoidType(), [pointer, pointer])
        callee = builder.inttoptr(function_addr, kind.as_pointer())
        builder.call(
            callee, [builder.inttoptr(model_addr, pointer), builder.inttoptr(data_addr, pointer)]
        )
        return context.get_dummy_value()

    return signature, codegen


call_model_data: Any = intrinsic(_call_model_data)


def function_addresses() -> dict[str, int]:
    """The C addresses of the functions the compiled loop calls, by name, in MuJoCo's
    shared library: the one the bindings loaded, beside the package."""
    folder = os.path.dirname(mujoco.__file__)
    found = [
        path for pattern in _LIBRARY_NAMES for path in glob.glob(os.path.join(folder, pattern))
    ]
    if not found:
        raise OSError(f"no MuJoCo shared library in {folder}")
    library = ctypes.CDLL(sorted(found)[-1])
    return {
        name: int(ctypes.cast(getattr(library, name), ctypes.c_void_p).value or 0)
        for name in _FUNCTIONS
    }


@njit(cache=True, nogil=True)
def _steps(function, model, data, n):
    """``n`` calls of ``function(model, data)`` (the check's)."""
    for _ in range(n):
        call_model_data(function, model, data)


_CHECK_XML = """<mujoco><worldbody><body><joint type="hinge" axis="0 1 0"/>
<geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.05"/>
<body pos="0.3 0 0"><joint type="hinge" axis="0 0 1"/><geom size="0.05"/>
</body></body></worldbody></mujoco>"""


def c_api_problem(address_of: Any = None) -> str | None:
    """None if MuJoCo's C functions, called through the bindings' addresses (``_address``,
    or ``address_of(obj)``), write the state that the binding's own calls write, to the bit:
    ``mj_kinematics`` on a moved pendulum, then 50 ``mj_step`` of it; otherwise why not."""
    address_of = address_of or (lambda obj: obj._address)
    try:
        functions = function_addresses()
        model = mujoco.MjModel.from_xml_string(_CHECK_XML)
        ours, theirs = mujoco.MjData(model), mujoco.MjData(model)
        for data in (ours, theirs):
            data.qpos[:] = (0.7, -0.4)
        mujoco.mj_kinematics(model, theirs)
        addresses = int(address_of(model)), int(address_of(ours))
        _steps(functions["mj_kinematics"], *addresses, 1)
        if not (np.array_equal(ours.xpos, theirs.xpos) and np.abs(ours.xpos).max() > 0.0):
            return "mj_kinematics through MjData._address did not move the Python view's xpos"
        for _ in range(50):
            mujoco.mj_step(model, theirs)
        _steps(functions["mj_step"], *addresses, 50)
        if not (ours.time == theirs.time and np.array_equal(ours.qpos, theirs.qpos)):
            return "mj_step through MjData._address did not step the Python view's qpos"
    except (AttributeError, OSError, TypeError, ValueError) as err:
        return f"MuJoCo's C API is not reachable from compiled code: {err}"
    return None
