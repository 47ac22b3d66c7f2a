"""Benchmark: the sinks (MCAP archive, Rerun recording) on the paper mission, against the
mission's bare mj_step time.

The mission runs once without sinks; then each sink gets the run's log in the blocks a run
hands it (1 s of simulated time each) and is closed, timed on its own. Printed, measured in
one run: the mission's bare ``mj_step`` time (the same number of steps of its world, called
from compiled code), the loop's time, and each sink's time as a ratio to the bare time.
Target (issue 13): the sinks together <= 3x the bare time.

    python benchmarks/bench_logging.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import mujoco
from bench_physics import bare_compiled

from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation
from rover_mj.sinks.mcap_sink import McapSink
from rover_mj.sinks.rerun_sink import RerunSink


def replay(sink, log, block_rows: int) -> float:
    """Seconds to hand ``log`` to ``sink`` block by block and close it."""
    t0 = time.perf_counter()
    rows = log.t_s.size
    for start in range(0, rows, block_rows):
        sink.write_block(log, start, min(rows, start + block_rows))
    sink.close(log.events)
    return time.perf_counter() - t0


def main() -> None:
    sc = load_scenario(experiments_dir() / "paper_mission" / "scenario.toml")
    Simulation(sc).run(1.0)  # warm-up (loads the compiled code)
    sim = Simulation(sc)
    t0 = time.perf_counter()
    res = sim.run()
    loop = time.perf_counter() - t0
    steps = res.t_s.size
    m = sim.plant.model
    d = mujoco.MjData(m)
    fast = bare_compiled(m, d)
    t0 = time.perf_counter()
    fast(steps)
    bare = time.perf_counter() - t0
    block = int(round(1.0 / sc.physics.dt_s))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        mcap = replay(McapSink(out / "run.mcap", sc, sim.terrain, sim.plant.names,
                               sim.plant.world.to_xml(), sc.physics.dt_s, seed=sc.seed), res, block)
        rrd = replay(RerunSink(sc, sim.terrain, sim.plant.names, path=out / "run.rrd"), res, block)
    print(f"paper mission, {steps} steps: bare mj_step {bare:.2f} s, loop {loop:.2f} s "
          f"({loop / bare:.1f}x bare)")
    print(f"MCAP sink {mcap:.2f} s ({mcap / bare:.1f}x bare), Rerun sink {rrd:.2f} s "
          f"({rrd / bare:.1f}x bare), both {(mcap + rrd) / bare:.1f}x bare (target 3x)")


if __name__ == "__main__":
    main()
