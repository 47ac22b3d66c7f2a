"""The compiler for the hot laws: numba's ``njit``, cached on disk.

The laws are written as explicit loops over rovers inside ``@njit`` functions:
one compiled call per law instead of dozens of small numpy calls, which at fleet
sizes of a few rovers cost far more than the arithmetic (see README,
Dependencies). They stay pure functions of arrays, callable from Python and tests.
"""

from __future__ import annotations

import hashlib
import os
import weakref
from pathlib import Path

import numba
from numba import njit as _njit
from numba.core.typing.typeof import Purpose, typeof


def _source_hash() -> str:
    """A hash of every source file of the package."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


# numba's disk cache checks only the stamp of a function's own file, not of the functions it
# calls in other files: after an edit of rover_mj/rovers/point_mass_kernels.py the compiled
# loop in plant_kernel.py kept the old terrain law. So the cache lives in a folder named by
# a hash of the whole package's source: any edit recompiles everything (once, ~60 s), and
# an unchanged package reuses it. A NUMBA_CACHE_DIR set by the user is respected as it is.
if not os.environ.get("NUMBA_CACHE_DIR"):
    _base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    numba.config.CACHE_DIR = str(_base / "rover_mj" / "numba" / _source_hash())  # type: ignore[attr-defined]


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


def njit_inline(fn):
    """``njit_hot``, inlined into its compiled callers at numba's IR level.

    For the mission loop's stages and the per-fleet laws they call. A call between compiled
    functions passes each array argument as its whole struct (data pointer, shapes, strides,
    ...) on the stack: the loop pushed ~1650 words a step into its five stages (766 into the
    physics step alone), and a fleet's follower law ~220 more per fleet (read in the
    generated assembly); LLVM does not inline functions that large. Inlined, the caller's
    arrays are used in place: the 3-rover loop went from 5.1-5.8 to 3.8-3.9 us a step (bare
    ``mj_step`` 2.45 us; benchmarks/bench_loop.py). The function stays callable from Python
    and from tests. A call with more than 30 arguments cannot be inlined (CPython passes
    them as ``*args``), so the stages take the loop's state as tuples.
    """
    return _njit(cache=True, fastmath=False, nogil=True, _nrt=False, inline="always")(fn)


#: the dispatchers compile_once has compiled or found compiled in this process
_COMPILED: weakref.WeakSet = weakref.WeakSet()


def compile_once(dispatcher, args: tuple) -> None:
    """Compile ``dispatcher`` for ``args`` (its first call's arguments) under a file lock in
    numba's cache folder, unless this process has it already.

    The mission loop takes ~2 min to compile (docs/mission-loop.md, "Choices and limits").
    Processes that start together on a fresh cache (the test suite's workers and the CLI
    runs they start, a sweep's workers) each compiled it themselves, in parallel. Under
    the lock the first one compiles and writes the cache; the others wait for it and load
    the cache (~1 s), and the CPU they would have spent is left to other work. Without
    ``fcntl`` (Windows) it compiles without the lock.

    It runs each time the compiled loop hands back to Python (~1200 times in the paper
    mission), so it remembers what it did: numba's ``dispatcher.signatures`` hashes the
    loop's nested argument types each time it is read (~1.3 ms, 1.5 s a run under cProfile).
    """
    if dispatcher in _COMPILED:
        return
    if dispatcher.signatures:
        _COMPILED.add(dispatcher)
        return
    sig = tuple(typeof(a, Purpose.argument) for a in args)  # (as the dispatcher types a call)
    try:
        import fcntl

        folder = Path(numba.config.CACHE_DIR)  # type: ignore[attr-defined]
        folder.mkdir(parents=True, exist_ok=True)
        handle = open(folder / "compile.lock", "a")
    except (ImportError, OSError):
        dispatcher.compile(sig)
        _COMPILED.add(dispatcher)
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # (released when the file closes, or the process dies)
        dispatcher.compile(sig)  # (loads numba's disk cache if another process wrote it)
    _COMPILED.add(dispatcher)
