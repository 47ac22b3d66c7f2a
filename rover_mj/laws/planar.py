"""The planar norm of the per-step code, |(x, y)|, for compiled kernels and Python alike.

libm's ``hypot`` costs ~8 ns a call and the loop makes ~24 calls per fleet and step, 6.5 % of
a 100-fleet step (perf, docs/mission-loop.md). ``hypot`` guards the squares against overflow
and underflow, and that guard matters. Without it, an extreme force that a scenario may
give squares to inf, the saturation scales it to 0, and an unstable run goes on quietly
(tests/test_edges.py). So the norm here is ``sqrt(x*x + y*y)`` when that sum is a finite
normal number, and ``hypot`` otherwise: the same values as ``hypot`` at the extremes, NaN
and inf included, and within an ulp of it elsewhere.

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


def norm2_array(x: np.ndarray, y: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """:func:`norm2` elementwise, with numpy (the same bits); ``out`` as numpy's."""
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):  # (hypot's cases)
        s = x * x + y * y
        r = np.sqrt(s, out=out)
        bad = ~((s >= _TINY) & (s < _INF))
    if bad.any():
        r[bad] = np.hypot(np.broadcast_to(x, s.shape)[bad], np.broadcast_to(y, s.shape)[bad])
    return r
