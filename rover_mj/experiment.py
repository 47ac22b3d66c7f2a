"""Run a scenario with its archive and recording and write its outputs (for experiment scripts).

The ``rover-mj run`` command does the same with signals, viewers and a progress bar; the
experiment scripts in ``experiments/`` call :func:`run_recorded` and add their own tables.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from .atomic import FolderLock
from .report import write_outputs
from .scenario import Scenario
from .sim import Result, Simulation
from .sinks.mcap_sink import McapSink
from .terrain import TerrainMap


def positive(kind: type = float):
    """An argparse ``type``: a finite number > 0 of ``kind`` (float or int), else argparse's
    own error (usage and one line, exit 2) before anything runs."""
    import math

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
        return value

    parse.__name__ = kind.__name__  # (argparse names the type in its messages)
    return parse


def script_parser(doc: str, name: str) -> argparse.ArgumentParser:
    """The command line every experiment script starts from: its docstring's first line,
    ``--out`` (default ``runs/<name>-<time>``) and ``--duration`` (simulated s > 0, a quick
    look)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--out", default=f"runs/{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    ap.add_argument("--duration", type=positive(), help="simulated time (s), for a quick look")
    return ap


def run_recorded(sc: Scenario, out: Path, duration_s: float | None = None,
                 monitors: tuple = (), terrain: TerrainMap | None = None
                 ) -> tuple[Simulation, Result, dict]:
    """Run ``sc`` (on ``terrain``, default: its own map) writing out/run.mcap, out/run.rrd,
    Figs. 2-6 and results.md/json.

    Returns the simulation (its final state), the result and the summary (results.json).
    """
    from .fleet_loop import check_run_size

    check_run_size([sc], duration_s)  # a run too long is refused before anything is written
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out):  # one writer per folder, as rover-mj run (a second: one line)
        sim = Simulation(sc, terrain=terrain)
        sinks = recording_sinks(sc, sim, out, duration_s=duration_s)
        t0 = time.perf_counter()
        res = sim.run(duration_s, sinks=sinks, monitors=monitors)
        summary = write_outputs(res, sc, sim, out, time.perf_counter() - t0)
    return sim, res, summary


def recording_sinks(sc: Scenario, sim: Simulation, out: Path, rate_hz: float = 100.0,
                    rrd: bool = True, spawn: bool = False,
                    duration_s: float | None = None) -> list:
    """The free-space guard (rover_mj.sinks.space), the archive sink (out/run.mcap at
    ``rate_hz``) and, when ``rrd`` or ``spawn``, the Rerun
    sink (out/run.rrd, and/or a spawned viewer) for a run of ``sim`` for ``duration_s``
    (None: the scenario's; archived so that ``rover-mj rerun`` runs as long)."""
    from .sinks.space import FreeSpace

    run = {"run_duration_s": "" if duration_s is None else repr(float(duration_s)),
           "run_log_rate_hz": repr(float(rate_hz))}
    # first: a disk about to fill stops the run while its files can still be closed
    sinks: list = [FreeSpace(out), McapSink(out / "run.mcap", sc, sim.terrain, sim.plant.names,
                            sim.plant.world.to_xml(), sc.physics.dt_s, seed=sc.seed,
                            rate_hz=rate_hz, extra_metadata=run)]
    if rrd or spawn:
        from .route import expected_time_s
        from .sinks.rerun_sink import RerunSink  # imported only when recording

        sinks.append(RerunSink(sc, sim.terrain, sim.plant.names,
                               path=out / "run.rrd" if rrd else None, spawn=spawn,
                               duration_s=expected_time_s(sc) if duration_s is None
                               else duration_s))
    return sinks
