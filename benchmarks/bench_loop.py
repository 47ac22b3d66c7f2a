"""Benchmark: the mission loop (rover_mj.fleet_loop) against bare mj_step of the same world.

The loop's step: mission timeline and shaping, leader PI, the message channel, followers'
adaptive laws and estimators, saturation, terrain lookup and forces, mj_step2 + mj_step1, the
monitors (formation error, Lyapunov functions) and the log row; all inside one compiled call
per block of steps (``FleetLoop.run_to``). Fleets of 3, 30 and 300 rovers in a column on a
terrain map with zones, one fleet each, logged every step. Printed, measured in one run:
bare ``mj_step`` from Python, bare ``mj_step`` from compiled code (the physical limit), the
loop, and the loop's ratio to each. Target (issue 13): <= 1.5x at 3 rovers.

Two ways of running the loop are measured:

* ``run_to``: the compiled loop alone, writing a whole log (the Python API's runs, the
  experiment scripts). Each new log page is zeroed by the kernel on first touch (~0.9 us a
  step at 3 rovers, 800 bytes a row).
* ``bounded``: a whole run as ``rover-mj run`` runs it (``Simulation.run(bounded=True)``):
  the loop writes a sliding window that the digest reads in its own thread, so the log's
  pages are reused. It is timed from the call to its return, and bare ``mj_step`` takes as
  many steps from the same state.

    python benchmarks/bench_loop.py [--steps 3000]
"""

from __future__ import annotations

import argparse

from bench_physics import bench_terrain, loop_against_bare

from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation


def fleet(n: int) -> dict:
    rovers = [{"name": "leader", "mass_kg": 45.0, "f_max_n": 90.0, "start_xy_m": [0.0, 0.0]}]
    rovers += [{"name": f"f{i}", "mass_kg": 30.0, "f_max_n": 45.0, "k_s2": 36.0, "c_s1": 24.0,
                "p_s1": 2.25, "start_xy_m": [0.0, -1.0 * i]} for i in range(1, n)]
    return {"rovers": rovers, "formation": {"shape": "column", "spacing_m": 1.0},
            "phases": [{"kind": "straight", "duration_s": 1000.0, "speed_m_s": 1.0}]}


def report(label: str, loop, plant, steps: int, log_every: int = 1) -> float:
    """Warm up ``loop`` (500 steps), then print one line of timings against bare mj_step;
    returns the loop's seconds per step."""
    rounds, block = 7, max(steps // 7, 50)
    loop.begin((600 + rounds * block) * plant.dt, log_every=log_every)
    loop.run_to(500)  # warm-up (loads the compiled code), the fleet gets moving
    bare, fast, full = loop_against_bare(loop, plant.model, plant.data, block, rounds)
    print(f"{label:>22} {bare * 1e6:>9.2f} {fast * 1e6:>9.2f} {full * 1e6:>9.2f} "
          f"{full / bare:>9.2f} {full / fast:>9.2f}")
    return full


def header() -> None:
    print(f"{'':>22} {'bare py':>9} {'bare jit':>9} {'loop':>9} {'/bare py':>9} {'/bare jit':>9}"
          "   (us per step)")


def bounded(label: str, sc, tm, duration_s: float, rounds: int = 3) -> None:
    """Print a whole bounded run's seconds per step against bare mj_step (Python and
    compiled) for as many steps from the same start: best of ``rounds`` alternations."""
    from bench_physics import against_bare

    Simulation(sc, terrain=tm).run(0.01, bounded=True)  # warm-up
    steps = int(round(duration_s / sc.physics.dt_s))
    sims = [Simulation(sc, terrain=tm) for _ in range(rounds)]  # (built before the timing)
    plant = sims[0].plant
    b, c, f = against_bare(plant.model, plant.data, steps,
                           lambda: sims.pop().run(duration_s, bounded=True), rounds)
    print(f"{label:>22} {b * 1e6:>9.2f} {c * 1e6:>9.2f} {f * 1e6:>9.2f} {f / b:>9.2f} "
          f"{f / c:>9.2f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    tm = bench_terrain()
    header()
    for n in (3, 30, 300):
        sim = Simulation(scenario_from_dict(fleet(n)), terrain=tm)
        report(f"{n} rovers, run_to", sim.loop, sim.plant, args.steps)
    for n, duration_s in ((3, 20.0), (30, 5.0)):
        bounded(f"{n} rovers, bounded", scenario_from_dict(fleet(n)), tm, duration_s)


if __name__ == "__main__":
    from rover_mj.mjc import profiler_off

    with profiler_off():  # bare mj_step as the loop steps: MuJoCo's profiler off
        main()
