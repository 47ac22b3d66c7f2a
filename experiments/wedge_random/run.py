"""Five rovers in a wedge on a random zone map: start to stop, with figures and archive.

    python experiments/wedge_random/run.py [--seed N] [--out DIR]

The map comes from rover_mj.terrain_gen.random_map(seed), kept clear of obstacles
along the fleet's nominal route; everything else is the same code as the paper mission.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from rover_mj.cli import write_outputs
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation
from rover_mj.sinks.mcap_sink import McapSink
from rover_mj.sinks.rerun_sink import RerunSink, nominal_path
from rover_mj.terrain_gen import random_map

HERE = Path(__file__).resolve().parent


def build(seed: int | None = None):
    """(scenario, terrain) for a seed (default: the scenario's)."""
    sc = load_scenario(HERE / "scenario.toml")
    if seed is not None:
        sc = dataclasses.replace(sc, seed=seed)
    route = np.asarray(nominal_path(sc))
    clear = [(float(x), float(y), 9.0) for x, y in route[:: max(1, len(route) // 60)]]
    terrain = random_map(sc.seed, area_m=(-15, -10, 70, 60), keep_clear=clear, near=route[10:],
                         n_patches=10)
    return sc, terrain


def main(argv: list[str] | None = None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int)
    ap.add_argument("--out", default=f"runs/wedge_random-{time.strftime('%Y%m%d-%H%M%S')}")
    ap.add_argument("--duration", type=float, help="simulated time (s), for a quick look")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sc, terrain = build(args.seed)
    sim = Simulation(sc, terrain=terrain)
    sinks = (McapSink(out / "run.mcap", sc, terrain, sim.plant.names, sim.plant.world.to_xml(),
                      sc.physics.dt_s, seed=sc.seed),
             RerunSink(sc, terrain, sim.plant.names, path=out / "run.rrd"))
    t0 = time.perf_counter()
    res = sim.run(args.duration, sinks=sinks)
    write_outputs(res, sc, sim, out, time.perf_counter() - t0)
    after = res.phase >= 1
    peak = 100 * float(res.formation_error[after].max()) if after.any() else float("nan")
    print(f"wedge_random (seed {sc.seed}): max formation error after the rendezvous "
          f"{peak:.2f} %; outputs in {out}")
    return res


if __name__ == "__main__":
    main()
