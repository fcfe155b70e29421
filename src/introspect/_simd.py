"""One vector register as a numba value: the lanes of the register-tiled kernels.

numba has no vector type, and LLVM does not block a matrix product into registers by
itself: it vectorises the innermost loop and keeps the running sums in memory. A kernel
that holds a tile of the result in registers across the whole inner dimension (the way
BLAS micro-kernels are written) needs the tile's sums to be values. :data:`f32x8` is an
LLVM ``<8 x float>`` and :data:`f64x4` a ``<4 x double>`` (one AVX register each; two
SSE registers where AVX is missing), and the intrinsics below are the few operations
such kernels need: zero, splat, lane indices, load, store, broadcast, multiply, fused
multiply-add, add, a compare-and-select and lane extraction. Each takes the lanes of
its array's dtype (float32: 8, float64: 4).

The loads and stores take a C-contiguous array and a flat element offset, and check
nothing: the caller keeps ``offset + lanes`` within the array. They assume only the
element's alignment.

numba's cache checks only the source file of each cached kernel, and kernels of other
modules inline this one: after editing it, run ``make clean-cache``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba import types
from numba.extending import intrinsic, models, register_model

__all__ = [
    "Lanes",
    "f32x8",
    "f64x4",
    "vadd",
    "vbroadcast",
    "vfma",
    "vindices",
    "vlane",
    "vload",
    "vmul",
    "vselect_greater",
    "vsplat",
    "vstore",
    "vzeros",
]

_INDEX = ir.IntType(32)


class _Lanes(types.Type):
    """numba type of one register of float lanes."""

    def __init__(self, name: str, dtype: Any, vector: ir.VectorType) -> None:
        self.dtype = dtype
        self.vector = vector
        self.count = vector.count
        super().__init__(name=name)


f32x8 = _Lanes("f32x8", types.float32, ir.VectorType(ir.FloatType(), 8))
"""Eight float32 lanes (an LLVM ``<8 x float>``)."""
f64x4 = _Lanes("f64x4", types.float64, ir.VectorType(ir.DoubleType(), 4))
"""Four float64 lanes (an LLVM ``<4 x double>``)."""
_BY_DTYPE = {types.float32: f32x8, types.float64: f64x4}


@register_model(_Lanes)
class _LanesModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        super().__init__(dmm, fe_type, fe_type.vector)  # type: ignore[no-untyped-call]


def _lanes_of(ary: Any) -> _Lanes | None:
    # the register type of a C-contiguous float32 or float64 array, else None
    if isinstance(ary, types.Array) and ary.layout == "C":
        return _BY_DTYPE.get(ary.dtype)
    return None


def _element(context: Any, builder: Any, aryty: Any, ary: Any, offset: Any) -> Any:
    # the address of the array's flat element `offset`
    data = context.make_array(aryty)(context, builder, ary).data
    return builder.gep(data, [offset])


def _register_at(context: Any, builder: Any, aryty: Any, ary: Any, offset: Any) -> Any:
    element = _element(context, builder, aryty, ary, offset)
    return builder.bitcast(element, _lanes_of(aryty).vector.as_pointer())  # type: ignore[union-attr]


def _alignment(lanes: _Lanes) -> int:
    return 4 if lanes is f32x8 else 8


@intrinsic
def _vzeros(typingctx: Any, like: Any) -> Any:
    lanes = _lanes_of(like)
    if lanes is None:
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return ir.Constant(lanes.vector, [0.0] * lanes.count)

    return lanes(like), codegen


@intrinsic
def _vload(typingctx: Any, ary: Any, offset: Any) -> Any:
    lanes = _lanes_of(ary)
    if lanes is None or not isinstance(offset, types.Integer):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        address = _register_at(context, builder, signature.args[0], *args)
        return builder.load(address, align=_alignment(lanes))

    return lanes(ary, offset), codegen


@intrinsic
def _vstore(typingctx: Any, ary: Any, offset: Any, value: Any) -> Any:
    lanes = _lanes_of(ary)
    if lanes is None or not isinstance(offset, types.Integer) or value != lanes:
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        address = _register_at(context, builder, signature.args[0], args[0], args[1])
        builder.store(args[2], address, align=_alignment(lanes))
        return context.get_dummy_value()

    return types.void(ary, offset, value), codegen


@intrinsic
def _vbroadcast(typingctx: Any, ary: Any, offset: Any) -> Any:
    lanes = _lanes_of(ary)
    if lanes is None or not isinstance(offset, types.Integer):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        scalar = builder.load(_element(context, builder, signature.args[0], *args))
        undefined = ir.Constant(lanes.vector, ir.Undefined)
        first = builder.insert_element(undefined, scalar, ir.Constant(_INDEX, 0))
        every = ir.Constant(ir.VectorType(_INDEX, lanes.count), [0] * lanes.count)
        return builder.shuffle_vector(first, undefined, every)

    return lanes(ary, offset), codegen


def _same_lanes(*values: Any) -> _Lanes | None:
    first = values[0]
    if isinstance(first, _Lanes) and all(v == first for v in values):
        return first
    return None


@intrinsic
def _vfma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    lanes = _same_lanes(a, b, c)
    if lanes is None:
        return None
    suffix = "v8f32" if lanes is f32x8 else "v4f64"

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        module = builder.module
        name = f"llvm.fma.{suffix}"
        fn = module.globals.get(name)
        if fn is None:
            fn = ir.Function(module, ir.FunctionType(lanes.vector, [lanes.vector] * 3), name=name)
        return builder.call(fn, args)

    return lanes(a, b, c), codegen


def _lanewise(operation: str) -> Any:
    # the intrinsic a `operation` b, lane by lane, for an IRBuilder method such as "fmul"
    @intrinsic
    def lanewise(typingctx: Any, a: Any, b: Any) -> Any:
        lanes = _same_lanes(a, b)
        if lanes is None:
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return getattr(builder, operation)(args[0], args[1])

        return lanes(a, b), codegen

    return lanewise


_vmul = _lanewise("fmul")
_vadd = _lanewise("fadd")


@intrinsic
def _vlane(typingctx: Any, value: Any, lane: Any) -> Any:
    if not (isinstance(value, _Lanes) and isinstance(lane, types.Integer)):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        index = builder.trunc(args[1], _INDEX) if args[1].type.width > 32 else args[1]
        return builder.extract_element(args[0], index)

    return value.dtype(value, lane), codegen


@intrinsic
def _vsplat(typingctx: Any, like: Any, value: Any) -> Any:
    lanes = _lanes_of(like)
    if lanes is None or not isinstance(value, types.Number):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        scalar = context.cast(builder, args[1], signature.args[1], lanes.dtype)
        undefined = ir.Constant(lanes.vector, ir.Undefined)
        first = builder.insert_element(undefined, scalar, ir.Constant(_INDEX, 0))
        every = ir.Constant(ir.VectorType(_INDEX, lanes.count), [0] * lanes.count)
        return builder.shuffle_vector(first, undefined, every)

    return lanes(like, value), codegen


@intrinsic
def _vindices(typingctx: Any, like: Any) -> Any:
    lanes = _lanes_of(like)
    if lanes is None:
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return ir.Constant(lanes.vector, [float(i) for i in range(lanes.count)])

    return lanes(like), codegen


@intrinsic
def _vselect_greater(typingctx: Any, x: Any, y: Any, a: Any, b: Any) -> Any:
    lanes = _same_lanes(x, y, a, b)
    if lanes is None:
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        greater = builder.fcmp_ordered(">", args[0], args[1])  # false where either is NaN
        return builder.select(greater, args[2], args[3])

    return lanes(x, y, a, b), codegen


class Lanes:
    """What mypy sees of a register value: the intrinsics exist in compiled code only."""


_Floats = npt.NDArray[np.floating[Any]]
vzeros = cast(Callable[[_Floats], Lanes], _vzeros)
"""``vzeros(like)``: a register of +0 in the lanes of ``like``'s dtype."""
vload = cast(Callable[[_Floats, int], Lanes], _vload)
"""``vload(ary, offset)``: ``ary.flat[offset : offset + lanes]``."""
vstore = cast(Callable[[_Floats, int, Lanes], None], _vstore)
"""``vstore(ary, offset, value)``: ``ary.flat[offset : offset + lanes] = value``."""
vbroadcast = cast(Callable[[_Floats, int], Lanes], _vbroadcast)
"""``vbroadcast(ary, offset)``: ``ary.flat[offset]`` in every lane."""
vfma = cast(Callable[[Lanes, Lanes, Lanes], Lanes], _vfma)
"""``vfma(a, b, c)``: ``a * b + c`` lane by lane, each rounded once (``llvm.fma``)."""
vmul = cast(Callable[[Lanes, Lanes], Lanes], _vmul)
"""``vmul(a, b)``: ``a * b`` lane by lane."""
vadd = cast(Callable[[Lanes, Lanes], Lanes], _vadd)
"""``vadd(a, b)``: ``a + b`` lane by lane."""
vlane = cast(Callable[[Lanes, int], float], _vlane)
"""``vlane(value, i)``: lane ``i`` of ``value`` as a scalar of its dtype."""
vsplat = cast(Callable[[_Floats, float], Lanes], _vsplat)
"""``vsplat(like, value)``: ``value`` in every lane of ``like``'s dtype."""
vindices = cast(Callable[[_Floats], Lanes], _vindices)
"""``vindices(like)``: the lane numbers 0, 1, ... as values of ``like``'s dtype."""
vselect_greater = cast(Callable[[Lanes, Lanes, Lanes, Lanes], Lanes], _vselect_greater)
"""``vselect_greater(x, y, a, b)``: lane by lane ``a if x > y else b`` (``b`` at a NaN)."""
