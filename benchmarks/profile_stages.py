"""Where a step of the compiled mission loop goes, stage by stage, with the CPU's cycle counter.

perf cannot split the loop: its stages are inlined into ``_run`` (docs/mission-loop.md). This
script compiles an instrumented copy instead. It takes the source of ``fleet_loop._run``,
``plant_kernel.physics_step`` and ``fleet_loop._post``, inserts reads of the cycle counter
(LLVM's ``readcyclecounter``) at the lines named below, and compiles the copies beside the
real ones (nothing of the package is changed). It then runs K fleets of the bench_loop fleet
of 3 and prints microseconds a step per stage, per physics part and per section of
``_post``.

    python benchmarks/profile_stages.py [--fleets 100] [--steps 3000] [--log-every 10]

Each counter read costs ~10 ns and the CPU runs ahead of it, so a short section is charged
more than it costs, and some of its cost lands in its neighbour; the stages' sum is a little
above the uninstrumented loop. A marker that is no longer in the source stops the script:
edit the lists below with the code. The first run compiles for ~2 min (no cache).
"""

from __future__ import annotations

import argparse
import inspect
import textwrap
import time

import numpy as np
from bench_loop import fleet
from bench_physics import bench_terrain
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

import rover_mj.fleet_loop as fl
import rover_mj.plant_kernel as pk
from rover_mj.batch import BatchSimulation
from rover_mj.mjc import profiler_off
from rover_mj.scenario import scenario_from_dict

STAGES = ("top: sensing, log 'before', _pre", "_post", "physics", "_after", "log 'after', stops")
#: physics_step's lines after which a part ends (its statements at the top level)
PHYSICS = ("_point_mass_actuate(", "_wheeled_actuate(", "call_mj(abi[_STEP2]", "snap_kernel(",
           "call_mj(abi[_STEP1]", "_point_mass_read(", "_wheeled_read(", "speed[i] = norm2",
           "grade_kernel(", "_lookup_kernel(", "beta[i] = beta_tab")
#: _post's lines before which a section ends (the comment names the section)
POST = (("cap = dn_arr.shape[1]", "friction on a slope"),
        ("v_t, w_t = FF[k, F_V_T]", "a fleet's top, ladder (+ true error)"),
        ("# speed regulator", "route"), ("if FB[k, FB_IMPASSABLE] or FB[k, FB_HALT]", "regulator"),
        ("# command shaper", "impassable, waiting, lambda"), ("# leader: PI", "command shaper"),
        ("for j in range(2):\n            f_desired[r0, j]", "leader PI"),
        ("seq = FI[k, FI_DN_SEQ]", "leader force"), ("for o in range(a, b):", "down-link send"),
        ("total, heard = 0.0, False", "down-link draws"), ("m = msg_lead[o:o + 1]", "delivery"),
        ("m_r0, m_v0, m_f0 = ", "extrapolation"), ("ge = o + gs", "slot geometry"),
        ("heard = True", "follower law"), ("if heard:", "follower forces"))


@intrinsic
def _cycles(typingctx):  # noqa: ARG001 - numba's intrinsic signature
    def codegen(context, builder, signature, args):  # noqa: ARG001
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(64), []),
                                            "llvm.readcyclecounter")
        return builder.call(fn, [])
    return types.int64(), codegen


def _source(fn) -> str:
    return textwrap.dedent(inspect.getsource(fn.py_func)).split("\n", 1)[1]  # (no decorator)


def _replace(src: str, old: str, new: str) -> str:
    if src.count(old) != 1:
        raise SystemExit(f"profile_stages: {old!r} is not once in the source; update the script")
    return src.replace(old, new)


def _mark_before(src: str, marker: str, text: str) -> str:
    """Insert ``text`` before the line holding ``marker``, at that line's indent."""
    if src.count(marker) != 1:
        raise SystemExit(f"profile_stages: {marker!r} is not once in the source; update the script")
    i = src.index(marker)
    start = src.rindex("\n", 0, i) + 1
    return src[:start] + src[start:i] + text + "\n" + src[start:]


def _compile(src: str, module, name: str, extra: dict, inline: bool):
    ns = dict(vars(module)) | extra | {"_cycles": _cycles}
    exec(compile(src, f"<instrumented {name}>", "exec"), ns)
    return njit(_nrt=False, nogil=True, inline="always" if inline else "never")(ns[name])


def instrumented():
    """The instrumented ``_run``: (fn, its extra trailing arguments)."""
    src = _replace(_source(pk.physics_step), "elev: tuple) -> bool:",
                   "elev: tuple, acc_p: np.ndarray) -> bool:")
    src = _replace(src, "    m, d = abi[_MODEL], abi[_DATA]\n",
                   "    m, d = abi[_MODEL], abi[_DATA]\n    last = _cycles()\n")
    for j, marker in enumerate(PHYSICS):
        hits = [ln for ln in src.split("\n") if marker in ln]
        if len(hits) != 1:
            raise SystemExit(f"profile_stages: {marker!r} is not once in the source; "
                             "update the script")
        line = hits[0]
        end = src.index(line) + len(line)
        while src[end + 1:].startswith("        "):  # (the rest of a multi-line call or block)
            end = src.index("\n", end + 1)
        src = src[:end] + f"\n    now = _cycles(); acc_p[{j}] += now - last; last = now" + src[end:]
    physics = _compile(src, pk, "physics_step", {}, True)

    src = _replace(_source(fl._post), "grades: tuple) -> int:",
                   "grades: tuple, acc_q: np.ndarray) -> int:")
    src = _mark_before(src, "status = 0", "last = _cycles()")
    for j, (marker, _) in enumerate(POST):
        src = _mark_before(src, marker, f"now = _cycles(); acc_q[{j}] += now - last; last = now")
    post = _compile(src, fl, "_post", {}, True)

    src = _replace(_source(fl._run), "grades: tuple) -> int:",
                   "grades: tuple, acc: np.ndarray, acc_p: np.ndarray,\n"
                   "         acc_q: np.ndarray) -> int:")
    src = _replace(src, "    while True:\n        stage, k = LI[L_STAGE], LI[L_K]\n",
                   "    last = _cycles()\n    prev = LI[L_STAGE]\n    while True:\n"
                   "        stage, k = LI[L_STAGE], LI[L_K]\n        now = _cycles()\n"
                   "        acc[prev] += now - last\n        last, prev = now, stage\n")
    src = _replace(src, "zones, tables, geoms, elev)\n", "zones, tables, geoms, elev, acc_p)\n")
    src = _replace(src, "f_desired, work, grades)\n", "f_desired, work, grades, acc_q)\n")
    src = _replace(src, "                _log_before(", "                t_log = _cycles()\n"
                   "                _log_before(")
    src = _replace(src, "                            grades[5])\n",
                   "                            grades[5])\n"
                   "                acc[5] += _cycles() - t_log\n")
    run = _compile(src, fl, "_run", {"physics_step": physics, "_post": post}, False)
    return run


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fleets", type=int, default=100, help="fleets of 3 point masses")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--log-every", type=int, default=10)
    args = ap.parse_args()
    run = instrumented()
    acc, acc_p, acc_q = np.zeros(6, np.int64), np.zeros(len(PHYSICS), np.int64), np.zeros(
        len(POST), np.int64)
    tm = bench_terrain()
    batch = BatchSimulation([(scenario_from_dict(fleet(3) | {"seed": i}), tm)
                             for i in range(args.fleets)])
    loop = batch.loop
    fl._run = lambda *a: run(*a, acc, acc_p, acc_q)  # (this process only)
    fl.compile_once = lambda *_: None  # (the instrumented copy compiles on its first call)
    clock = njit(lambda: _cycles())
    loop.begin((args.steps + 500) * batch.plant.dt, log_every=args.log_every)
    with profiler_off():
        loop.run_to(500)  # compiles, warms up, gets the fleets moving
        for a in (acc, acc_p, acc_q):
            a[:] = 0
        c0, t0 = clock(), time.perf_counter()
        loop.run_to(500 + args.steps)
        wall, c1 = time.perf_counter() - t0, clock()
    us = 1e6 / ((c1 - c0) / wall) / args.steps  # us a step per counted cycle
    print(f"{args.fleets} fleets of 3, logged every {args.log_every}: "
          f"{wall / args.steps * 1e6:.1f} us a step (instrumented)")
    for name, c in zip(STAGES, acc[:5], strict=True):
        print(f"  {name:40s} {c * us:8.2f} us")
    print(f"    of which the log's 'before' fields   {acc[5] * us:8.2f} us")
    print("  physics_step, ending after:")
    for marker, c in zip(PHYSICS, acc_p, strict=True):
        print(f"    {marker:38s} {c * us:8.2f} us")
    print("  _post, by section:")
    for (_, name), c in zip(POST, acc_q, strict=True):
        print(f"    {name:38s} {c * us:8.2f} us")


if __name__ == "__main__":
    main()
