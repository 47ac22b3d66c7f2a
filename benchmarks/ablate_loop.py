"""What each part of the compiled mission loop costs, by taking it out.

``profile_stages.py`` charges each section the cycles between two counter reads, and the
reads keep LLVM from moving code across them: short sections come out too dear (the 3-rover
follower law 0.39 us a step there, 0.35 us here). This script instead compiles copies of
``fleet_loop._run`` and ``fleet_loop._post`` with one part skipped at run time (behind a
test on gravity that is always false, so the code stays in the function) and times each
copy against an unchanged copy compiled the same way, alternated, best of five. The fleets
run on without the part (a skipped law leaves its last force in place), so a difference is
that part's cost, not a result.

Variants: ``base`` (unchanged), ``no_log`` (no log rows), ``log_row0`` (every row written
to row 0, in cache: the log's memory traffic is base - log_row0), ``no_post`` (no slots,
regulator, leader PI, down-link or follower law), ``no_after`` (no estimator integration
or monitors), ``no_follower`` (no follower law), ``follower_call`` (the follower law called,
not inlined), ``follower_group`` (called through a function that takes the whole arrays and
the group's rows, and slices them itself: 18 arguments instead of 29), ``log_rowview``
(each log helper writes through a 1-D view of its row).

    python benchmarks/ablate_loop.py [--fleets 1] [--variants base no_log ...]

Each copy compiles for ~1 min (nothing is cached); nothing of the package is changed.
"""

from __future__ import annotations

import argparse
import time

from bench_loop import fleet
from bench_physics import bench_terrain
from numba import njit
from profile_stages import _compile, _replace, _source

import rover_mj.fleet_laws as fla
import rover_mj.fleet_loop as fl
from rover_mj.batch import BatchSimulation
from rover_mj.mjc import profiler_off
from rover_mj.scenario import scenario_from_dict

VARIANTS = ("base", "no_log", "log_row0", "no_post", "no_after", "no_follower",
            "follower_call", "follower_group", "log_rowview")
NEVER = " and g < 0.0"  # (gravity is positive: the part is compiled, never run)
GROUP_SRC = """
def _follower_group(m, q, q_d, q_dd, xy, v, heading, theta, OF, mu, beta, rates, w3, g, o, ge,
                    r, r0):
    gs = ge - o
    follower_kernel(m[:, 0:2], m[:, 2:4], m[:, 4:6], m[:, 6], m[0, 11] != 0.0, m[:, 9:11], q,
                    q_d, q_dd, xy[r:r + gs], v[r:r + gs], heading[r:r + gs], theta[o:ge],
                    OF[o:ge, O_K], OF[o:ge, O_C], OF[o:ge, O_P], g, mu[r:r + gs],
                    mu[r0:r0 + 1], beta[r:r + gs], beta[r0:r0 + 1], OF[o:ge, O_F_ND:O_F_ND + 2],
                    OF[o:ge, O_E:O_E + 2], OF[o:ge, O_E_DOT:O_E_DOT + 2], OF[o:ge, O_V],
                    OF[o:ge, O_V_DOT], rates[o:ge], OF[o:ge, O_TRUE_ERR], w3)
"""
ROWVIEW_SRC = """
def _put1(buf, row, off, src):
    b = buf[row]
    for i in range(src.shape[0]):
        b[off + i] = src[i]


def _put2(buf, row, off, src):
    b = buf[row]
    w = src.shape[1]
    for i in range(src.shape[0]):
        for j in range(w):
            b[off + i * w + j] = src[i, j]


def _put_col(buf, row, off, src, col, width):
    b = buf[row]
    for i in range(src.shape[0]):
        for j in range(width):
            b[off + i * width + j] = src[i, col + j]
"""
RUN_SRC, POST_SRC = _source(fl._run), _source(fl._post)  # (before main replaces fl._run)


def variant(name: str):
    """The loop ``_run`` with the part ``name`` skipped."""
    rs, ps, extra, rs_extra = RUN_SRC, POST_SRC, {}, {}
    if name == "no_log":
        rs = _replace(rs, "            if logged:  # (row", f"            if logged{NEVER}:  # (row")
        rs = _replace(rs, "            if k % LI[L_LOG_EVERY] == 0:\n                _log_after(",
                      f"            if k % LI[L_LOG_EVERY] == 0{NEVER}:\n                _log_after(")
    elif name == "log_row0":
        for fn in ("_log_before", "_log_after"):
            rs = _replace(rs, f"{fn}(log, log_off, LI[L_ROW] - LI[L_ROW_BASE],",
                          f"{fn}(log, log_off, 0,")
    elif name in ("no_post", "no_after"):
        call = name[3:]
        rs = _replace(rs, f"            status = _{call}(",
                      f"            status = 0 if g > 0.0 else _{call}(")
    elif name == "no_follower":
        ps = _replace(ps, "            follower_kernel(m_r0,",
                      "            if g < 0.0: follower_kernel(m_r0,")
    elif name == "follower_call":
        extra = {"follower_kernel": njit(_nrt=False, nogil=True, inline="never")(
            fla.follower_kernel.py_func)}
    elif name == "follower_group":
        old = ps[ps.index("            follower_kernel(m_r0,"):ps.index("work[3])\n") + 9]
        ps = _replace(ps, old, "            _follower_group(m, q, q_d, q_dd, xy, v, heading, theta, OF, mu,"
                      " beta, rates, work[3], g, o, ge, r, r0)\n")
        extra = {"_follower_group": _compile(GROUP_SRC, fl, "_follower_group", {}, False)}
    elif name == "log_rowview":
        puts = {fn: _compile(ROWVIEW_SRC, fl, fn, {}, True) for fn in ("_put1", "_put2", "_put_col")}
        rs_extra = {fn: _compile(_source(getattr(fl, fn)), fl, fn, puts, True)
                    for fn in ("_log_before", "_log_after")}
    elif name != "base":
        raise SystemExit(f"ablate_loop: no variant {name!r}; one of {', '.join(VARIANTS)}")
    post = _compile(ps, fl, "_post", extra, True)
    return _compile(rs, fl, "_run", {"_post": post} | rs_extra, False)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fleets", type=int, default=1, help="fleets of 3 point masses")
    ap.add_argument("--variants", nargs="+", default=["base", "no_log", "log_row0", "no_post",
                                                      "no_after", "no_follower"])
    args = ap.parse_args()
    names = ["base"] + [n for n in args.variants if n != "base"]
    log_every = 1 if args.fleets == 1 else 10  # (as bench_loop and bench_batch log)
    steps = 20000 if args.fleets == 1 else 2000
    tm = bench_terrain()
    fl.compile_once = lambda *_: None  # (each copy compiles on its first call)

    def warm_loop():
        batch = BatchSimulation([(scenario_from_dict(fleet(3) | {"seed": i}), tm)
                                 for i in range(args.fleets)])
        loop = batch.loop
        loop.begin((600 + steps) * batch.plant.dt, log_every=log_every)
        loop.run_to(500)  # (the fleets get moving)
        return loop

    runs, best = {}, dict.fromkeys(names, float("inf"))
    with profiler_off():
        for n in names:
            t0 = time.perf_counter()
            runs[n] = fl._run = variant(n)
            warm_loop()
            print(f"{n} compiled in {time.perf_counter() - t0:.0f} s", flush=True)
        for _ in range(5):
            for n in names:
                fl._run = runs[n]
                loop = warm_loop()
                t0 = time.perf_counter()
                loop.run_to(500 + steps)
                best[n] = min(best[n], (time.perf_counter() - t0) / steps)
    print(f"{args.fleets} fleets of 3, logged every {log_every}, best of 5 (us a step):")
    for n in names:
        print(f"  {n:14s} {best[n] * 1e6:9.3f}   base - this {(best['base'] - best[n]) * 1e6:+8.3f}")


if __name__ == "__main__":
    main()
