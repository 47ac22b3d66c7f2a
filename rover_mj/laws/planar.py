"""The planar norm of the per-step code, |(x, y)|, for compiled kernels and Python alike.

libm's ``hypot`` costs ~8 ns a call and the loop makes ~24 calls per fleet and step, 6.5 % of
a 100-fleet step (perf, docs/mission-loop.md). ``hypot`` guards the squares against overflow
and underflow, and that guard matters. Without it, an extreme force that a scenario may
give squares to inf, the saturation scales it to 0, and an unstable run goes on quietly
(tests/test_edges.py). So the norm here is ``sqrt(x*x + y*y)`` when that sum is a finite
normal number, and ``hypot`` otherwise: the same values as ``hypot`` at the extremes, NaN
and inf included, and elsewhere at most 1 ulp from it (measured over 200 000 pairs; the test
allows 2, the sum of both formulas' bounds). The guard's ``s < inf`` and NaN tests hold only
because the project compiles without fastmath (rover_mj.laws._jit): with numba's nnan and
ninf flags LLVM could fold them away.

The same formula in numpy (:func:`norm2_array`) or in Python floats gives the same bits:
IEEE multiply, add and sqrt, and no fused multiply-add, since numba does not contract
without fastmath. So the Python plant's step and the test oracles agree with the compiled
loop exactly.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit_hot

#: the smallest positive normal double: a sum of squares below it has lost bits
_TINY = float(np.finfo(np.float64).tiny)
_INF = math.inf


@njit_hot
def norm2(x: float, y: float) -> float:
    """|(x, y)| in the units of x and y: sqrt(x^2 + y^2), or hypot(x, y) when x^2 + y^2 is
    not a finite normal number (overflow, underflow, NaN, inf)."""
    s = x * x + y * y
    if _TINY <= s < _INF:
        return math.sqrt(s)
    return math.hypot(x, y)


@njit_hot
def _norm2_into(x: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:
    for i in range(x.shape[0]):
        out[i] = norm2(x[i], y[i])


def norm2_array(x: np.ndarray, y: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """:func:`norm2` elementwise over float64 arrays (broadcast), with numpy: the same bits.
    ``out`` as numpy's, and it may be ``x`` or ``y`` itself."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.ndim == 1 and x.shape == y.shape and (out is None or out.shape == x.shape):
        # (the per-step callers' case: the kernel itself, one call; numpy's ~10 calls on
        # a few elements cost ~20-50 us, most of the Python plant's read)
        r = np.empty_like(x) if out is None else out
        _norm2_into(x, y, r)  # (elementwise: out may be x or y)
        return r
    with np.errstate(all="ignore"):  # (the extremes: hypot's own cases, as the kernel)
        s = x * x + y * y
        bad = ~((s >= _TINY) & (s < _INF))
        fix = (np.hypot(np.broadcast_to(x, s.shape)[bad], np.broadcast_to(y, s.shape)[bad])
               if bad.any() else None)  # (before out is written: out may be x or y)
        r = np.sqrt(s, out=out)
    if s.ndim == 0:  # a 0-d input: numpy returns a scalar
        return np.asarray(fix[0] if fix is not None else r)
    if fix is not None:
        r[bad] = fix
    return r
