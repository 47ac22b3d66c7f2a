"""Calls into MuJoCo's C library from compiled (numba) code, by address.

The compiled mission loop steps the world without returning to Python: it calls
``mj_step1``/``mj_step2`` of the wheel's ``libmujoco`` through their addresses and reads
a few scalar fields of ``mjData`` (time, contact count, contact list) at byte offsets.
Every address and offset is a run-time argument (found and checked by
:mod:`rover_mj.mjc`, which is the only module that asks MuJoCo for them), so the compiled
code holds no process-specific constant and numba can cache it on disk.

No ``import mujoco`` here: these are four LLVM instructions each.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

if TYPE_CHECKING:  # what compiled code sees (numba supplies the typing context itself)
    def call_mj(fn: int, m: int, d: int) -> None: ...
    def load_i32(addr: int) -> int: ...
    def load_i64(addr: int) -> int: ...
    def load_f64(addr: int) -> float: ...


@intrinsic  # type: ignore[no-redef]
def call_mj(typingctx, fn, m, d):  # noqa: ARG001 - numba's intrinsic signature
    """``fn(m, d)`` for a C function ``void fn(const mjModel*, mjData*)`` at address ``fn``."""
    sig = types.void(types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic  # type: ignore[no-redef]
def load_i32(typingctx, addr):  # noqa: ARG001
    """The C ``int`` at address ``addr``."""
    sig = types.int32(types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        return builder.load(builder.inttoptr(args[0], ir.IntType(32).as_pointer()))

    return sig, codegen


@intrinsic  # type: ignore[no-redef]
def load_i64(typingctx, addr):  # noqa: ARG001
    """The 64-bit integer (a pointer) at address ``addr``."""
    sig = types.int64(types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        return builder.load(builder.inttoptr(args[0], ir.IntType(64).as_pointer()))

    return sig, codegen


@intrinsic  # type: ignore[no-redef]
def load_f64(typingctx, addr):  # noqa: ARG001
    """The C ``double`` at address ``addr``."""
    sig = types.float64(types.int64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        return builder.load(builder.inttoptr(args[0], ir.DoubleType().as_pointer()))

    return sig, codegen
