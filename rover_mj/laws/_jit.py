"""The compiler for the hot laws: numba's ``njit``, cached on disk.

The laws are written as explicit loops over rovers inside ``@njit`` functions:
one compiled call per law instead of dozens of small numpy calls, which at fleet
sizes of a few rovers cost far more than the arithmetic (see README,
Dependencies). They stay pure functions of arrays, callable from Python and tests.
"""

from __future__ import annotations

from numba import njit as _njit


def njit(fn):
    """``numba.njit`` with the project's settings: cached, IEEE arithmetic (no fastmath)."""
    return _njit(cache=True, fastmath=False, nogil=True)(fn)


def njit_hot(fn):
    """``njit`` for the mission loop's per-step code, without numba's reference counting.

    These functions allocate nothing (numba refuses to compile one that does); they only take
    and slice arrays their caller owns, so counting references to those views buys nothing.
    It cost about a third of the compiled loop's time: an atomic increment and decrement of
    the parent array's count per view (measured with perf on the Monte Carlo's batches).
    """
    return _njit(cache=True, fastmath=False, nogil=True, _nrt=False)(fn)
