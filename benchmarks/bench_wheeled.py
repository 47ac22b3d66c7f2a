"""Benchmark: the wheeled rover (diff_drive) against the point mass, per rover-step.

For fleets of 3 and 30 rovers in a column on a terrain map with zones (the same fleet as
bench_loop.py), each model: bare ``mj_step`` of its own world (from Python and from compiled
code) and the mission loop (``FleetLoop.run_to``: controllers, the adapter's compiled kernels,
mj_step2/mj_step1, log rows), measured in one run; then the wheeled / point-mass cost per
rover-step. Target (issue 13): the loop <= 2x bare mj_step for 3 wheeled rovers.

    python benchmarks/bench_wheeled.py [--steps 3000]
"""

from __future__ import annotations

import argparse

from bench_loop import fleet, header, report
from bench_physics import bench_terrain

from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation


def world(n: int, model: str) -> Simulation:
    sc = fleet(n)
    for r in sc["rovers"]:
        r["model"] = model
        r["start_heading_deg"] = 90.0
    sc["formation"]["spacing_m"] = 1.5  # room for the wheeled hulls
    for i, r in enumerate(sc["rovers"]):
        r["start_xy_m"] = [0.0, -1.5 * i]
    return Simulation(scenario_from_dict(sc), terrain=bench_terrain())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    header()
    per = {}
    for n in (3, 30):
        for model in ("point_mass", "diff_drive"):
            sim = world(n, model)
            per[n, model] = report(f"{n} x {model}", sim.loop, sim.plant, args.steps) / n
    for n in (3, 30):
        print(f"{n} rovers: wheeled / point mass per rover-step = "
              f"{per[n, 'diff_drive'] / per[n, 'point_mass']:.2f}")


if __name__ == "__main__":
    from rover_mj.mjc import profiler_off

    with profiler_off():  # bare mj_step as the loop steps: MuJoCo's profiler off
        main()
