"""The ``rover-mj`` command line.

    rover-mj run [SCENARIO.toml] [--out DIR] [--duration S]
    rover-mj world [SCENARIO.toml] --xml WORLD.xml

Bad input (scenario, terrain map, model, arguments) prints one line naming the
file, the key and what is wrong, and exits with status 2 before anything runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__
from .errors import InputError
from .paths import experiments_dir

#: the main job until the paper mission lands: the demo scenario
DEFAULT_SCENARIO = experiments_dir() / "demo" / "scenario.toml"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: status 2, one line
        self.print_usage(sys.stderr)
        self.exit(2, f"rover-mj: error: <cli>: {message}\n")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="rover-mj", description="MuJoCo testbed for adaptive rover formations")
    ap.add_argument("--version", action="version", version=f"rover_mj {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run a scenario and write its outputs")
    run.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                     help="scenario TOML file (default: the demo mission)")
    run.add_argument("--out", help="output folder (default: runs/<scenario>-<time>/)")
    run.add_argument("--duration", type=float, help="simulated time (s), overrides the scenario's")
    world = sub.add_parser("world", help="write a scenario's compiled world as MJCF (for simulate)")
    world.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO), help="scenario TOML file")
    world.add_argument("--xml", required=True, help="output MJCF file (open it with "
                       "`python -m mujoco.viewer --mjcf=FILE` or MuJoCo's simulate)")
    return ap


def cmd_world(args: argparse.Namespace) -> int:
    from .scenario import load_scenario
    from .sim import terrain_of
    from .world import build_world

    sc = load_scenario(args.scenario)
    xml = build_world(sc, terrain_of(sc)).to_xml()
    out = Path(args.xml)
    tmp = out.with_name(out.name + ".part")
    tmp.write_text(xml)
    tmp.replace(out)
    print(f"rover-mj: wrote {out} ({len(sc.rovers)} rovers)")
    return 0


def summarize(res, sc) -> dict:
    """Headline numbers of a run (JSON-ready)."""
    speed = res.speed_m_s()
    return {
        "scenario": sc.name,
        "duration_s": float(res.t_s[-1]),
        "steps": int(res.t_s.size),
        "max_formation_error": float(res.formation_error.max()) if res.formation_error.size else 0.0,
        "final_formation_error": float(res.formation_error[-1]),
        "final_speed_m_s": {n: float(s) for n, s in zip(res.names, speed[-1], strict=True)},
        "saturated_fraction": {n: float(s) for n, s in
                               zip(res.names, res.saturated.mean(axis=0), strict=True)},
    }


def cmd_run(args: argparse.Namespace) -> int:
    from .scenario import load_scenario
    from .sim import Simulation

    sc = load_scenario(args.scenario)
    if args.duration is not None and not args.duration > 0:
        raise InputError("<cli>", "--duration", f"must be > 0, got {args.duration}")
    sim = Simulation(sc)
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = sim.run(args.duration)
    wall = time.perf_counter() - t0
    summary = summarize(res, sc) | {"wall_time_s": wall}
    tmp = out / "log.npz.part"
    with tmp.open("wb") as fh:
        np.savez_compressed(fh, **{k: v for k, v in vars(res).items() if isinstance(v, np.ndarray)})
    tmp.replace(out / "log.npz")
    (out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"rover-mj: {sc.name}: {summary['duration_s']:.1f} s simulated in {wall:.1f} s; "
          f"max formation error {100 * summary['max_formation_error']:.3f} %; output in {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rover-mj``; returns the exit status."""
    ap = _parser()
    args = ap.parse_args(argv)
    try:
        if args.command == "run":
            return cmd_run(args)
        if args.command == "world":
            return cmd_world(args)
    except InputError as exc:
        print(f"rover-mj: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rover-mj: interrupted", file=sys.stderr)
        return 130
    return 1
