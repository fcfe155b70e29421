"""Eight single-precision lanes as one numba value: the vector type of the packed products.

numba has no vector type, and LLVM does not block a matrix product into registers by
itself: it vectorises the innermost loop and keeps the running sums in memory. A kernel
that holds a tile of the result in registers across the whole inner dimension (the way
BLAS micro-kernels are written) needs the tile's sums to be values. :data:`f32x8` is an
LLVM ``<8 x float>`` (one AVX register; two SSE registers where AVX is missing), and the
intrinsics below are the few operations such a kernel needs: zero, load, store,
broadcast, fused multiply-add, add and lane extraction.

The loads and stores take a C-contiguous float32 array and a flat element offset, and
check nothing: the caller keeps ``offset + 8`` within the array. They assume only
4-byte alignment.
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
    "add8",
    "broadcast8",
    "f32x8",
    "fma8",
    "lane8",
    "load8",
    "store8",
    "zeros8",
]

_LANES = 8
_VECTOR = ir.VectorType(ir.FloatType(), _LANES)
_INDEX = ir.IntType(32)


class F32x8(types.Type):
    """numba type of eight float32 lanes (an LLVM ``<8 x float>``)."""

    def __init__(self) -> None:
        super().__init__(name="f32x8")


f32x8 = F32x8()
"""The numba type instance of eight float32 lanes."""


@register_model(F32x8)
class _F32x8Model(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        super().__init__(dmm, fe_type, _VECTOR)  # type: ignore[no-untyped-call]


def _is_f32_array(ty: Any) -> bool:
    return isinstance(ty, types.Array) and ty.dtype == types.float32 and ty.layout == "C"


def _element(context: Any, builder: Any, aryty: Any, ary: Any, offset: Any) -> Any:
    # the address of the array's flat element `offset`
    data = context.make_array(aryty)(context, builder, ary).data
    return builder.gep(data, [offset])


def _vector_at(context: Any, builder: Any, aryty: Any, ary: Any, offset: Any) -> Any:
    element = _element(context, builder, aryty, ary, offset)
    return builder.bitcast(element, _VECTOR.as_pointer())


@intrinsic
def _zeros8(typingctx: Any) -> Any:
    """Eight lanes of +0."""

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return ir.Constant(_VECTOR, [0.0] * _LANES)

    return f32x8(), codegen


@intrinsic
def _load8(typingctx: Any, ary: Any, offset: Any) -> Any:
    """The eight elements ``ary.flat[offset : offset + 8]``."""
    if not (_is_f32_array(ary) and isinstance(offset, types.Integer)):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.load(_vector_at(context, builder, signature.args[0], *args), align=4)

    return f32x8(ary, offset), codegen


@intrinsic
def _store8(typingctx: Any, ary: Any, offset: Any, value: Any) -> Any:
    """``ary.flat[offset : offset + 8] = value``."""
    if not (_is_f32_array(ary) and isinstance(offset, types.Integer) and value == f32x8):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        target = _vector_at(context, builder, signature.args[0], args[0], args[1])
        builder.store(args[2], target, align=4)
        return context.get_dummy_value()

    return types.void(ary, offset, value), codegen


@intrinsic
def _broadcast8(typingctx: Any, ary: Any, offset: Any) -> Any:
    """``ary.flat[offset]`` in all eight lanes."""
    if not (_is_f32_array(ary) and isinstance(offset, types.Integer)):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        scalar = builder.load(_element(context, builder, signature.args[0], *args))
        undefined = ir.Constant(_VECTOR, ir.Undefined)
        first = builder.insert_element(undefined, scalar, ir.Constant(_INDEX, 0))
        lanes = ir.Constant(ir.VectorType(_INDEX, _LANES), [0] * _LANES)
        return builder.shuffle_vector(first, undefined, lanes)

    return f32x8(ary, offset), codegen


@intrinsic
def _fma8(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    """``a * b + c`` lane by lane, each rounded once (``llvm.fma``)."""
    if not (a == f32x8 and b == f32x8 and c == f32x8):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        module = builder.module
        name = "llvm.fma.v8f32"
        fn = module.globals.get(name)
        if fn is None:
            fn = ir.Function(module, ir.FunctionType(_VECTOR, [_VECTOR] * 3), name=name)
        return builder.call(fn, args)

    return f32x8(a, b, c), codegen


@intrinsic
def _add8(typingctx: Any, a: Any, b: Any) -> Any:
    """``a + b`` lane by lane."""
    if not (a == f32x8 and b == f32x8):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fadd(args[0], args[1])

    return f32x8(a, b), codegen


@intrinsic
def _lane8(typingctx: Any, value: Any, lane: Any) -> Any:
    """Lane ``lane`` (0–7) of ``value``, as a float32."""
    if not (value == f32x8 and isinstance(lane, types.Integer)):
        return None

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        index = builder.trunc(args[1], _INDEX) if args[1].type.width > 32 else args[1]
        return builder.extract_element(args[0], index)

    return types.float32(value, lane), codegen


class Lanes:
    """What mypy sees of an :data:`f32x8` value: the intrinsics exist in compiled code only."""


_F32 = npt.NDArray[np.float32]
zeros8 = cast(Callable[[], Lanes], _zeros8)
load8 = cast(Callable[[_F32, int], Lanes], _load8)
store8 = cast(Callable[[_F32, int, Lanes], None], _store8)
broadcast8 = cast(Callable[[_F32, int], Lanes], _broadcast8)
fma8 = cast(Callable[[Lanes, Lanes, Lanes], Lanes], _fma8)
add8 = cast(Callable[[Lanes, Lanes], Lanes], _add8)
lane8 = cast(Callable[[Lanes, int], float], _lane8)
