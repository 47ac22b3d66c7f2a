"""Run missions and turn each into one result row (plain data in, plain data out).

``run_batch(missions)`` is what an engine ships to a worker: a list of
:class:`~rover_mj.sweep.spec.Mission` in, a list of row dicts out, one per mission, in
the same order. A mission that raises becomes a failed row (``ok = False``, ``error`` =
the exception's type and message); it never takes the batch down.

:func:`simulate` is the one place that turns a batch of built missions into results:
missions that can share a world run as fleets of one :class:`~rover_mj.batch.BatchSimulation`.
Runs are logged every ``LOG_EVERY_S`` (10 ms) of simulated time, not every 1 ms step as
``rover-mj run`` does: the metrics' windows and peaks are then sampled at 10 ms (peaks can
read up to ~1 % lower than from a 1 ms log), for a tenth of the memory and ~15 % less time.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .spec import COUNT_METRICS, DISTRIBUTION_METRICS, SUMMARY_METRICS, Mission, build

#: test-only fault injection: JSON {"raise": [mission index, ...],
#: "kill": {"index": i, "marker": "file"}} (SIGKILL the worker at mission i once, the marker
#: file remembers; an empty marker: every time)
FAULT_ENV = "ROVER_MJ_SWEEP_FAULT"


def run_batch(missions: Sequence[Mission], fleets_per_world: int = 8,
              record: frozenset[str] = frozenset(), record_dir: str = "") -> list[dict[str, Any]]:
    """One row per mission (same order): identity, parameters, metrics, ok/error, timings.

    The missions whose id is in ``record`` are also archived, as a lone run would be:
    ``<record_dir>/records/<id>/run.mcap`` (docs/log-format.md, at the sweep's 100 Hz log).

    Rows have: ``id``, ``index``, ``draw``, ``grid_point``, ``seed``, one column per
    parameter, one float per metric (NaN when the mission did not produce it), ``ok``,
    ``error`` ("" if ok), ``aborted`` (why the mission stopped early, "" if it did not),
    ``wall_s`` (wall time of the mission, s) and ``sim_s`` (simulated time, s).
    """
    jobs: list[tuple[Mission, Any, Any, float]] = []  # (mission, scenario, terrain, build wall s)
    rows: list[dict[str, Any] | None] = []
    for m in missions:
        t0 = time.perf_counter()
        try:
            _fault_hook(m)
            sc, terrain = build(m)
        except Exception as exc:  # noqa: BLE001 - a bad mission is a failed row, never a crash
            rows.append(failed_row(m, exc, time.perf_counter() - t0))
            continue
        jobs.append((m, sc, terrain, time.perf_counter() - t0))
        rows.append(None)
    paths = [Path(record_dir) / "records" / m.id / "run.mcap" if m.id in record else None
             for m, _, _, _ in jobs]
    results = simulate([(sc, terrain) for _, sc, terrain, _ in jobs], fleets_per_world, paths)
    done = iter(zip(jobs, results, strict=True))
    for k, row in enumerate(rows):
        if row is not None:
            continue
        (m, sc, terrain, build_s), (res, sim_wall_s) = next(done)
        t0 = time.perf_counter()
        if isinstance(res, BaseException):
            rows[k] = failed_row(m, res, build_s + sim_wall_s)
            continue
        try:
            values = mission_metrics(res, sc, terrain)
        except Exception as exc:  # noqa: BLE001
            rows[k] = failed_row(m, exc, build_s + sim_wall_s + time.perf_counter() - t0)
            continue
        row_dt = float(res.t_s[1] - res.t_s[0]) if res.t_s.size > 1 else sc.physics.dt_s
        rows[k] = _row(m, values, ok=True, error="", aborted=res.aborted,
                       wall_s=build_s + sim_wall_s + time.perf_counter() - t0,
                       sim_s=res.t_s.size * row_dt)
    return rows  # type: ignore[return-value]


#: simulated time between logged rows in sweeps (s)
LOG_EVERY_S = 0.01


def _log_every(sc: Any) -> int:
    return max(1, int(round(LOG_EVERY_S / sc.physics.dt_s)))


def archive_sink(path: Path, sc: Any, terrain: Any) -> Any:
    """The MCAP archive of one mission of a sweep, as ``rover-mj run`` writes it (its own
    world's MJCF attached), at the sweep's log interval."""
    from ..sim import terrain_of
    from ..sinks.mcap_sink import McapSink
    from ..world import build_world

    tm = terrain if terrain is not None else terrain_of(sc)
    path.parent.mkdir(parents=True, exist_ok=True)
    return McapSink(path, sc, tm, tuple(r.name for r in sc.rovers), build_world(sc, tm).to_xml(),
                    sc.physics.dt_s, log_every=_log_every(sc), seed=sc.seed,
                    extra_metadata={"sweep_mission": path.parent.name, "run_duration_s": "",
                                    "run_log_rate_hz": "100.0"})


def simulate(jobs: Sequence[tuple[Any, Any]], fleets_per_world: int = 8,
             record: Sequence[Path | None] | None = None) -> list[tuple[Any, float]]:
    """Run built missions: ``[(Scenario, TerrainMap | None)] -> [(Result | exception, wall s)]``.
    ``record``: per job, where to archive it (None: not archived).

    Missions that can share a world (same dt, g, map geometry and sharing class,
    :func:`rover_mj.batch.batch_groups`) run as fleets of one
    :class:`~rover_mj.batch.BatchSimulation`, at most ``fleets_per_world`` at a time
    (1 = each mission in its own world), each until its own mission ends; the results are
    those of each mission run alone (bit for bit). ``wall s`` is the group's time / its
    number of fleets. If a group raises, or MuJoCo warned in its world (its reset stops every
    fleet there), its missions are rerun one by one, so that one bad mission becomes one
    failed row.
    """
    from ..batch import BatchSimulation, batch_groups
    from ..sim import Simulation

    out: list[tuple[Any, float] | None] = [None] * len(jobs)
    paths = list(record) if record is not None else [None] * len(jobs)

    def sinks_of(i: int) -> tuple:
        p = paths[i]
        return () if p is None else (archive_sink(p, *jobs[i]),)

    for group in batch_groups(jobs, max_fleets=max(1, fleets_per_world)):
        t0 = time.perf_counter()
        if len(group) > 1:
            try:
                batch = BatchSimulation([jobs[i] for i in group])
                sinks = {k: sinks_of(i) for k, i in enumerate(group) if paths[i] is not None}
                # (the run closes every sink it was given, also when it fails)
                results = batch.run(log_every=_log_every(jobs[group[0]][0]), sinks=sinks)
            except Exception as exc:  # noqa: BLE001 - fall back to one world per mission
                import warnings

                warnings.warn(f"rover_mj sweep: a batch of {len(group)} fleets failed "
                              f"({type(exc).__name__}: {exc}); running its missions one world "
                              "each", RuntimeWarning, stacklevel=2)
                results = None
            if results is not None and any(r.events_of("mujoco_warning") for r in results):
                # MuJoCo reset the shared world: every fleet in it stopped, not only the one
                # that went unstable. Each mission runs again in a world of its own, so that
                # a result never depends on the missions it shared a world with
                results = None
            if results is not None:
                share = (time.perf_counter() - t0) / len(group)
                for i, fleet_res in zip(group, results, strict=True):
                    out[i] = (fleet_res, share)
                continue
        for i in group:
            t0 = time.perf_counter()
            sc, terrain = jobs[i]
            try:
                res: Any = Simulation(sc, terrain).run(log_every=_log_every(sc),
                                                       sinks=sinks_of(i))
            except Exception as exc:  # noqa: BLE001
                res = exc
            out[i] = (res, time.perf_counter() - t0)
    return out  # type: ignore[return-value]


def failed_row(m: Mission, exc: BaseException, wall_s: float = math.nan) -> dict[str, Any]:
    """The row of a mission that raised ``exc`` (metrics NaN)."""
    text = f"{type(exc).__name__}: {exc}".strip()
    return _row(m, {}, ok=False, error=text, aborted="", wall_s=wall_s, sim_s=math.nan)


def _row(m: Mission, values: dict[str, float], ok: bool, error: str, aborted: str,
         wall_s: float, sim_s: float) -> dict[str, Any]:
    row: dict[str, Any] = {"id": m.id, "index": m.index, "draw": m.draw, "grid_point": m.grid_point,
                           "seed": m.seed}
    for col, path in m.base.columns.items():
        row[col] = m.params[path]
    for key in m.base.metrics:
        v = values.get(key, math.nan)
        row[key] = float(v) if v is not None else math.nan
    row.update(ok=ok, error=error, aborted=aborted, wall_s=float(wall_s), sim_s=float(sim_s))
    return row


def mission_metrics(result: Any, scenario: Any, terrain: Any = None) -> dict[str, float]:
    """Every metric of one finished mission (floats; NaN when undefined).

    * the paper table's rows (``metrics.paper_metrics``, keyed by row key), when the
      scenario follows the paper mission's timeline (``metrics.is_paper_timeline``);
    * ``summarize()``'s ``max_formation_error``, ``max_formation_error_after_rendezvous``,
      ``max_formation_error_outside_step_switches`` and ``final_formation_error`` (fractions,
      Eq. 36 on true positions, not the followers' perceived error);
    * after the rendezvous (if the mission starts with one) and outside phases that begin with
      a step switch of formation (where the error restarts by design): ``peak_error_saturated`` /
      ``peak_error_unsaturated``, the largest formation error (fraction) over the steps
      where at least one follower's actuator is saturated / none is (NaN if there is no
      such step); ``saturation_time_s``, the time (s) with at least one follower saturated;
      (times are logged rows x the row interval, exact multiples of the time step)
    * ``mission_time_s``: simulated time (s) until the run ended, NaN if the mission was
      aborted (rendezvous timeout, interrupted);
    * ``collisions``: how many times a rover began to touch an obstacle (``collision`` events);
    * ``clearance_m``: with the mission's ``terrain``, the smallest distance of any rover's
      hull to any obstacle over the run (m, < 0: overlapping; NaN without obstacles);
    * ``estimate_growth_per_s``, ``estimate_min``, ``estimate_max``: the followers' estimates
      (``metrics.estimate_drift``: the largest |slope| over the run's second half, 1/s or
      s/m/s; the smallest and largest value of any estimate; NaN without a follower).
    """
    from ..metrics import (
        estimate_drift,
        hull_radii,
        is_paper_timeline,
        step_switch_phases,
        summarize,
    )

    res, sc = result, scenario
    out: dict[str, float] = {k: math.nan for k in SUMMARY_METRICS + DISTRIBUTION_METRICS}
    out["collisions"] = float(len(res.events_of("collision")))
    assert set(COUNT_METRICS) <= set(out)
    if res.t_s.size == 0:
        return out
    dt = sc.physics.dt_s
    s = summarize(res, sc)
    for k in SUMMARY_METRICS:
        out[k] = float(s[k])
    fe = res.formation_error
    after = np.ones(fe.shape, dtype=bool)
    if sc.phases and sc.phases[0].kind == "rendezvous":
        after = res.phase != 0
    # leave out the phases that begin with a step switch of formation: the slots jump there
    # and the error restarts by design (the paper mission's 80 s switch: ~290 % of the size)
    step = step_switch_phases(sc)
    if step:
        after &= ~np.isin(res.phase, step)
    sat_any = res.saturated[:, 1:].any(axis=1) if res.saturated.shape[1] > 1 else np.zeros(fe.shape, bool)
    sat, free = after & sat_any, after & ~sat_any
    out["peak_error_saturated"] = float(fe[sat].max()) if sat.any() else math.nan
    out["peak_error_unsaturated"] = float(fe[free].max()) if free.any() else math.nan
    row_dt = float(res.t_s[1] - res.t_s[0]) if res.t_s.size > 1 else dt
    out["saturation_time_s"] = float(sat.sum() * row_dt)
    out["mission_time_s"] = math.nan if res.aborted else res.t_s.size * row_dt
    out.update(estimate_drift(res))
    smallest = [] if terrain is None else terrain.smallest_clearance(res.xy_m, hull_radii(sc))
    if smallest:
        out["clearance_m"] = min(c for c, _, _ in smallest)
    if is_paper_timeline(sc):
        from ..metrics import paper_metrics

        with np.errstate(all="ignore"):
            for row in paper_metrics(res):
                out[row.key] = float(row.ours)
    return out


def warm_up() -> None:
    """Run a 50-step mission of two rovers on a map with every shape kind, alone and as two
    fleets of one world (loads MuJoCo, compiles or loads the numba kernels of both loops);
    never raises."""
    try:
        from ..batch import BatchSimulation
        from ..scenario import scenario_from_dict
        from ..sim import Simulation
        from ..terrain import terrain_from_dict

        sc = scenario_from_dict({
            "rovers": [{"name": "a"}, {"name": "b", "start_xy_m": [2.5, 0.0]}],
            "phases": [{"kind": "straight", "duration_s": 0.05, "speed_m_s": 1.0}]})
        zone = {"kind": "saturating", "mu": 0.3, "beta_s_per_m": 0.28}
        terrain = terrain_from_dict({
            "default": {"name": "e", "kind": "easy", "mu": 0.1, "beta_s_per_m": 0.07},
            "zones": [zone | {"name": "r", "shape": "rectangle", "center_m": [0, 5], "size_m": [1, 1]},
                      zone | {"name": "p", "shape": "polygon",
                              "vertices_m": [[9, 0], [10, 0], [10, 1], [9, 0]]},
                      {"name": "c", "kind": "obstacle", "shape": "circle", "center_m": [-5, 0],
                       "radius_m": 1.0}]})
        Simulation(sc, terrain).run()
        BatchSimulation([(sc, terrain), (sc, terrain)]).run()
    except Exception:  # noqa: BLE001 - a cold worker is slower, not wrong
        pass


def _fault_hook(m: Mission) -> None:
    """Test-only faults (environment variable :data:`FAULT_ENV`); nothing when unset."""
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    faults = json.loads(spec)
    if faults.get("sleep_s"):  # a slow mission (a driver killed while its workers run)
        time.sleep(float(faults["sleep_s"]))
    if m.index in faults.get("raise", []):
        raise RuntimeError(f"injected failure of mission {m.index}")
    kill = faults.get("kill")
    if kill and kill["index"] == m.index:
        marker = Path(kill["marker"]) if kill.get("marker") else None  # no marker: every time
        if marker is None or not marker.exists():
            if marker is not None:
                marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)


__all__ = ["FAULT_ENV", "failed_row", "mission_metrics", "run_batch", "simulate", "warm_up"]
