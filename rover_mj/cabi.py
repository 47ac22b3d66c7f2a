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


def _loader(nb_type, ir_type, what: str):
    """An intrinsic that loads ``what`` at an address (one per C type below)."""

    def load(typingctx, addr):  # noqa: ARG001 - numba's intrinsic signature
        sig = nb_type(types.int64)

        def codegen(context, builder, signature, args):  # noqa: ARG001
            return builder.load(builder.inttoptr(args[0], ir_type.as_pointer()))

        return sig, codegen

    load.__doc__ = f"The {what} at address ``addr``."
    return intrinsic(load)


load_i32 = _loader(types.int32, ir.IntType(32), "C ``int``")  # type: ignore[no-redef]
load_i64 = _loader(types.int64, ir.IntType(64), "64-bit integer (a pointer)")  # type: ignore[no-redef]
load_f64 = _loader(types.float64, ir.DoubleType(), "C ``double``")  # type: ignore[no-redef]
