"""Benchmark: the physics layer (terrain lookup + terrain forces + saturation) against bare mj_step.

For 3, 30 and 300 point-mass rovers on a terrain map with several zones, times in
one run (same process, same world):
  bare  = mujoco.mj_step on the compiled world
  plant = Plant.step (saturation, terrain lookup, implicit Coulomb + viscous forces,
          mj_step2 + mj_step1)
and prints plant / bare (best of 7 interleaved blocks each: machine noise only adds
time, so the minimum is the cost). Target (issue 2): ratio <= 2 at 300 rovers.

    python benchmarks/bench_physics.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from rover_mj.plant import Plant
from rover_mj.scenario import scenario_from_dict
from rover_mj.terrain import terrain_from_dict


def bench_terrain():
    zones = []
    for i in range(4):
        zones.append({"name": f"rect{i}", "kind": "difficult", "mu": 0.2, "beta_s_per_m": 0.14,
                      "shape": "rectangle", "center_m": [10.0 * i, 5.0], "size_m": [6.0, 4.0],
                      "angle_deg": 15.0 * i})
    for i in range(3):
        zones.append({"name": f"circ{i}", "kind": "saturating", "mu": 0.3, "beta_s_per_m": 0.28,
                      "shape": "circle", "center_m": [12.0 * i, 30.0], "radius_m": 3.0})
    zones.append({"name": "poly", "kind": "difficult", "mu": 0.2, "beta_s_per_m": 0.14,
                  "shape": "polygon",
                  "vertices_m": [[0, 40], [20, 42], [30, 55], [10, 50], [0, 40]]})
    return terrain_from_dict({"default": {"name": "easy", "kind": "easy", "mu": 0.1,
                                          "beta_s_per_m": 0.07}, "zones": zones})


def timed(fn, steps: int, rounds: int = 1) -> float:
    """Seconds per call: the best of ``rounds`` blocks of ``steps`` calls (noise only adds)."""
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        best = min(best, (time.perf_counter() - t0) / steps)
    return best


def interleaved(bare, full, steps: int, rounds: int = 7) -> tuple[float, float]:
    """Best-of-rounds seconds per call of two functions, timed in alternating blocks."""
    b = f = float("inf")
    for _ in range(rounds):
        b = min(b, timed(bare, steps))
        f = min(f, timed(full, steps))
    return b, f


def bare_compiled(m, d):
    """``steps -> None``: ``steps`` bare mj_step calls from compiled code (by address, as the
    mission loop calls MuJoCo): the physical limit without the Python bindings' per-call cost."""
    import ctypes

    from numba import njit

    from rover_mj.cabi import call_mj
    from rover_mj.mjc import _library

    fn = ctypes.cast(_library().mj_step, ctypes.c_void_p).value
    ma, da = m._address, d._address

    @njit
    def run(n, fn, ma, da):
        for _ in range(n):
            call_mj(fn, ma, da)

    run(1, fn, ma, da)
    return lambda steps: run(steps, fn, ma, da)


def loop_against_bare(loop, m, d, block: int, rounds: int = 7) -> tuple[float, float, float]:
    """Seconds per step, best of ``rounds`` alternating blocks of ``block`` steps, of bare
    mj_step from Python, bare mj_step from compiled code and the mission loop
    (``loop.run_to``), each on its own copy of the world's state (the bare steps run on a
    copy, so the loop's fleet keeps its own trajectory)."""
    return against_bare(m, d, block, lambda: loop.run_to(loop.k + block), rounds)


def against_bare(m, d, steps: int, run, rounds: int = 7) -> tuple[float, float, float]:
    """Seconds per step, best of ``rounds`` alternations, of ``steps`` bare mj_step from
    Python, as many from compiled code (both on a copy of ``d``) and ``run()`` (which runs
    the loop ``steps`` steps)."""
    d2 = mujoco.MjData(m)
    mujoco.mj_copyData(d2, m, d)
    fast = bare_compiled(m, d2)
    b = c = f = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(m, d2)
        b = min(b, (time.perf_counter() - t0) / steps)
        t0 = time.perf_counter()
        fast(steps)
        c = min(c, (time.perf_counter() - t0) / steps)
        t0 = time.perf_counter()
        run()
        f = min(f, (time.perf_counter() - t0) / steps)
    return b, c, f


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    tm = bench_terrain()
    print(f"{'rovers':>7} {'bare mj_step (us)':>18} {'plant step (us)':>16} {'ratio':>6}")
    for n in (3, 30, 300):
        rovers = [{"name": f"r{i}", "start_xy_m": [2.0 * (i % 20), 2.0 * (i // 20)]}
                  for i in range(n)]
        sc = scenario_from_dict({"rovers": rovers, "formation": {"shape": "column", "spacing_m": 1.0}})
        plant = Plant.from_scenario(sc, tm)
        m, d = plant.model, plant.data
        rng = np.random.default_rng(0)
        force = rng.uniform(-60, 60, size=(n, 2))
        timed(lambda: plant.step(force), 200)  # warm-up
        bare, full = interleaved(lambda: mujoco.mj_step(m, d), lambda: plant.step(force),
                                 args.steps // 5)
        print(f"{n:>7} {bare * 1e6:>18.1f} {full * 1e6:>16.1f} {full / bare:>6.2f}")


if __name__ == "__main__":
    from rover_mj.mjc import profiler_off

    with profiler_off():  # bare mj_step as the loop steps: MuJoCo's profiler off
        main()
