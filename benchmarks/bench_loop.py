"""Benchmark: the full closed-loop step against bare mj_step.

Full step = Simulation.step(): mission timeline and shaping, leader PI, the
message channel, followers' adaptive laws and estimators, saturation, terrain
lookup and forces, mj_step2 + mj_step1, and the monitors (formation error,
Lyapunov functions); logging off. Fleets of 3, 30 and 300 rovers in a column on
a terrain map with zones. Targets (issue 3): <= 15x at 3 rovers, <= 2.5x at 300.

    python benchmarks/bench_loop.py [--steps 3000]
"""

from __future__ import annotations

import argparse

import mujoco
from bench_physics import bench_terrain, interleaved, timed

from rover_mj.scenario import scenario_from_dict
from rover_mj.sim import Simulation


def fleet(n: int) -> dict:
    rovers = [{"name": "leader", "mass_kg": 45.0, "f_max_n": 90.0, "start_xy_m": [0.0, 0.0]}]
    rovers += [{"name": f"f{i}", "mass_kg": 30.0, "f_max_n": 45.0, "k_s2": 36.0, "c_s1": 24.0,
                "p_s1": 2.25, "start_xy_m": [0.0, -1.0 * i]} for i in range(1, n)]
    return {"rovers": rovers, "formation": {"shape": "column", "spacing_m": 1.0},
            "phases": [{"kind": "straight", "duration_s": 1000.0, "speed_m_s": 1.0}]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    tm = bench_terrain()
    print(f"{'rovers':>7} {'bare mj_step (us)':>18} {'closed loop (us)':>17} {'ratio':>6}")
    for n in (3, 30, 300):
        sim = Simulation(scenario_from_dict(fleet(n)), terrain=tm)
        m, d = sim.plant.model, sim.plant.data
        timed(sim.step, 500)  # warm-up, and the fleet gets moving
        bare, full = interleaved(lambda: mujoco.mj_step(m, d), sim.step, args.steps // 5)
        print(f"{n:>7} {bare * 1e6:>18.1f} {full * 1e6:>17.1f} {full / bare:>6.2f}")


if __name__ == "__main__":
    main()
