"""MuJoCo's C functions and ``mjData``'s fields, reached from compiled code (the compiled
run loop, :mod:`iiwa_coop.run.compiled`).

A numba kernel cannot call the Python bindings, but it can call MuJoCo's shared library
directly, given the C addresses of the ``mjModel`` and ``mjData`` behind a binding's
objects. The bindings hold those as ``MjModel._address`` and ``MjData._address``, which
are not part of MuJoCo's documented API. The fields whose size changes every step (the
constraint rows ``efc_*``, the contacts) move in MuJoCo's arena, so a kernel reads their
pointers and counts from the struct itself, at offsets laid out here from MuJoCo's own
description of its structs (``mujoco.introspect``) by the C rules of alignment.
:func:`c_api_problem` checks, once per process, that all of it does what the bindings do:
the calls write what the bindings' calls write, to the bit, and every offset reads the
pointer or count that the bindings' views hold. The compiled loop is used only if so.

The calls pass the function's address as an argument (:func:`call_model_data`), not as a
ctypes object baked into the kernel, so that the kernels stay in numba's on-disk cache.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
from typing import Any, NamedTuple

import mujoco
import numpy as np
from llvmlite import ir
from numba import carray, types
from numba.extending import intrinsic

from iiwa_coop.jit import njit

_LIBRARY_NAMES = ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll")
_FUNCTIONS = (
    "mj_kinematics", "mj_comPos", "mj_step", "mj_step1", "mj_step2", "mj_contactForce",
    "mj_collision", "mj_geomDistance",
)  # fmt: skip
_SCALAR_BYTES = {
    "mjtNum": 8, "double": 8, "float": 4, "int": 4, "unsigned int": 4, "mjtBool": 1,
    "mjtByte": 1, "char": 1, "mjtSize": 8, "size_t": 8, "uintptr_t": 8, "uint64_t": 8,
    "int64_t": 8,
}  # fmt: skip
_POINTER = ir.IntType(8).as_pointer()


def _call(typingctx: Any, function: Any, model: Any, data: Any) -> Any:
    """``function(model, data)``: a C function ``void f(const mjModel*, mjData*)`` at
    address ``function``, called on the structs at addresses ``model`` and ``data`` (all
    three integers)."""
    signature = types.void(types.intp, types.intp, types.intp)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        function_addr, model_addr, data_addr = args
        kind = ir.FunctionType(ir.VoidType(), [_POINTER, _POINTER])
        callee = builder.inttoptr(function_addr, kind.as_pointer())
        builder.call(
            callee, [builder.inttoptr(model_addr, _POINTER), builder.inttoptr(data_addr, _POINTER)]
        )
        return context.get_dummy_value()

    return signature, codegen


def _call_contact_force(
    typingctx: Any, function: Any, model: Any, data: Any, contact: Any, result: Any
) -> Any:
    """``mj_contactForce(model, data, contact, result)`` at address ``function``: contact
    ``contact``'s force in its frame into the 6 doubles at address ``result``."""
    signature = types.void(types.intp, types.intp, types.intp, types.intp, types.intp)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        function_addr, model_addr, data_addr, contact_id, result_addr = args
        doubles = ir.DoubleType().as_pointer()
        kind = ir.FunctionType(ir.VoidType(), [_POINTER, _POINTER, ir.IntType(32), doubles])
        callee = builder.inttoptr(function_addr, kind.as_pointer())
        builder.call(
            callee,
            [
                builder.inttoptr(model_addr, _POINTER),
                builder.inttoptr(data_addr, _POINTER),
                builder.trunc(contact_id, ir.IntType(32)),
                builder.inttoptr(result_addr, doubles),
            ],
        )
        return context.get_dummy_value()

    return signature, codegen


def _call_geom_distance(
    typingctx: Any, function: Any, model: Any, data: Any, geoms: Any, distmax: Any, fromto: Any
) -> Any:
    """``mj_geomDistance(model, data, geom1, geom2, distmax, fromto)`` at address
    ``function`` (``geoms`` a pair of ints, ``fromto`` the address of 6 doubles): the signed
    distance, up to ``distmax``."""
    signature = types.float64(types.intp, types.intp, types.intp, geoms, types.float64, types.intp)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        function_addr, model_addr, data_addr, pair, distmax_value, fromto_addr = args
        doubles, int32 = ir.DoubleType().as_pointer(), ir.IntType(32)
        kind = ir.FunctionType(
            ir.DoubleType(), [_POINTER, _POINTER, int32, int32, ir.DoubleType(), doubles]
        )
        callee = builder.inttoptr(function_addr, kind.as_pointer())
        return builder.call(
            callee,
            [
                builder.inttoptr(model_addr, _POINTER),
                builder.inttoptr(data_addr, _POINTER),
                builder.trunc(builder.extract_value(pair, 0), int32),
                builder.trunc(builder.extract_value(pair, 1), int32),
                distmax_value,
                builder.inttoptr(fromto_addr, doubles),
            ],
        )

    return signature, codegen


def _load(kind: Any, value: Any) -> Any:
    """An intrinsic that reads a C ``value`` (an llvmlite type) at an integer address, as
    numba's ``kind``."""

    def typed(typingctx: Any, address: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            loaded = builder.load(builder.inttoptr(args[0], value.as_pointer()))
            return builder.sext(loaded, ir.IntType(64)) if value.width < 64 else loaded

        return kind(types.intp), codegen

    return intrinsic(typed)


def _pointer_to(kind: Any) -> Any:
    """An intrinsic that turns an integer address into numba's pointer to ``kind``, for
    ``numba.carray``."""

    def typed(typingctx: Any, address: Any) -> Any:
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], context.get_value_type(sig.return_type))

        return types.CPointer(kind)(types.intp), codegen

    return intrinsic(typed)


call_model_data: Any = intrinsic(_call)
call_contact_force: Any = intrinsic(_call_contact_force)
call_geom_distance: Any = intrinsic(_call_geom_distance)
read_int: Any = _load(types.int64, ir.IntType(32))
"""The C ``int`` at an address, as an int64."""
read_address: Any = _load(types.int64, ir.IntType(64))
"""The pointer at an address, as an integer."""
doubles_at: Any = _pointer_to(types.float64)
ints_at: Any = _pointer_to(types.int32)


class DataFields(NamedTuple):
    """Byte offsets in ``mjData`` of the fields the compiled loop reads (counts: C ints;
    arrays: pointers), and in ``mjContact`` of ``efc_address``, with its size."""

    ne: int
    nefc: int
    nJ: int
    ncon: int
    efc_J: int
    efc_J_rownnz: int
    efc_J_rowadr: int
    efc_J_colind: int
    efc_force: int
    contact: int
    contact_efc_address: int
    contact_geom: int  # mjContact.geom: int[2]
    contact_bytes: int


def _size_align(kind: Any) -> tuple[int, int]:
    """The C size and alignment (bytes) of an introspected type."""
    from mujoco.introspect import ast_nodes

    if isinstance(kind, ast_nodes.PointerType):
        return 8, 8
    if isinstance(kind, ast_nodes.ArrayType):
        size, align = _size_align(kind.inner_type)
        return size * int(np.prod(kind.extents)), align
    if kind.name in _SCALAR_BYTES:
        return _SCALAR_BYTES[kind.name], _SCALAR_BYTES[kind.name]
    _, size, align = _layout(kind.name)
    return size, align


@functools.cache
def _layout(struct: str) -> tuple[dict[str, int], int, int]:
    """A MuJoCo struct's field offsets, size and alignment (bytes), by the C rules: each
    field at the next multiple of its alignment, the size a multiple of the largest."""
    from mujoco.introspect import structs

    offsets, offset, widest = {}, 0, 1
    for field in structs.STRUCTS[struct].fields:
        size, align = _size_align(field.type)
        offset = -(-offset // align) * align
        offsets[field.name] = offset
        offset, widest = offset + size, max(widest, align)
    return offsets, -(-offset // widest) * widest, widest


def data_fields() -> DataFields:
    """The offsets of :class:`DataFields`, laid out from ``mujoco.introspect``."""
    data, _, _ = _layout("mjData")
    contact, contact_bytes, _ = _layout("mjContact")
    return DataFields(
        data["ne"], data["nefc"], data["nJ"], data["ncon"], data["efc_J"],
        data["efc_J_rownnz"], data["efc_J_rowadr"], data["efc_J_colind"], data["efc_force"],
        data["contact"], contact["efc_address"], contact["geom"], contact_bytes,
    )  # fmt: skip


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


@njit(cache=True)
def _read(data, fields, contact_force, model, result, geom_distance, fromto):
    """What the compiled code reads of ``data`` through ``fields`` (the check's): the
    counts, the first entry of each ``efc_*`` array, the first contacts' ``efc_address``
    and a geom, the first contact's force (``mj_contactForce``) into ``result``, and the
    distance of geoms 1 and 2 (``mj_geomDistance``), their points into ``fromto``."""
    counts = (read_int(data + fields.ne), read_int(data + fields.nefc), read_int(data + fields.nJ),
              read_int(data + fields.ncon))  # fmt: skip
    jac = carray(doubles_at(read_address(data + fields.efc_J)), 1)[0]
    force = carray(doubles_at(read_address(data + fields.efc_force)), 1)[0]
    rownnz = carray(ints_at(read_address(data + fields.efc_J_rownnz)), 1)[0]
    rowadr = carray(ints_at(read_address(data + fields.efc_J_rowadr)), 1)[0]
    colind = carray(ints_at(read_address(data + fields.efc_J_colind)), 1)[0]
    contact = read_address(data + fields.contact)
    efc_address = read_int(contact + fields.contact_efc_address)
    second = read_int(contact + fields.contact_bytes + fields.contact_efc_address)
    geom = read_int(contact + fields.contact_bytes + fields.contact_geom + 4)
    call_contact_force(contact_force, model, data, 0, result.ctypes.data)
    distance = call_geom_distance(geom_distance, model, data, (1, 2), 1.0, fromto.ctypes.data)
    return counts, (jac, force, distance), (rownnz, rowadr, colind, efc_address, second, geom)


_CHECK_XML = """<mujoco><option jacobian="sparse"/><worldbody><geom type="plane" size="1 1 .1"/>
<body name="arm" pos="0 0 1"><joint type="hinge" axis="0 1 0"/>
<geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.05"/>
<body pos="0.3 0 0"><joint type="hinge" axis="0 0 1"/><geom size="0.05"/></body></body>
<body name="ball" pos="0.5 0 0.049"><freejoint/><geom size="0.05"/></body>
<body name="box" pos="-0.5 0 0.03"><freejoint/><geom type="box" size="0.03 0.03 0.03"/></body>
</worldbody><equality><connect body1="ball" body2="arm" anchor="0 0 0"/></equality></mujoco>"""


def c_api_problem(address_of: Any = None) -> str | None:
    """None if MuJoCo's C API, reached through the bindings' addresses (``_address``, or
    ``address_of(obj)``), does what the bindings do, to the bit: ``mj_kinematics`` on a
    moved pendulum, then 50 ``mj_step`` of the pendulum with a ball and a box on the floor
    (contacts, an equality's rows); the counts, ``efc_*`` arrays and contacts read through
    :func:`data_fields`; ``mj_contactForce``. Otherwise why not."""
    address_of = address_of or (lambda obj: obj._address)
    try:
        functions = function_addresses()
        model = mujoco.MjModel.from_xml_string(_CHECK_XML)
        ours, theirs = mujoco.MjData(model), mujoco.MjData(model)
        for data in (ours, theirs):
            data.qpos[:2] = (0.7, -0.4)
        mujoco.mj_kinematics(model, theirs)
        addresses = int(address_of(model)), int(address_of(ours))
        _steps(functions["mj_kinematics"], *addresses, 1)
        if not (np.array_equal(ours.xpos, theirs.xpos) and np.abs(ours.xpos).max() > 0.0):
            return "mj_kinematics through MjData._address did not move the Python view's xpos"
        for data in (ours, theirs):
            mujoco.mj_resetData(model, data)  # the ball and the box at rest on the floor
        for _ in range(50):
            mujoco.mj_step(model, theirs)
        _steps(functions["mj_step"], *addresses, 50)
        if not (ours.time == theirs.time and np.array_equal(ours.qpos, theirs.qpos)):
            return "mj_step through MjData._address did not step the Python view's qpos"
        return _fields_problem(model, ours, addresses, functions)
    except (AttributeError, ImportError, KeyError, OSError, TypeError, ValueError) as err:
        return f"MuJoCo's C API is not reachable from compiled code: {err}"


@functools.cache
def c_api_problem_once() -> str | None:
    """:func:`c_api_problem`, checked once per process."""
    return c_api_problem()


def _fields_problem(
    model: mujoco.MjModel, data: mujoco.MjData, addresses: tuple[int, int], functions: dict
) -> str | None:
    """None if :func:`data_fields` reads in ``data`` what its Python views hold, and
    ``mj_contactForce`` and ``mj_geomDistance`` answer as the bindings' calls do."""
    if data.ncon < 2 or data.ne == 0:
        return "the C API check's model has no contacts or equality rows"
    result, theirs, fromto, their_fromto = np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6)
    counts, (jac, force, distance), rows = _read(
        addresses[1], data_fields(), functions["mj_contactForce"], addresses[0], result,
        functions["mj_geomDistance"], fromto,
    )  # fmt: skip
    mujoco.mj_contactForce(model, data, 0, theirs)
    their_distance = mujoco.mj_geomDistance(model, data, 1, 2, 1.0, their_fromto)
    if distance != their_distance or not np.array_equal(fromto, their_fromto):
        return "mj_geomDistance through MjData._address is not the bindings' call"
    expected = (
        (data.ne, data.nefc, data.nJ, data.ncon),
        (data.efc_J[0], data.efc_force[0], their_distance),
        (data.efc_J_rownnz[0], data.efc_J_rowadr[0], data.efc_J_colind[0],
         data.contact.efc_address[0], data.contact.efc_address[1], data.contact.geom[1, 1]),
    )  # fmt: skip
    if (counts, (jac, force, distance), rows) != expected or not np.array_equal(result, theirs):
        return "mjData's fields as laid out from mujoco.introspect are not the bindings' views"
    return None
