"""Five rovers in a wedge on a random zone map: start to stop, with figures and archive.

    python experiments/wedge_random/run.py [--seed N] [--out DIR] [--fleet mixed]

The map comes from rover_mj.terrain_gen.random_map(seed), kept clear of obstacles
along the fleet's nominal route; everything else is the same code as the paper mission.
``--fleet mixed``: the point-mass leader with four wheeled followers (model "diff_drive").
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from rover_mj.experiment import run_recorded, script_parser
from rover_mj.scenario import load_scenario
from rover_mj.sinks.rerun_sink import nominal_path
from rover_mj.terrain_gen import random_map

HERE = Path(__file__).resolve().parent


#: --fleet: scenario overrides per fleet
FLEETS = {"point_mass": {},
          "mixed": {f"rovers[{i}]": {"model": "diff_drive"} for i in range(1, 5)}}


def build(seed: int | None = None, fleet: str = "point_mass"):
    """(scenario, terrain) for a seed (default: the scenario's) and a fleet (FLEETS)."""
    sc = load_scenario(HERE / "scenario.toml", FLEETS[fleet])
    if seed is not None:
        sc = dataclasses.replace(sc, seed=seed)
    route = np.asarray(nominal_path(sc))
    clear = [(float(x), float(y), 9.0) for x, y in route[:: max(1, len(route) // 60)]]
    terrain = random_map(sc.seed, area_m=(-15, -10, 70, 60), keep_clear=clear, near=route[10:],
                         n_patches=10)
    return sc, terrain


def main(argv: list[str] | None = None):
    ap = script_parser(__doc__, "wedge_random")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--fleet", choices=sorted(FLEETS), default="point_mass")
    args = ap.parse_args(argv)
    sc, terrain = build(args.seed, args.fleet)
    _, res, _ = run_recorded(sc, Path(args.out), args.duration, terrain=terrain)
    after = res.phase >= 1
    peak = 100 * float(res.formation_error[after].max()) if after.any() else float("nan")
    print(f"wedge_random (seed {sc.seed}, {args.fleet} fleet): max formation error after the "
          f"rendezvous "
          f"{peak:.2f} %; outputs in {args.out}")
    return res


if __name__ == "__main__":
    main()
