"""K independent fleets in one compiled MuJoCo world, stepped together.

Each fleet keeps its own scenario (gains, start positions, timeline, channels, seed) and
its own terrain friction; the fleets share one world: one model, one ``mj_step`` per time
step for all rovers of all fleets. Fleets never interact: rovers never touch each other
(collision bits, world.xml) and the fleets' maps must have the same geometry (same zones,
same shapes, same obstacles; only ``mu`` and ``beta_s_per_m`` may differ), so one set of
obstacles serves all, the same MuJoCo Jacobian mode alone (dense below 60 dofs, sparse
from 60: the batch's world is forced to that mode, whatever its own size) and the same
sharing class (:func:`sharing_class`: where MuJoCo's unrolled sums would round a rover
differently, its fleet runs alone). :func:`batch_groups` splits a list of missions into
such groups.

A fleet in a batch follows the same trajectory as alone, bit for bit: MuJoCo integrates
independent kinematic trees independently (the mass matrix is block diagonal, contacts and
friction constraints are per island), and each fleet's controller sees exactly its own
rovers (tests/test_batch.py checks identity on the paper mission's features).

The controllers of all fleets run as arrays over every rover of every fleet
(:class:`rover_mj.fleet_loop.FleetLoop`: compiled calls per step, Python only where
something happens); the physics, the adapters and the terrain lookup run once for the
whole batch. See docs/sweeps.md for the measured cost.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError
from .fleet_loop import FleetLoop
from .plant import Plant
from .route import is_route
from .scenario import Scenario
from .sim import Result, terrain_of
from .terrain import TerrainMap
from .world import build_world

if TYPE_CHECKING:
    from .scenario_types import Rover


def _geometry(tm: TerrainMap) -> dict:
    """The map without its friction values (what fleets of one world must share)."""
    d = tm.to_dict()
    d.pop("name", None)
    d.pop("description", None)
    for z in [d["default"], *d["zones"]]:
        z.pop("mu", None)
        z.pop("beta_s_per_m", None)
    return d


#: MuJoCo's jacobian "auto" is sparse from this many dofs on (mj_isSparse, MuJoCo 4.0.1)
SPARSE_FROM_NV = 60
_NV_CACHE: dict[tuple[str, str, str], int] = {}


def _rover_nv(rover, base_dir: Path) -> int:
    """Degrees of freedom of one rover of this model (its MJCF compiled alone, cached)."""
    import mujoco

    from .rovers import REGISTRY

    adapter = REGISTRY[rover.model]
    path = str(adapter.mjcf_path(rover, base_dir))
    ext = getattr(rover, "external", None)
    key = (rover.model, path, getattr(ext, "body", "") if rover.model == "external_diff_drive"
           else "")
    if key not in _NV_CACHE:
        spec = mujoco.MjSpec.from_file(path)
        root = adapter.root_body(spec, rover)
        world = mujoco.MjSpec()
        world.worldbody.add_frame().attach_body(root, "r/", "")
        _NV_CACHE[key] = int(world.compile().nv)
    return _NV_CACHE[key]


def solo_sparse(sc: Scenario) -> bool:
    """Whether the fleet's own world (alone) uses MuJoCo's sparse Jacobian (auto: nv >= 60).

    Sparse and dense solve the same equations with different rounding, so a batch forces
    the mode its fleets have alone: that keeps each fleet bit-identical to its solo run.
    """
    return sum(_rover_nv(r, sc.base_dir) for r in sc.rovers) >= SPARSE_FROM_NV


#: MuJoCo's vector kernels (mju_dot & co.) sum in unrolled blocks of up to this many entries
DOF_BLOCK = 8


def sharing_class(sc: Scenario) -> str:
    """Which fleets a fleet may share a world with and stay bit-identical to its run alone.

    MuJoCo's dense row products (constraint Jacobians, mass matrix) sum in unrolled blocks
    of 4 or 8 entries, so a rover's rounding depends on where its dofs start relative to
    those blocks and on the world's dof count. The shared world attaches rovers grouped by
    model across fleets, so a fleet's rovers need not be contiguous there. Hence:

    * ``"point_mass"``: fleets of point masses only (slide joints) are exact in any world of
      such fleets (tested, obstacle contacts included);
    * ``"blocks"``: fleets of other rovers only, each rover with a multiple of DOF_BLOCK dofs
      (the shipped wheeled models: 6 + 2), share with each other: every rover then starts
      on a block boundary, alone and in the batch, and every world's dof count is a multiple;
    * ``""``: anything else (e.g. a point-mass leader with wheeled followers) runs alone.

    docs/sweeps.md records the mismatches this avoids.
    """
    models = {r.model for r in sc.rovers}
    if models == {"point_mass"}:
        return "point_mass"
    if "point_mass" in models or any(_rover_nv(r, sc.base_dir) % DOF_BLOCK for r in sc.rovers):
        return ""
    return "blocks"


def _world_key(sc: Scenario, tm: TerrainMap) -> str | None:
    """Fleets with equal keys can share one world (None: the fleet runs alone)."""
    import json

    cls = sharing_class(sc)
    if not cls:
        return None
    if cls == "blocks" and tm.elevation is not None:
        # wheeled rovers drive on a heightfield sized by their own mission's reach
        # (rover_mj.world): another fleet's world would sample it elsewhere
        return None
    # wheeled fleets share only with fleets of their size and kind of mission: a lone wheeled
    # leader beside a 3-rover fleet drifted from its run alone (3.4e-12 m in 30 s; 2 + 2,
    # 3 + 3, 1 + 1 exact), and so did a route fleet beside a timed one (2.3e-9 m in 25 s;
    # the cause is not found: the rule is conservative)
    size = (len(sc.rovers), is_route(sc)) if cls == "blocks" else None
    return json.dumps([sc.physics.dt_s, sc.physics.g_m_s2, solo_sparse(sc), cls, _geometry(tm),
                       size], sort_keys=True)


def batch_groups(jobs: Sequence[tuple[Scenario, TerrainMap | None]], max_fleets: int = 64
                 ) -> list[list[int]]:
    """Indices of ``jobs`` grouped so that each group can share one world (same dt, g, map
    geometry and sharing class), at most ``max_fleets`` per group, in the jobs' order."""
    groups: dict[str, list[list[int]]] = {}
    order: list[list[int]] = []
    for i, (sc, tm) in enumerate(jobs):
        try:
            key = _world_key(sc, tm if tm is not None else terrain_of(sc))
        except Exception:  # noqa: BLE001 - it fails in its own world: one failed row
            key = None
        if key is None:  # runs alone
            order.append([i])
            continue
        lst = groups.setdefault(key, [])
        if not lst or len(lst[-1]) >= max_fleets:
            lst.append([])
            order.append(lst[-1])
        lst[-1].append(i)
    return order


class BatchSimulation:
    """K fleets (scenario, terrain) in one world; ``run()`` returns one Result per fleet."""

    def __init__(self, jobs: Sequence[tuple[Scenario, TerrainMap | None]],
                 **loop_options: int) -> None:
        """``loop_options``: passed to :class:`~rover_mj.fleet_loop.FleetLoop` (tests)."""
        if not jobs:
            raise ValueError("BatchSimulation needs at least one fleet")
        scs = [sc for sc, _ in jobs]
        tms = [tm if tm is not None else terrain_of(sc) for sc, tm in jobs]
        if len(scs) > 1:
            classes = {sharing_class(sc) for sc in scs}
            if "" in classes or len(classes) > 1:
                raise InputError(scs[0].source, "", "these fleets cannot share a world and stay "
                                 "exact: their sharing classes (batch.sharing_class) are "
                                 f"{sorted(classes)}; use batch_groups()")
            keys = {_world_key(sc, tm) for sc, tm in zip(scs, tms, strict=True)}
            if len(keys) > 1 or None in keys:  # (None: a fleet that must run alone)
                raise InputError(scs[0].source, "", "fleets of one batch must share dt, g, the "
                                 "terrain map's geometry (only zone friction may differ) and "
                                 "their solver mode alone (fewer or more than 60 dofs); use "
                                 "batch_groups()")
        from .rovers import REGISTRY

        rovers: list[Rover]
        rovers, slices, fleet_of = [], [], []
        for k, sc in enumerate(scs):
            a = len(rovers)
            for r in sc.rovers:
                r2 = dataclasses.replace(r, name=f"fleet{k}.{r.name}")
                if r.model == "external_diff_drive":  # its file, resolved as alone (absolute:
                    # the combined world would resolve a relative one against base_dir again)
                    path = str(Path(REGISTRY[r.model].mjcf_path(r, sc.base_dir)).resolve())
                    r2 = dataclasses.replace(r2, external=dataclasses.replace(r.external, file=path))
                rovers.append(r2)
            slices.append(slice(a, len(rovers)))
            fleet_of += [k] * len(sc.rovers)
        combined = dataclasses.replace(scs[0], rovers=tuple(rovers))
        import mujoco

        mode = mujoco.mjtJacobian.mjJAC_SPARSE if solo_sparse(scs[0]) else mujoco.mjtJacobian.mjJAC_DENSE
        self.plant = Plant(build_world(combined, tms[0], jacobian=mode), tms[0],
                           combined.physics.g_m_s2)
        n_zones = len(tms[0].zone_names())
        mu = np.array([[z.mu for z in (tm.default, *tm.zones)] for tm in tms], dtype=float)
        beta = np.array([[z.beta_s_per_m for z in (tm.default, *tm.zones)] for tm in tms],
                        dtype=float)
        assert mu.shape == (len(tms), n_zones)
        self.plant.set_zone_tables(np.array(fleet_of), mu, beta)
        self.scenarios, self.terrains, self.slices = scs, tms, slices
        #: the controllers of every fleet, as arrays (rover_mj.fleet_loop)
        self.loop = FleetLoop(self.plant, scs, tms, slices, **loop_options)

    @property
    def k(self) -> int:
        """Number of fleets."""
        return len(self.scenarios)

    def run(self, duration_s: float | None = None, log_every: int = 1,
            sinks: dict[int, tuple] | None = None, block_s: float = 1.0) -> list[Result]:
        """Run every fleet as :meth:`Simulation.run` would alone (until its mission ends, or
        ``duration_s``); a fleet that is done gets zero force (and coasts to rest) while the
        others go on. ``sinks``: fleet index -> its sinks (an archive of chosen missions),
        fed block by block as a lone run feeds its own (FleetLoop.drive).
        A BatchSimulation runs once (``loop`` holds its state: ``loop.begin``/``loop.run_to``/
        ``loop.results`` step it by hand).
        """
        return self.loop.drive(duration_s, log_every, sinks, block_s)
