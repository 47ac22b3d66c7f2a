"""Benchmark: K fleets of 3 rovers in one world (rover_mj.batch) against bare mj_step.

Part 1, per rover-step: the mission loop of K = 1, 10, 100 fleets (the bench_loop fleet of 3
on a terrain map with zones, a straight mission; logged every 10 steps, as sweeps log)
against bare ``mj_step`` of the same batched world (from Python and from compiled code),
measured in one run and printed as ratios (target, issue 13: <= 1.3x at 100 fleets). At 100
fleets it also prints bare ``mj_step`` of the world with its collision bits as written: the
bench map has no obstacles, so rover_mj.world.prune_collision_bits takes every hull out of
MuJoCo's broadphase (docs/mission-loop.md, "Measured").

Part 2, throughput (``--missions N``, default 0 = skip): the paper mission, N missions with
the sweep's process engine on 2 workers, batched 8 fleets per world against one world per
mission (missions per minute).

    python benchmarks/bench_batch.py [--steps 600] [--missions 8]
"""

from __future__ import annotations

import argparse
import time

import mujoco
from bench_loop import fleet, header, report
from bench_physics import bench_terrain

from rover_mj.batch import BatchSimulation
from rover_mj.scenario import scenario_from_dict


def per_rover_step(steps: int) -> None:
    tm = bench_terrain()
    header()
    for k in (1, 10, 100):
        jobs = [(scenario_from_dict(fleet(3) | {"seed": i}), tm) for i in range(k)]
        batch = BatchSimulation(jobs)
        # logged every 10 steps, as sweeps log
        full = report(f"{k} fleets of 3", batch.loop, batch.plant, steps, log_every=10)
        print(f"{'':>22} {full / (3 * k) * 1e6:.2f} us per rover-step")
        if k == 100:  # the world as written, before rover_mj.world.prune_collision_bits
            assert batch.plant.model.npair == 0  # (no obstacle on the bench map: no pairs)
            written = batch.plant.world.spec.compile()
            data = mujoco.MjData(written)
            mujoco.mj_copyData(data, written, batch.plant.data)
            t0 = time.perf_counter()
            for _ in range(steps):
                mujoco.mj_step(written, data)
            bare = (time.perf_counter() - t0) / steps
            print(f"{'':>22} bare mj_step with the collision bits as written: {bare * 1e6:.2f} us "
                  f"(loop / that: {full / bare:.2f}x)")


def throughput(missions: int) -> None:
    import functools
    import tempfile

    from rover_mj.paths import experiments_dir
    from rover_mj.sweep.driver import run_sweep
    from rover_mj.sweep.engine import ProcessEngine
    from rover_mj.sweep.runner import run_batch
    from rover_mj.sweep.spec import expand, load_sweep

    spec = load_sweep(experiments_dir() / "monte_carlo" / "spec.toml")
    todo = expand(spec, limit=missions)
    for fleets in (1, 8):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            run_sweep(spec, todo, out, ProcessEngine(2), batch_size=max(1, missions // 2),
                      batch_fn=functools.partial(run_batch, fleets_per_world=fleets),
                      summary=False)
            wall = time.perf_counter() - t0
        print(f"paper mission, {missions} missions on 2 workers, {fleets} fleet(s) per world: "
              f"{wall:.1f} s, {60 * missions / wall:.2f} missions per minute")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--missions", type=int, default=0)
    args = ap.parse_args()
    per_rover_step(args.steps)
    if args.missions:
        throughput(args.missions)


if __name__ == "__main__":
    from rover_mj.mjc import profiler_off

    with profiler_off():  # bare mj_step as the loop steps: MuJoCo's profiler off
        main()
