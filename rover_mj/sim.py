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

from collections.abc import Callable, Sequence

from .fleet_loop import FleetLoop
from .plant import Plant
from .record import Event, Result, rover_event  # noqa: F401 - re-exported for callers
from .scenario import Scenario
from .terrain import TerrainMap, load_terrain_map, uniform_terrain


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
            should_stop: Callable[[], bool] | None = None, bounded: bool = False) -> Result:
        """Run for ``duration_s``; by default until the mission ends (or the scenario's
        ``duration_s`` when it sets one). A mission aborted (rendezvous timeout) ends the run.

        Row i holds the state observed at t_i, the commands and forces computed from it, and
        the estimates used in that step (every ``log_every``-th step is logged). Every
        ``block_s`` of simulated time the new rows go to each sink; at the end, also after a
        stop request or an error, the sinks get the last rows and are closed (``close(events)``),
        so their files are complete. ``Result.aborted`` says "interrupted" after a stop request.
        ``bounded``: memory bounded by the block, not by the run; the Result is then the run's
        digest (``FleetLoop.drive``, rover_mj.digest).
        """
        monitors = tuple((_bind(fn, self), every) for fn, every in monitors)
        return self.loop.drive(duration_s, log_every, {0: tuple(sinks)}, block_s, monitors,
                               should_stop, bounded=bounded)[0]


def _bind(fn: Callable, sim: Simulation) -> Callable[[], None]:
    """A monitor of the simulation as the loop calls it (no argument)."""
    return lambda: fn(sim)
