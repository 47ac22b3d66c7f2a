"""Benchmark: the cost of logging (MCAP + Rerun sinks) on the paper mission.

Runs the whole mission twice in one process, without sinks and with the default
sinks (MCAP archive at 100 Hz + exact decisions, Rerun recording), and prints the
extra wall time as a fraction of the unlogged run. Target (issue 5): <= 50 %.

    python benchmarks/bench_logging.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from rover_mj.paths import experiments_dir
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation
from rover_mj.sinks.mcap_sink import McapSink
from rover_mj.sinks.rerun_sink import RerunSink


def once(with_sinks: bool, out: Path) -> float:
    sc = load_scenario(experiments_dir() / "paper_mission" / "scenario.toml")
    sim = Simulation(sc)
    sinks = ()
    if with_sinks:
        sinks = (McapSink(out / "run.mcap", sc, sim.terrain, sim.plant.names,
                          sim.plant.world.to_xml(), sc.physics.dt_s, seed=sc.seed),
                 RerunSink(sc, sim.terrain, sim.plant.names, path=out / "run.rrd"))
    t0 = time.perf_counter()
    sim.run(sinks=sinks)
    return time.perf_counter() - t0


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        once(False, Path(tmp))  # warm-up (compilation caches)
        bare = min(once(False, Path(tmp)) for _ in range(2))
        logged = min(once(True, Path(tmp)) for _ in range(2))
    print(f"paper mission: unlogged {bare:.2f} s, logged {logged:.2f} s, "
          f"logging costs {100 * (logged / bare - 1):.0f} % on top")


if __name__ == "__main__":
    main()
