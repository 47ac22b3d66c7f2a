"""The paper mission and its ablations: figures, archive, recording and two tables.

    python experiments/paper_mission/run.py [--out DIR] [--no-ablations]

The main run writes what `rover-mj run` writes (run.mcap, run.rrd, Figs. 2-6,
results.md/json); each ablation (a scenario override, rover_mj.metrics.ABLATIONS)
is run headless and becomes a row of the second table in results.md/json.
"""

from __future__ import annotations

import json
from pathlib import Path

from rover_mj.experiment import run_recorded, script_parser
from rover_mj.metrics import ABLATIONS, ablation_table, paper_metrics, rows_json
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "scenario.toml"


def run_variant(overrides: dict | None = None):
    """One headless run; returns (simulation, result)."""
    sim = Simulation(load_scenario(SCENARIO, overrides))
    return sim, sim.run()


def main(argv: list[str] | None = None) -> dict:
    ap = script_parser(__doc__, "paper_mission")
    ap.add_argument("--no-ablations", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    _, res, summary = run_recorded(load_scenario(SCENARIO), out, args.duration)
    if not args.no_ablations and args.duration is None:
        base = paper_metrics(res)
        variants = {}
        for name, (overrides, what) in ABLATIONS.items():
            _, r = run_variant(overrides)
            variants[name] = paper_metrics(r)
            print(f"ablation {name}: {what}")
        summary["ablations"] = {k: rows_json(v) for k, v in variants.items()}
        with (out / "results.md").open("a") as fh:
            fh.write("\n" + ablation_table(base, variants))
            fh.write("\n" + "\n".join(f"- {k}: {w}" for k, (_, w) in ABLATIONS.items()) + "\n")
        (out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"paper mission: outputs in {out}")
    return summary


if __name__ == "__main__":
    main()
