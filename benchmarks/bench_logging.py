"""Benchmark: the sinks (MCAP archive, Rerun recording) on the paper mission, against the
mission's bare mj_step time.

The mission runs once without sinks; then each sink gets the run's log in the blocks a run
hands it (1 s of simulated time each) and is closed, timed on its own. Printed, measured in
one run: the mission's bare ``mj_step`` time (the same number of steps of its world, called
from compiled code), the loop's time, and each sink's time as a ratio to the bare time.
Target (issue 13): the sinks together <= 3x the bare time.

``--memory``: instead, the peak RSS of ``rover-mj run`` on the paper mission's fleet (every
output written: archive, recording, figures, results) for 1 s, 100 s and 3000 s of
simulated time, each in a process of its own (``os.wait4``'s rusage). Target (issue 18):
flat in the duration, within 300 MB. The 1 s run is the libraries' and the outputs' floor.

    python benchmarks/bench_logging.py [--memory]
"""

from __future__ import annotations

import os
import subprocess
import sys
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


def peak_rss_mb(duration_s: float, out: Path) -> tuple[float, float]:
    """Peak RSS (MB) and wall time (s) of ``rover-mj run --duration duration_s``."""
    cmd = [sys.executable, "-m", "rover_mj", "run", "--duration", repr(duration_s), "--out",
           str(out), "--progress", "off"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}")
    return usage.ru_maxrss / 1024.0, time.perf_counter() - t0  # (ru_maxrss is in KiB)


def memory() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        peak_rss_mb(1.0, Path(tmp) / "warm")  # compiles once, if the cache is cold
        for d in (1.0, 100.0, 3000.0):
            mb, wall = peak_rss_mb(d, Path(tmp) / f"d{d:g}")
            print(f"rover-mj run --duration {d:g}: peak RSS {mb:.0f} MB ({wall:.1f} s wall)")


if __name__ == "__main__":
    if "--memory" in sys.argv[1:]:
        memory()
    else:
        from rover_mj.mjc import profiler_off

        with profiler_off():  # bare mj_step as the loop steps: MuJoCo's profiler off
            main()
