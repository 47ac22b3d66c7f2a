"""The paper mission as a route: figures, archive, recording, and the comparison with the clock.

    python experiments/paper_mission_path/run.py [--out DIR] [--duration S]

Writes what `rover-mj run` writes for the route version (run.mcap, run.rrd, Figs. 2-6,
results.md/json), then runs the timed mission (../paper_mission) headless and appends to
results.md/json how far the two leaders' traces lie apart and how closely the leader
follows its route (cross-track error).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rover_mj.experiment import run_recorded, script_parser
from rover_mj.scenario import load_scenario
from rover_mj.sim import Simulation

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "scenario.toml"
TIMED = HERE.parent / "paper_mission" / "scenario.toml"


def trace_gap_m(a: np.ndarray, b: np.ndarray, chunk: int = 500) -> float:
    """The largest distance from a point of trace ``a`` (M, 2) to trace ``b`` (P, 2) (m)."""
    return max((float(np.hypot(a[i:i + chunk, None, 0] - b[None, :, 0],
                               a[i:i + chunk, None, 1] - b[None, :, 1]).min(axis=1).max())
                for i in range(0, len(a), chunk)), default=0.0)


def compare(route_res, timed_res, stride: int = 10) -> dict:
    """Trace distance both ways (m) and the route leader's cross-track error (m)."""
    a, b = route_res.xy_m[::stride, 0], timed_res.xy_m[::stride, 0]
    moving = route_res.route_s_m > 1.0  # after the start from rest
    e = np.abs(route_res.cross_track_m[moving]) if moving.any() else np.zeros(1)
    return {"route_to_timed_trace_m": trace_gap_m(a, b), "timed_to_route_trace_m": trace_gap_m(b, a),
            "max_cross_track_m": float(e.max()), "rms_cross_track_m": float(np.sqrt(np.mean(e**2)))}


def main(argv: list[str] | None = None) -> dict:
    ap = script_parser(__doc__, "paper_mission_path")
    args = ap.parse_args(argv)
    out = Path(args.out)
    _, res, summary = run_recorded(load_scenario(SCENARIO), out, args.duration)
    timed = Simulation(load_scenario(TIMED)).run(args.duration)
    cmp = compare(res, timed)
    summary["route_vs_timed"] = cmp
    (out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    with (out / "results.md").open("a") as fh:
        fh.write("\n## The route against the timed mission\n\n"
                 f"- leader traces: at most {cmp['route_to_timed_trace_m']:.3f} m from the timed "
                 f"one's, and it at most {cmp['timed_to_route_trace_m']:.3f} m from the route's\n"
                 f"- cross-track error after the start: max {cmp['max_cross_track_m'] * 100:.2f} cm, "
                 f"rms {cmp['rms_cross_track_m'] * 100:.2f} cm\n")
    print(f"paper mission (route): outputs in {out}; {cmp}")
    return summary


if __name__ == "__main__":
    main()
