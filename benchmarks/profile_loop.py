"""Profile the compiled mission loop with perf, with numba's functions named.

numba writes no perf map, so perf shows its JIT code as bare addresses. This script does
four things:

1. It compiles the loop afresh, into a temporary numba cache. A library loaded from the
   cache keeps no LLVM module to read its functions from.
2. It warms the loop up.
3. It writes ``/tmp/perf-<pid>.map``, perf's convention for JIT symbols: every function of
   every compiled library, each sized up to the next one's address.
4. It then runs the loop long enough to be sampled.

Most of the loop is inlined into ``_run`` (docs/mission-loop.md), so by symbol the profile
shows ``_run``, the helpers LLVM left out of line, MuJoCo and libm.

    python benchmarks/profile_loop.py [--fleets 1] [--steps 200000] [--log-every 1] &
    perf record -F 4999 -p <pid> -- sleep 8   # once it prints "ready"
    perf report --no-children --sort symbol

The first compile takes ~2 min (nothing is reused from the project's cache).
"""

from __future__ import annotations

import argparse
import atexit
import gc
import os
import shutil
import tempfile
import time

os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="rover_mj-profile-")  # (before numba)

from bench_loop import fleet
from bench_physics import bench_terrain

from rover_mj.batch import BatchSimulation
from rover_mj.mjc import profiler_off
from rover_mj.scenario import scenario_from_dict


def perf_map(path: str) -> int:
    """Write perf's map of every compiled function in this process; returns how many."""
    from numba.core.registry import CPUDispatcher

    seen: set[tuple[int, str]] = set()
    for obj in gc.get_objects():
        if not isinstance(obj, CPUDispatcher):
            continue
        for cres in obj.overloads.values():
            lib = cres.library
            module = lib._final_module  # (None for a library loaded from a cache)
            if module is None:
                continue
            for fn in module.functions:
                if not fn.is_declaration:
                    address = lib.get_pointer_to_function(fn.name)
                    if address:
                        seen.add((address, fn.name))
    entries = sorted(seen)
    with open(path, "w") as out:
        for i, (address, name) in enumerate(entries):
            gap = entries[i + 1][0] - address if i + 1 < len(entries) else 0
            out.write(f"{address:x} {gap if 0 < gap < 1 << 20 else 4096:x} {name}\n")
    return len(entries)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fleets", type=int, default=1, help="fleets of 3 point masses")
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--log-every", type=int, default=1)
    args = ap.parse_args()
    # the temporary cache goes at exit; the map stays (perf report reads it afterwards)
    atexit.register(shutil.rmtree, os.environ["NUMBA_CACHE_DIR"], True)
    tm = bench_terrain()
    jobs = [(scenario_from_dict(fleet(3) | {"seed": i}), tm) for i in range(args.fleets)]
    batch = BatchSimulation(jobs)
    loop = batch.loop
    loop.begin((args.steps + 1000) * batch.plant.dt, log_every=args.log_every)
    with profiler_off():
        loop.run_to(1000)  # compiles and warms up
        n = perf_map(f"/tmp/perf-{os.getpid()}.map")
        print(f"ready: pid {os.getpid()}, {n} functions mapped", flush=True)
        t0 = time.perf_counter()
        loop.run_to(1000 + args.steps)
        wall = time.perf_counter() - t0
    print(f"{wall / args.steps * 1e6:.2f} us a step ({args.fleets} fleets of 3)")


if __name__ == "__main__":
    main()
