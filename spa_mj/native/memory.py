"""Reading MuJoCo's ``mjData`` / ``mjModel`` from compiled code: field offsets, verified.

A native callback receives raw ``mjModel*`` and ``mjData*`` pointers. It reads
``d->time``, ``d->qpos``, ``d->qvel``, ``d->act``, ``d->act_dot``,
``d->userdata`` and ``m->nuserdata`` at byte offsets into those structs.
MuJoCo publishes no offset API, and the offsets change between MuJoCo
versions, so they are derived at run time, without compiling C:

1. **Predicted** from the declarations that the bindings ship
   (``mujoco.introspect.structs.STRUCTS``: every field's name and type, in
   declaration order), laid out by :mod:`ctypes` with the platform's C rules
   (:func:`predicted_offsets`).
2. **Observed** by scanning the live struct of one ``MjData`` for the array
   addresses that the Python bindings report (``d.qpos.ctypes.data`` ...)
   and for a sentinel double written into ``d.time``; the scan reads only
   the struct's prefix up to the last predicted field (:func:`scan_offsets`).
   Prediction and observation must agree.
3. **Verified** before any callback is installed, for every ``MjData`` it will
   serve (:func:`verify_offsets`): each pointer field read through its offset
   equals the bindings' address, ``time`` round-trips in both directions
   (Python writes, the offset reads; the offset writes, Python reads), and
   ``m->nuserdata`` read through its offset equals ``m.nuserdata``.

An offset that fails any check raises :class:`NativeError` naming the field;
nothing reads an address whose offset has not been checked against the
bindings. The offsets are a property of the loaded MuJoCo library (the same
for every model and data of the process); :func:`offsets` caches them.

The numba intrinsics :func:`load_f64`, :func:`load_i64` and :func:`f64_ptr`
turn an integer address into a load or a typed pointer (for
``numba.carray``, through which the callbacks also write) inside compiled code.

The compiled callbacks are cached across processes (:mod:`.cache`), so the
offsets cannot be compiled into them as constants: :func:`offsets` writes
the verified offsets into :data:`TABLE`, a per-process array that compiled
code reads through the external symbol :data:`TABLE_SYMBOL`
(:func:`table_i64`); ``TABLE[T_READY]`` is 1 once it holds verified offsets.
:func:`call_controller` and :func:`call_disturbance` call a compiled kernel
entry through its address (the kernel choice is read from memory too).
"""

from __future__ import annotations

import ctypes
import struct
import threading

import llvmlite.binding as llvm
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = [
    "NativeError",
    "DATA_FIELDS",
    "MODEL_FIELDS",
    "Offsets",
    "predicted_offsets",
    "scan_offsets",
    "verify_offsets",
    "offsets",
    "load_f64",
    "load_i64",
    "f64_ptr",
    "TABLE",
    "TABLE_SYMBOL",
    "TABLE_SLOTS",
    "table_i64",
    "call_controller",
    "call_disturbance",
]


class NativeError(RuntimeError):
    """The native callbacks cannot be used for this model/data (the message says why)."""


#: mjData fields the callbacks read: ``time`` (a double) and five array pointers.
DATA_FIELDS = ("time", "qpos", "qvel", "act", "act_dot", "userdata")
#: mjModel fields the callbacks read (an ``mjtSize``).
MODEL_FIELDS = ("nuserdata",)

# C types of the scalar type names that occur in mjData and in mjModel's size prefix.
_SCALARS = {
    "mjtNum": ctypes.c_double,
    "mjtSize": ctypes.c_int64,  # typedef int64_t mjtSize
    "mjtBool": ctypes.c_bool,  # typedef _Bool / bool mjtBool
    "mjtByte": ctypes.c_ubyte,
    "int": ctypes.c_int,
    "float": ctypes.c_float,
    "double": ctypes.c_double,
    "size_t": ctypes.c_size_t,
    "uintptr_t": ctypes.c_size_t,
    "uint64_t": ctypes.c_uint64,
    "int64_t": ctypes.c_int64,
}

# Sentinels written into d.time while scanning and verifying (unusual bit patterns).
_TIME_SENTINELS = (
    struct.unpack("<d", bytes.fromhex("8967452301efcd43"))[0],
    struct.unpack("<d", bytes.fromhex("1032547698badc3c"))[0],
)


class Offsets(dict):
    """Byte offsets ``{field: offset}`` of :data:`DATA_FIELDS` in mjData and of
    :data:`MODEL_FIELDS` in mjModel (keys ``"model.nuserdata"``), with the
    predicted struct sizes ``sizeof_data`` and ``sizeof_model_prefix`` (bytes)."""

    sizeof_data: int = 0
    sizeof_model_prefix: int = 0

    def key(self) -> tuple:
        """Hashable form (for caching compiled callbacks per layout)."""
        return tuple(sorted(self.items()))


def _ctype(t, structs, cache):
    from mujoco.introspect import ast_nodes

    if isinstance(t, ast_nodes.PointerType):
        return ctypes.c_void_p
    if isinstance(t, ast_nodes.ArrayType):
        inner = _ctype(t.inner_type, structs, cache)
        for n in reversed(t.extents):
            inner = inner * int(n)
        return inner
    if isinstance(t, ast_nodes.ValueType):
        if t.name in _SCALARS:
            return _SCALARS[t.name]
        if t.name in structs:
            return _struct(t.name, structs, cache)
    raise NativeError(f"cannot lay out the MuJoCo type {t!s} (unknown to spa_mj.native.memory)")


def _struct(name, structs, cache, upto=None):
    key = (name, upto)
    if key in cache:
        return cache[key]
    fields = []
    for f in structs[name].fields:
        fields.append((f.name, _ctype(f.type, structs, cache)))
        if f.name == upto:
            break
    else:
        if upto is not None:
            raise NativeError(f"{name} has no field {upto!r} in this MuJoCo version")
    cls = type(f"_{name}", (ctypes.Structure,), {"_fields_": fields})
    cache[key] = cls
    return cls


def predicted_offsets() -> Offsets:
    """Offsets predicted from the bindings' struct declarations, laid out by ctypes.

    Raises
    ------
    NativeError
        A field is missing or has a type this module cannot lay out.
    """
    from mujoco.introspect import structs

    S = structs.STRUCTS
    cache: dict = {}
    data = _struct("mjData", S, cache)
    model = _struct("mjModel", S, cache, upto=MODEL_FIELDS[-1])
    out = Offsets()
    for name in DATA_FIELDS:
        if not hasattr(data, name):
            raise NativeError(f"mjData has no field {name!r} in this MuJoCo version")
        out[name] = int(getattr(data, name).offset)
    for name in MODEL_FIELDS:
        out["model." + name] = int(getattr(model, name).offset)
    out.sizeof_data = ctypes.sizeof(data)
    out.sizeof_model_prefix = ctypes.sizeof(model)
    return out


def _bindings_pointers(d) -> dict[str, int]:
    """Array addresses the Python bindings report (empty arrays omitted)."""
    out = {}
    for name in DATA_FIELDS[1:]:
        arr = getattr(d, name)
        if arr.size:
            out[name] = int(arr.ctypes.data)
    return out


def scan_offsets(d, predicted: Offsets) -> Offsets:
    """Find the fields in the live struct of ``d``; return the observed offsets.

    Reads ``d``'s struct from its start up to the end of the last predicted
    field of :data:`DATA_FIELDS` (well inside the struct: mjData has hundreds
    of pointer fields after ``userdata``). Every pointer value and the time
    sentinel must occur at the predicted offset (a value may occur more than
    once, e.g. ``buffer`` and ``qpos`` both hold the buffer start).

    Raises
    ------
    NativeError
        A field is not found at its predicted offset.
    """
    limit = max(predicted[n] for n in DATA_FIELDS) + 8
    if limit > predicted.sizeof_data:
        raise NativeError("mjData layout: the predicted fields end past the predicted struct size")
    base = int(d._address)
    old = float(d.time)
    try:
        d.time = _TIME_SENTINELS[0]
        raw = ctypes.string_at(base, limit)
    finally:
        d.time = old
    words = np.frombuffer(raw[: limit - limit % 8], dtype="<u8")
    doubles = words.view("<f8")
    found = Offsets()
    found.sizeof_data = predicted.sizeof_data
    found.sizeof_model_prefix = predicted.sizeof_model_prefix
    hits = np.flatnonzero(doubles == _TIME_SENTINELS[0]) * 8
    if predicted["time"] not in hits:
        raise NativeError(
            f"mjData layout: the time sentinel is at byte offsets {hits.tolist()}, predicted {predicted['time']}"
        )
    found["time"] = predicted["time"]
    for name, value in _bindings_pointers(d).items():
        hits = np.flatnonzero(words == np.uint64(value)) * 8
        if predicted[name] not in hits:
            raise NativeError(
                f"mjData layout: d.{name} ({value:#x}) is at byte offsets {hits.tolist()}, "
                f"predicted {predicted[name]}"
            )
        found[name] = predicted[name]
    for name in DATA_FIELDS:  # empty arrays: only the prediction
        found.setdefault(name, predicted[name])
    for name in MODEL_FIELDS:
        found["model." + name] = predicted["model." + name]
    return found


def verify_offsets(m, d, offs: Offsets) -> None:
    """Check ``offs`` against the Python bindings for this ``m``, ``d``; raise on mismatch.

    Every offset must lie inside the predicted struct and be 8-byte aligned
    before it is read. Then: each non-empty array field read through its
    offset equals the bindings' address; ``d.time`` written from Python is
    read back through the offset and a value written through the offset is
    read back by ``d.time`` (the previous time is restored); ``m->nuserdata``
    through its offset equals ``m.nuserdata``.

    Raises
    ------
    NativeError
        Naming the first field that fails, its offset and both values.
    """
    for name in DATA_FIELDS:
        off = offs.get(name)
        if not isinstance(off, int) or off < 0 or off % 8 or off + 8 > offs.sizeof_data:
            raise NativeError(f"mjData offset of {name!r} = {off!r} is not an aligned offset inside mjData")
    for name in MODEL_FIELDS:
        off = offs.get("model." + name)
        if not isinstance(off, int) or off < 0 or off % 8 or off + 8 > offs.sizeof_model_prefix:
            raise NativeError(f"mjModel offset of {name!r} = {off!r} is not an aligned offset inside mjModel")
    base = int(d._address)
    for name, expected in _bindings_pointers(d).items():
        got = ctypes.c_uint64.from_address(base + offs[name]).value
        if got != expected:
            raise NativeError(
                f"mjData offset check failed: d->{name} read at byte {offs[name]} is {got:#x}, "
                f"the bindings say {expected:#x}"
            )
    cell = ctypes.c_double.from_address(base + offs["time"])
    old = float(d.time)
    try:
        d.time = _TIME_SENTINELS[0]
        got = cell.value
        if got != _TIME_SENTINELS[0]:
            raise NativeError(
                f"mjData offset check failed: d->time read at byte {offs['time']} is {got!r} "
                f"after d.time = {_TIME_SENTINELS[0]!r}"
            )
        cell.value = _TIME_SENTINELS[1]
        if float(d.time) != _TIME_SENTINELS[1]:
            raise NativeError(
                f"mjData offset check failed: writing d->time at byte {offs['time']} gave d.time = {d.time!r}"
            )
    finally:
        d.time = old
    mbase = int(m._address)
    for name in MODEL_FIELDS:
        got = ctypes.c_int64.from_address(mbase + offs["model." + name]).value
        expected = int(getattr(m, name))
        if got != expected:
            raise NativeError(
                f"mjModel offset check failed: m->{name} read at byte {offs['model.' + name]} is {got}, "
                f"the bindings say {expected}"
            )


#: Where each offset sits in :data:`TABLE` (slot 0: T_READY).
TABLE_SLOTS = {name: i + 1 for i, name in enumerate(DATA_FIELDS + tuple("model." + n for n in MODEL_FIELDS))}
T_READY = 0
#: The verified offsets as compiled code reads them (int64, filled by :func:`offsets`).
TABLE = np.zeros(16, dtype=np.int64)
#: The symbol through which compiled code finds :data:`TABLE` (registered with LLVM at import).
TABLE_SYMBOL = "spa_mj_native_offsets_v1"
llvm.add_symbol(TABLE_SYMBOL, int(TABLE.ctypes.data))

_LOCK = threading.Lock()
_CACHE: list[Offsets] = []


def _publish(offs: Offsets) -> None:
    """Write ``offs`` into :data:`TABLE` (then mark it ready)."""
    for name, slot in TABLE_SLOTS.items():
        TABLE[slot] = int(offs[name])
    TABLE[T_READY] = 1


def offsets(m, d) -> Offsets:
    """The verified offsets for ``m``, ``d`` (derived once per process, verified every call).

    Raises
    ------
    NativeError
        The layout could not be derived or does not verify for this pair.
    """
    with _LOCK:
        if not _CACHE:
            pred = predicted_offsets()
            found = scan_offsets(d, pred)
            verify_offsets(m, d, found)
            _CACHE.append(found)
            _publish(found)
        offs = _CACHE[0]
    verify_offsets(m, d, offs)
    return offs


# ------------------------------------------------------------ numba intrinsics


@intrinsic
def load_f64(typingctx, addr):
    """``*(double *) addr`` in compiled code."""
    if not isinstance(addr, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.DoubleType().as_pointer())
        return builder.load(ptr)

    return types.float64(addr), codegen


@intrinsic
def load_i64(typingctx, addr):
    """``*(int64_t *) addr`` (also a pointer field) in compiled code."""
    if not isinstance(addr, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        return builder.load(ptr)

    return types.int64(addr), codegen


@intrinsic
def f64_ptr(typingctx, addr):
    """The address as a ``double *`` (for ``numba.carray``)."""
    if not isinstance(addr, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], ir.DoubleType().as_pointer())

    return types.CPointer(types.float64)(addr), codegen


@intrinsic
def table_i64(typingctx, slot):
    """``TABLE[slot]`` in compiled code (through :data:`TABLE_SYMBOL`, resolved when the code is loaded)."""
    if not isinstance(slot, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        mod = builder.module
        gv = mod.globals.get(TABLE_SYMBOL)
        if gv is None:
            gv = ir.GlobalVariable(mod, ir.ArrayType(ir.IntType(64), TABLE.size), TABLE_SYMBOL)
            gv.linkage = "external"
        idx = context.cast(builder, args[0], signature.args[0], types.intp)
        return builder.load(builder.gep(gv, [ir.Constant(ir.IntType(32), 0), idx]))

    return types.int64(slot), codegen


_D = ir.DoubleType()
_DP = _D.as_pointer()
_I64 = ir.IntType(64)
#: LLVM type of a controller entry (:data:`spa_mj.native.kernels.ENTRY_SIG`).
_CTRL_FN = ir.FunctionType(_D, [_DP, _I64, _D, _D, _D, _D, _D, _DP, _DP, _I64])
#: LLVM type of a disturbance entry (:data:`spa_mj.native.kernels.DIST_ENTRY_SIG`).
_DIST_FN = ir.FunctionType(_D, [_DP, _I64, _D])


@intrinsic
def call_controller(typingctx, addr, p, n, t, x1, x2, x3, x4, z, zdot, nz):
    """``u = entry(p, n, t, x1, x2, x3, x4, z, zdot, nz)`` for the controller entry at ``addr``."""
    ptr = types.CPointer(types.float64)
    sig = types.float64(types.int64, ptr, types.intp, types.float64, types.float64, types.float64, types.float64,
                        types.float64, ptr, ptr, types.intp)

    def codegen(context, builder, signature, args):
        fn = builder.inttoptr(args[0], _CTRL_FN.as_pointer())
        return builder.call(fn, list(args[1:]))

    return sig, codegen


@intrinsic
def call_disturbance(typingctx, addr, q, n, t):
    """``d = entry(q, n, t)`` for the disturbance entry at ``addr``."""
    ptr = types.CPointer(types.float64)
    sig = types.float64(types.int64, ptr, types.intp, types.float64)

    def codegen(context, builder, signature, args):
        fn = builder.inttoptr(args[0], _DIST_FN.as_pointer())
        return builder.call(fn, list(args[1:]))

    return sig, codegen
