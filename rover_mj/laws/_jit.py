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
