"""Where the compiled loop finds MuJoCo: function addresses and mjData field offsets.

Part of the plant layer (with :mod:`rover_mj.plant`): the only other module that asks
MuJoCo for anything. :func:`abi` returns, for one (MjModel, MjData) pair, the int64 array
the compiled loop uses with :mod:`rover_mj.cabi`:

    [mj_step1, mj_step2, model, data, off_time, off_ncon, off_contact,
     contact_stride, off_geom1, off_geom2, off_warning, warning_stride, n_warning]

The offsets are not hard-coded from a header: they are found once per process on small
probe worlds (a field is written through the bindings and looked for in the struct's
memory, twice, with different values) and each must be found exactly once, so a MuJoCo
whose layout differs fails loudly here instead of reading the wrong bytes. The contact
list of a probe with two contacts must then agree with the bindings' ``data.contact``.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import threading
import typing

import mujoco
import numpy as np

#: fields of mjData are looked for within this many bytes after ``solver_niter``
_SEARCH_BYTES = 4096

A_STEP1, A_STEP2, A_MODEL, A_DATA = 0, 1, 2, 3
A_OFF_TIME, A_OFF_NCON, A_OFF_CONTACT = 4, 5, 6
A_CONTACT_STRIDE, A_OFF_GEOM1, A_OFF_GEOM2 = 7, 8, 9
A_OFF_WARNING, A_WARNING_STRIDE, A_N_WARNING = 10, 11, 12
ABI_LEN = 13


def _library() -> ctypes.CDLL:
    here = os.path.dirname(mujoco.__file__)
    names = sorted(f for f in os.listdir(here) if f.startswith("libmujoco.so"))
    if not names:
        raise RuntimeError(f"no libmujoco.so* beside the mujoco package ({here})")
    return ctypes.CDLL(os.path.join(here, names[-1]))


def _find(base: int, start: int, ctype, value) -> list[int]:
    size = ctypes.sizeof(ctype)
    first = start + (-start) % size
    return [o for o in range(first, start + _SEARCH_BYTES, size)
            if ctype.from_address(base + o).value == value]


def _unique(base: int, start: int, ctype, setter, values) -> int:
    """The one offset where each of ``values`` appears after ``setter(value)``."""
    hits = None
    for v in values:
        setter(v)
        found = set(_find(base, start, ctype, v))
        hits = found if hits is None else hits & found
    if hits is None or len(hits) != 1:
        raise RuntimeError(f"mjData layout: expected one offset, found {sorted(hits or ())}")
    return hits.pop()


@functools.lru_cache(maxsize=1)
def _time_callback() -> ctypes.c_void_p:
    """MuJoCo's global ``mjcb_time`` (the profiler's clock), as a settable pointer."""
    return ctypes.c_void_p.in_dll(_library(), "mjcb_time")


_PROFILER: dict[str, typing.Any] = {"depth": 0, "saved": None}
_PROFILER_LOCK = threading.Lock()


@contextlib.contextmanager
def profiler_off() -> typing.Iterator[None]:
    """MuJoCo's profiler off for the block, then as it was.

    The Python bindings install a clock as ``mjcb_time`` when they load. With it set, each
    ``mj_step`` times its stages into ``mjData.timer``: about 20 clock reads a step, ~0.8
    us of a 3.3 us step of three point masses. The mission loop never reads
    ``mjData.timer``, so it steps with the clock unset (docs/mission-loop.md, "MuJoCo's
    profiler"). The pointer is global to the process: a viewer's profiler shows no timings
    while a run steps. Counted: with runs in several threads (dask's threaded workers) the
    clock comes back when the last of them returns."""
    cb = _time_callback()
    with _PROFILER_LOCK:
        if _PROFILER["depth"] == 0:
            _PROFILER["saved"] = cb.value
            cb.value = None
        _PROFILER["depth"] += 1
    try:
        yield
    finally:
        with _PROFILER_LOCK:
            _PROFILER["depth"] -= 1
            if _PROFILER["depth"] == 0:
                cb.value = _PROFILER["saved"]


@functools.lru_cache(maxsize=1)
def _layout() -> tuple[int, ...]:
    """(step1, step2, off_time, off_ncon, off_contact, stride, off_g1, off_g2, off_warning,
    warning_stride, n_warning), found on probe worlds and checked."""
    lib = _library()
    # a function's address is never NULL, so .value is an int
    step1 = typing.cast(int, ctypes.cast(lib.mj_step1, ctypes.c_void_p).value)
    step2 = typing.cast(int, ctypes.cast(lib.mj_step2, ctypes.c_void_p).value)
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='plane' size='5 5 .1'/>"
        "<body pos='0 0 .1'><freejoint/><geom size='.1'/></body>"
        "<body pos='1 0 .1'><freejoint/><geom type='box' size='.1 .1 .1'/></body>"
        "</worldbody></mujoco>")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    base = d._address
    start = d.solver_niter.ctypes.data - base
    ncon, time = d.ncon, d.time

    def set_ncon(v):
        d.ncon = v

    def set_time(v):
        d.time = v

    off_ncon = _unique(base, start, ctypes.c_int32, set_ncon, (0x3A5C91B7, 0x1D2E4F61))
    d.ncon = ncon
    off_time = _unique(base, start, ctypes.c_double, set_time, (98765.4321, -1.25e-7))
    d.time = time
    if d.ncon < 2:
        raise RuntimeError("mjData layout probe: expected contacts")
    g1, g2 = d.contact.geom1, d.contact.geom2
    stride = int(g1.strides[0])
    # the pointer field d->contact holds the address of contact[0]. MuJoCo puts the contacts
    # at the start of the arena, so the arena pointer (after time, energy[2] and buffer) has
    # the same value: it is left out, and the contact field must then be found exactly once
    arena = off_time + 8 * 4
    off_g1 = None
    for cand in range(0, stride, 4):
        first = g1.ctypes.data - cand
        hits = [h for h in _find(base, start, ctypes.c_uint64, first) if h != arena]
        if hits:
            if len(hits) != 1:
                raise RuntimeError(f"mjData layout: the contact list pointer at {hits}")
            off_g1, off_contact = cand, hits[0]
            break
    if off_g1 is None:
        raise RuntimeError("mjData layout: the contact list pointer was not found")
    off_g2 = off_g1 + (g2.ctypes.data - g1.ctypes.data)
    ptr = ctypes.c_uint64.from_address(base + off_contact).value
    for i in range(d.ncon):
        a = ctypes.c_int32.from_address(ptr + i * stride + off_g1).value
        b = ctypes.c_int32.from_address(ptr + i * stride + off_g2).value
        if (a, b) != (int(g1[i]), int(g2[i])):
            raise RuntimeError("mjData layout: contact geoms disagree with the bindings")
    w = d.warning.number
    off_warning = w.ctypes.data - base
    return (step1, step2, off_time, off_ncon, off_contact, stride, off_g1, off_g2,
            off_warning, int(w.strides[0]), int(w.shape[0]))


def abi(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The (ABI_LEN,) int64 array of addresses and offsets for the compiled loop (see the
    module docstring). ``model`` and ``data`` must outlive every compiled call given it."""
    s1, s2, ot, on, oc, stride, g1, g2, ow, ws, nw = _layout()
    out = np.array([s1, s2, model._address, data._address, ot, on, oc, stride, g1, g2, ow, ws,
                    nw], dtype=np.int64)
    assert out.shape == (ABI_LEN,)
    return out
