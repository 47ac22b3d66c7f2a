"""One fleet's run: the mission loop with sinks and monitors beside it.

There is one closed loop, :class:`rover_mj.fleet_loop.FleetLoop`: the controllers of any
number of fleets as arrays, stepped with the physics inside compiled code. A lone run is a
batch of one; :class:`Simulation` adds what a lone run has around the loop:

* sinks (the MCAP archive, the Rerun recording, a progress bar) that get the log block by
  block (``write_block(log, start, stop)``, every ``block_s`` of simulated time) and are
  closed with the events, also after an interruption or an error;
* monitors (``(callable(sim), every_steps)``: viewer, renderer) called after every
  ``every_steps``-th step;
* a stop request (``should_stop()``, polled every 100 steps: signals set it; the run ends at
  that safe point, so no sink is interrupted mid-write).

The loop returns to Python only at those points (and where its own rules need Python):
between them it runs without Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from .fleet_loop import FleetLoop
from .plant import Plant
from .record import Event, Result, rover_event  # noqa: F401 - re-exported for callers
from .scenario import Scenario
from .terrain import TerrainMap, load_terrain_map, uniform_terrain

#: a stop request is polled after every this many steps
STOP_POLL_STEPS = 100


def terrain_of(sc: Scenario) -> TerrainMap:
    """The scenario's terrain map (uniform when it names none)."""
    path = sc.terrain_path()
    if path is None:
        return uniform_terrain(sc.uniform_mu, sc.uniform_beta_s_per_m)
    return load_terrain_map(path)


class Simulation:
    """One fleet on one terrain: the mission loop for K = 1, with sinks and monitors.

    ``plant`` (the MuJoCo side), ``terrain``, ``sc`` and ``loop`` (the FleetLoop) are
    public; ``mass`` and ``fmax`` are the rovers' m_n and F_max (N,).
    """

    def __init__(self, scenario: Scenario, terrain: TerrainMap | None = None) -> None:
        self.sc = sc = scenario
        self.terrain = terrain if terrain is not None else terrain_of(sc)
        self.plant = Plant.from_scenario(sc, self.terrain)
        self.dt = sc.physics.dt_s
        self.mass, self.fmax = self.plant.mass_kg, self.plant.f_max_n
        self.loop = FleetLoop(self.plant, [sc], [self.terrain], [slice(0, self.plant.n)])

    @property
    def events(self) -> list[Event]:
        """The events so far (the live list)."""
        return self.loop.events[0]

    def run(self, duration_s: float | None = None, log_every: int = 1, sinks: Sequence = (),
            block_s: float = 1.0, monitors: Sequence = (),
            should_stop: Callable[[], bool] | None = None) -> Result:
        """Run for ``duration_s``; by default until the mission ends (or the scenario's
        ``duration_s`` when it sets one). A mission aborted (rendezvous timeout) ends the run.

        Row i holds the state observed at t_i, the commands and forces computed from it, and
        the estimates used in that step (every ``log_every``-th step is logged). Every
        ``block_s`` of simulated time the new rows go to each sink; at the end, also after a
        stop request or an error, the sinks get the last rows and are closed (``close(events)``),
        so their files are complete. ``Result.aborted`` says "interrupted" after a stop request.
        """
        loop = self.loop
        loop.begin(duration_s, log_every)
        log = loop.result_view(0)  # views of the loop's log: what the sinks read
        block_rows = max(1, int(round(block_s / (self.dt * log_every))))
        flushed, interrupted = 0, False
        try:
            while True:
                k_end = self._next_yield(loop.k, flushed, block_rows, log_every, sinks,
                                         monitors, should_stop is not None)
                active = loop.run_to(k_end)
                j = loop.k - 1  # the step just done (the yield is after it)
                if j < 0:
                    break
                row = loop.row
                if sinks and row - flushed >= block_rows:
                    for sink in sinks:
                        sink.write_block(log, flushed, row)
                    flushed = row
                for fn, every in monitors:
                    if j % every == 0:
                        fn(self)
                if not active:
                    break
                if should_stop is not None and j % STOP_POLL_STEPS == 0 and should_stop():
                    interrupted = True
                    break
        finally:
            row = loop.row
            for sink in sinks:
                sink.write_block(log, flushed, row)
                sink.close(loop.events[0])
        res = loop.results()[0]
        if interrupted:
            res.aborted = "interrupted"
        return res

    @staticmethod
    def _next_yield(k: int, flushed: int, block_rows: int, log_every: int, sinks: Sequence,
                    monitors: Sequence, polls: bool) -> int:
        """The step count at which the loop must come back: after the next step that fills a
        sink block, is a monitor's, or polls the stop request (the smallest of them)."""
        due = [np.iinfo(np.int64).max - 1]
        if sinks:  # the step after which row (= step // log_every + 1) reaches the block
            due.append(max(k, (flushed + block_rows - 1) * log_every))
        for _, every in monitors:
            due.append(math.ceil(k / every) * every)
        if polls:
            due.append(math.ceil(k / STOP_POLL_STEPS) * STOP_POLL_STEPS)
        return min(due) + 1
