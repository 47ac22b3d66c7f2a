"""Benchmark: the wheeled rover (diff_drive) against the point mass, per rover-step.

For fleets of 3 and 30 rovers in a column on a terrain map with zones (the same fleet as
bench_loop.py), each model: bare ``mj_step`` of its own world, the plant step (adapter
read/actuate/terrain + mj_step2/mj_step1, constant force command) and the full closed-loop
``Simulation.step()``; printed in microseconds per rover-step and as ratios. The wheeled
adapter is one compiled loop over all rovers of the model (rover_mj/rovers/wheeled.py).

    python benchmarks/bench_wheeled.py [--steps 3000]
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np
from bench_loop import fleet
from bench_physics import bench_terrain, interleaved, timed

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
    k = args.steps // 5
    print(f"{'rovers':>6} {'model':>11} {'bare mj_step':>13} {'plant step':>11} {'closed loop':>12}"
          f" {'loop/bare':>10} {'us/rover-step':>14}")
    per = {}
    for n in (3, 30):
        for model in ("point_mass", "diff_drive"):
            sim = world(n, model)
            m, d, plant = sim.plant.model, sim.plant.data, sim.plant
            timed(sim.step, 500)  # warm-up (compiles the kernels), the fleet gets moving
            f = np.tile([0.0, 10.0], (n, 1))
            bare, plant_t = interleaved(lambda: mujoco.mj_step(m, d), lambda: plant.step(f), k)
            _, loop = interleaved(lambda: mujoco.mj_step(m, d), sim.step, k)
            per[n, model] = loop / n
            print(f"{n:>6} {model:>11} {bare * 1e6:>11.1f}us {plant_t * 1e6:>9.1f}us "
                  f"{loop * 1e6:>10.1f}us {loop / bare:>10.2f} {loop / n * 1e6:>14.2f}")
    for n in (3, 30):
        print(f"{n} rovers: wheeled / point mass per rover-step = "
              f"{per[n, 'diff_drive'] / per[n, 'point_mass']:.2f}")


if __name__ == "__main__":
    main()
