"""The plant: the one place that reads MjData and applies forces.

It owns the compiled world, the rover groups (adapters behind the rover seam)
and the terrain map. Per control step:

    obs = plant.observe()           # planar state + terrain truth at time t
    ...controllers compute desired forces F_d (N, 2), newtons...
    sat = plant.step(F_d)          # saturate, apply terrain, integrate to t + dt

The loop is ``mj_step2`` (integrate) then ``mj_step1`` (kinematics and
velocities at the new state), so observations always reflect the current state.
Controllers, estimators, formations and the mission timeline never see MjData.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from . import mjc
from .elevation import elevation_kernel, grade_kernel, normal_load_kernel
from .laws.planar import norm2_array
from .plant_kernel import KIND_POINT_MASS, KIND_WHEELED
from .scenario import Scenario
from .terrain import TerrainMap
from .world import World, build_world


@dataclass
class Observation:
    """Fleet state at time ``t_s`` (arrays are views owned by the plant: copy to keep)."""

    t_s: float
    xy_m: np.ndarray  # (N, 2) position r_n
    v_m_s: np.ndarray  # (N, 2) velocity v_n
    heading_rad: np.ndarray  # (N,) psi_n (kept at rest)
    speed_m_s: np.ndarray  # (N,) |v_n|
    mu: np.ndarray  # (N,) true Coulomb coefficient under each rover
    beta_s_per_m: np.ndarray  # (N,) true viscous coefficient under each rover
    zone: np.ndarray  # (N,) int zone index (0 = default, see TerrainMap.zone_names)


class Plant:
    """Fleet of rovers in a compiled MuJoCo world on a terrain map."""

    def __init__(self, world: World, terrain: TerrainMap, g_m_s2: float) -> None:
        self.world, self.terrain = world, terrain
        self.model, self.data = world.model, world.data
        self.names = world.rover_names
        self.n = n = len(self.names)
        self.g = float(g_m_s2)
        self.dt = float(self.model.opt.timestep)
        self.mass_kg = np.zeros(n)
        self.f_max_n = np.zeros(n)
        self._groups: list[tuple[Any, slice | np.ndarray, tuple | None]] = []
        for group, idx in world.groups:
            a, b = int(idx[0]), int(idx[-1]) + 1
            sl: slice | np.ndarray = slice(a, b)
            if not np.array_equal(idx, np.arange(a, b)):
                sl = idx  # non-contiguous fleet indices (mixed fleets): fancy indexing
            self._groups.append((group, sl, self._probes(group)))
            self.mass_kg[sl] = group.mass_kg
            self.f_max_n[sl] = group.f_max_n
        self.xy_m = np.zeros((n, 2))
        self.v_m_s = np.zeros((n, 2))
        self.heading_rad = np.zeros(n)
        self.speed_m_s = np.zeros(n)
        self.mu = np.zeros(n)
        self.beta_s_per_m = np.zeros(n)
        self.zone = np.zeros(n, dtype=np.int32)
        self.f_applied_n = np.zeros((n, 2))
        # the ground under each rover (a map with [elevation], rover_mj.elevation): height
        # (m), gradient, grade (-grad h / sqrt(1 + |grad h|^2)) and cos(theta)
        self._elevation = terrain.elevation
        self._elevation_arrays = (terrain.elevation.arrays() if terrain.elevation is not None
                                  else (np.zeros((0, 6)), np.zeros((0, 0)), np.ones(3)))
        self.z_m, self._grad = np.zeros(n), np.zeros((n, 2))
        self.grade, self.cos_t = np.zeros((n, 2)), np.ones(n)
        #: (N,) measured yaw rate of rovers whose heading is a body's (wheeled), NaN otherwise
        self.yaw_rate_rad_s = np.full(n, np.nan)
        self._yaw_groups = [(g, idx) for g, idx in world.groups if hasattr(g, "yaw_rate")]
        self.saturated = np.zeros(n, dtype=bool)
        self._obs = Observation(0.0, self.xy_m, self.v_m_s, self.heading_rad, self.speed_m_s,
                                self.mu, self.beta_s_per_m, self.zone)
        # which rover (fleet index) each geom belongs to, -1 for the world (obstacles)
        names = {f"{name}/": i for i, name in enumerate(self.names)}
        self.geom_rover = np.full(self.model.ngeom, -1, dtype=np.int64)
        self.geom_obstacle = np.zeros(self.model.ngeom, dtype=bool)
        obstacles = {f"zone/{z.name}" for z in terrain.obstacles()}
        for g in range(self.model.ngeom):
            body = self.model.body(self.model.geom_bodyid[g]).name
            for prefix, i in names.items():
                if body.startswith(prefix):
                    self.geom_rover[g] = i
            self.geom_obstacle[g] = self.model.geom(g).name in obstacles
        self._zone_tables: tuple | None = None  # batched fleets: per-fleet (mu, beta) per zone, see below
        self._contacts_t, self._contacts = -1.0, np.zeros(n, dtype=bool)
        mujoco.mj_step1(self.model, self.data)
        self._read()
        self._warnings_seen = np.array(self.data.warning.number, dtype=np.int64)

    def set_f_max(self, rover: int, f_max_n: float) -> None:
        """Rover ``rover`` (plant index) now has F_max = ``f_max_n`` (N): its adapter's limit
        (Eqs. 9-10), which the compiled step reads in place."""
        group, i = self._group_of(rover)
        group.set_f_max(i, float(f_max_n))
        self.f_max_n[rover] = f_max_n

    def set_actuator_dead(self, rover: int, axis: str) -> None:
        """Rover ``rover``'s actuator ``axis`` (one of its group's ``actuators``) delivers
        nothing from now on (docs/faults.md)."""
        group, i = self._group_of(rover)
        group.set_actuator_dead(i, group.actuators.index(axis))

    def _group_of(self, rover: int) -> tuple:
        """(group, index in it) of plant rover ``rover``."""
        for group, sl, _ in self._groups:
            idx = np.arange(self.n)[sl]
            hit = np.flatnonzero(idx == rover)
            if hit.size:
                return group, int(hit[0])
        raise IndexError(rover)

    def profiler_off(self):
        """A context in which MuJoCo steps without its profiler's clock (rover_mj.mjc)."""
        return mjc.profiler_off()

    def reset_warnings(self) -> None:
        """Zero MuJoCo's warning counters: a run counts only its own (MuJoCo's automatic
        reset also zeroes them and then counts 1, which a non-zero start would hide)."""
        self.data.warning.number[:] = 0
        self._warnings_seen[:] = 0

    def warning_count(self) -> int:
        """MuJoCo's warnings so far, all kinds (mjData.warning[].number summed)."""
        return int(np.sum(self.data.warning.number))

    def new_warnings(self) -> list[tuple[str, int, str]]:
        """MuJoCo's warnings since the last call: (kind, rover index or -1, what MuJoCo says).

        The rover is found from the warning's index (a dof, joint, actuator) where the kind
        has one (a non-finite or huge qacc, qvel, qpos or control)."""
        now = np.array(self.data.warning.number, dtype=np.int64)
        out = []
        m = self.model
        for i in np.flatnonzero(now != self._warnings_seen):
            kind = mujoco.mjtWarning(int(i)).name.removeprefix("mjWARN_")
            info = int(self.data.warning[i].lastinfo)
            body = -1
            if kind in ("BADQACC", "BADQVEL") and 0 <= info < m.nv:
                body = int(m.dof_bodyid[info])
            elif kind == "BADQPOS" and 0 <= info < m.nq:
                body = int(m.jnt_bodyid[np.searchsorted(m.jnt_qposadr, info, side="right") - 1])
            elif kind == "BADCTRL" and 0 <= info < m.nu:
                trn, tid = int(m.actuator_trntype[info]), int(m.actuator_trnid[info, 0])
                if trn == int(mujoco.mjtTrn.mjTRN_JOINT):
                    body = int(m.jnt_bodyid[tid])
                elif trn == int(mujoco.mjtTrn.mjTRN_SITE):
                    body = int(m.site_bodyid[tid])  # (a tendon's rover is not looked for)
            rover = -1
            if body >= 0:
                name = m.body(body).name
                rover = next((r for r, nm in enumerate(self.names) if name.startswith(f"{nm}/")),
                             -1)
            out.append((kind, rover, f"{kind} (index {info})"))
        self._warnings_seen = now
        return out

    def set_zone_tables(self, fleet_of_rover: np.ndarray, mu: np.ndarray, beta: np.ndarray) -> None:
        """Give each rover its own fleet's friction: K fleets on maps of one geometry.

        ``fleet_of_rover`` (N,) int, ``mu``/``beta`` (K, Z) per fleet and zone index. The
        zone is looked up in the shared map; mu and beta then come from the rover's fleet's
        row (the same floats its own map holds, so a fleet sees exactly its own terrain).
        """
        fleet = np.asarray(fleet_of_rover, dtype=np.int64)
        probes: list[np.ndarray | None] = []
        for _, sl, pr in self._groups:
            if pr is not None:
                k = pr[1].shape[1]
                probes.append(np.repeat(fleet[sl], k).reshape(-1, k))
            else:
                probes.append(None)
        self._zone_tables = (fleet, np.ascontiguousarray(mu, dtype=float),
                             np.ascontiguousarray(beta, dtype=float), probes)
        self._read()

    @staticmethod
    def _probes(group) -> tuple[np.ndarray, ...] | None:
        """Buffers (xy, mu, beta, zone, and the elevation's h and grad scratch) for a group
        that samples terrain at its own points."""
        k = int(getattr(group, "terrain_probes", 1))
        if k <= 1:
            return None
        n = group.n
        return (np.zeros((n, k, 2)), np.zeros((n, k)), np.zeros((n, k)),
                np.zeros((n, k), dtype=np.int32), np.zeros(n * k), np.zeros((n * k, 2)))

    def contacts(self) -> np.ndarray:
        """(N,) bool: rovers touching an obstacle now (wheels on the ground do not count).

        Computed once per time step (fleets sharing the world ask for it each); do not modify.
        """
        if self._contacts_t == self.data.time:
            return self._contacts
        self._contacts_t = float(self.data.time)
        self._contacts = touching = np.zeros(self.n, dtype=bool)
        if not self.data.ncon:
            return touching
        g1, g2 = self.data.contact.geom1, self.data.contact.geom2
        hit1 = self.geom_obstacle[g2] & (self.geom_rover[g1] >= 0)
        hit2 = self.geom_obstacle[g1] & (self.geom_rover[g2] >= 0)
        touching[self.geom_rover[g1[hit1]]] = True
        touching[self.geom_rover[g2[hit2]]] = True
        return touching

    @property
    def n_contacts(self) -> int:
        """Contacts of any kind now (wheels on the ground too): 0 means nobody touches anything."""
        return int(self.data.ncon)

    @classmethod
    def from_scenario(cls, scenario: Scenario, terrain: TerrainMap) -> Plant:
        """Build the world of ``scenario`` and wrap it."""
        return cls(build_world(scenario, terrain), terrain, scenario.physics.g_m_s2)

    @property
    def t_s(self) -> float:
        """Simulation time (s)."""
        return float(self.data.time)

    def _read(self) -> None:
        for group, sl, _ in self._groups:
            if isinstance(sl, slice):
                group.read_state(self.xy_m[sl], self.v_m_s[sl], self.heading_rad[sl])
            else:
                xy, v, h = self.xy_m[sl], self.v_m_s[sl], self.heading_rad[sl]
                group.read_state(xy, v, h)
                self.xy_m[sl], self.v_m_s[sl], self.heading_rad[sl] = xy, v, h
        for group, idx in self._yaw_groups:
            self.yaw_rate_rad_s[idx] = group.yaw_rate()
        norm2_array(self.v_m_s[:, 0], self.v_m_s[:, 1], out=self.speed_m_s)  # (as the loop)
        if self._elevation is not None:
            elevation_kernel(self.xy_m, *self._elevation_arrays, self.z_m, self._grad)
            grade_kernel(self._grad, self.grade, self.cos_t)
        self.terrain.lookup_into(self.xy_m, self.mu, self.beta_s_per_m, self.zone)
        if self._zone_tables is not None:
            fleet, mu_tab, beta_tab, _ = self._zone_tables
            self.mu[:] = mu_tab[fleet, self.zone]
            self.beta_s_per_m[:] = beta_tab[fleet, self.zone]
        self.sync()

    def observe(self) -> Observation:
        """The fleet's state and the terrain truth under each rover, now."""
        return self._obs

    def step(self, f_desired_n: np.ndarray) -> np.ndarray:
        """Apply desired planar forces (N, 2) in newtons for one time step.

        Returns the (N,) saturation flags; ``self.f_applied_n`` holds the force
        each rover's actuators actually deliver (|F| <= F_max).
        """
        for gi, (group, sl, probes) in enumerate(self._groups):
            if isinstance(sl, slice):
                self.saturated[sl] = group.actuate(f_desired_n[sl], self.f_applied_n[sl])
            else:
                out = self.f_applied_n[sl]
                self.saturated[sl] = group.actuate(f_desired_n[sl], out)
                self.f_applied_n[sl] = out
            if probes is None:
                if self._elevation is not None:
                    group.set_grade(self.grade[sl], self.cos_t[sl])
                group.apply_terrain(self.mu[sl], self.beta_s_per_m[sl])
            else:  # the terrain under each of the model's own probe points (e.g. wheels)
                xy, mu, beta, zone, ph, pgrad = probes
                group.probe_points(xy)
                self.terrain.lookup_into(xy.reshape(-1, 2), mu.reshape(-1), beta.reshape(-1),
                                         zone.reshape(-1))
                if self._zone_tables is not None:
                    _, mu_tab, beta_tab, fleets = self._zone_tables
                    mu[:] = mu_tab[fleets[gi], zone]
                    beta[:] = beta_tab[fleets[gi], zone]
                if self._elevation is not None:  # under the normal load at each probe
                    normal_load_kernel(xy.reshape(-1, 2), *self._elevation_arrays,
                                       mu.reshape(-1), beta.reshape(-1), ph, pgrad)
                group.apply_terrain(mu, beta)
        mujoco.mj_step2(self.model, self.data)
        for group, _, _ in self._groups:
            group.after_step()
        mujoco.mj_step1(self.model, self.data)
        self._read()
        return self.saturated

    def sync(self) -> None:
        """After compiled steps (rover_mj.plant_kernel): the observation's time is MuJoCo's."""
        self._obs.t_s = float(self.data.time)

    def kernel(self) -> tuple:
        """What the compiled loop needs to step this plant: ``(compiled, abi, phys)``, with
        ``phys`` the arguments of rover_mj.plant_kernel.physics_step after ``abi`` (groups,
        scratch, zone map, friction tables, geoms). ``compiled`` is False when a rover group
        has no compiled kernel (``RoverGroup.kernel_kind == 0``) or the world has more than
        one group of a kind: the loop then calls :meth:`step` from Python at every step (the
        per-step fallback; same behaviour, slower)."""
        n, data, model = self.n, self.data, self.model
        kinds = [g.kernel_kind for g, _, _ in self._groups]
        compiled = (all(k in (KIND_POINT_MASS, KIND_WHEELED) for k in kinds)
                    and kinds.count(KIND_POINT_MASS) <= 1 and kinds.count(KIND_WHEELED) <= 1)
        every = np.arange(n, dtype=np.int64)
        z1, z2, i2 = np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2), np.int64)
        pm_idx, wh_idx = np.zeros(0, np.int64), np.zeros(0, np.int64)
        # typed placeholders for an absent group
        pm = (z2, z2, z2, z2, z2, z1, z1, z2, z1, np.zeros(0, bool), z2, self.dt, z2, z2, z1)
        wh = (data.qpos, data.qvel, np.zeros(0, np.int64), np.zeros(0, np.int64), z2, z1, z1,
              z1, z1, z1, z1, z1, z1, z1, i2, np.zeros((0, 2, 2)), z2, z2, z2, data.ctrl,
              np.zeros(0, bool), z1, i2, z2, z2, model.dof_frictionloss, model.dof_damping, z1,
              z2)
        probe = (np.zeros((0, 2, 2)), z2, z2, np.zeros((0, 2), np.int32), i2, z2, z2, z1, z2)
        for gi, (group, sl, probes) in enumerate(self._groups if compiled else ()):
            if group.kernel_kind == KIND_POINT_MASS:
                pm_idx, pm = every[sl], group.kernel()
            else:
                wh_idx, wh = every[sl], group.kernel()
                assert probes is not None  # a wheeled group samples at its wheels
                xy, mu, beta, zone, ph, pgrad = probes
                fleets = (self._zone_tables[3][gi] if self._zone_tables is not None
                          else np.zeros(mu.shape, np.int64))
                probe = (xy, mu, beta, zone, np.ascontiguousarray(fleets, dtype=np.int64),
                         np.zeros((len(wh_idx), 2)), np.zeros((len(wh_idx), 2)), ph, pgrad)
        g, w = len(pm_idx), len(wh_idx)
        scratch = (np.zeros(g), np.zeros(g), np.zeros((g, 2)), np.zeros((g, 2)), np.zeros(g),
                   np.zeros((w, 2)), np.zeros((w, 2)), np.zeros(w))
        zones = self.terrain.lookup_arrays()
        if self._zone_tables is not None:
            fleet, mu_tab, beta_tab, _ = self._zone_tables
            tables = (np.ones(1, bool), fleet, mu_tab, beta_tab)
        else:
            tables = (np.zeros(1, bool), np.zeros(n, np.int64), np.zeros((1, 1)), np.zeros((1, 1)))
        geoms = (self.geom_rover, self.geom_obstacle, np.zeros(n, dtype=bool))
        elev = (np.array([self._elevation is not None]), *self._elevation_arrays, self.z_m,
                self._grad, self.grade, self.cos_t)
        phys = (pm_idx, pm, wh_idx, wh, probe, scratch, zones, tables, geoms, elev)
        return compiled, mjc.abi(model, data), phys

    @property
    def can_tip(self) -> bool:
        """Whether a rover of this world can tip (a model whose ``tilt_rad`` is not None)."""
        return any(group.tilt_rad() is not None for group, _, _ in self._groups)

    def tilt_rad(self) -> np.ndarray:
        """(N,) chassis tilt from the vertical (rad); 0 for models that cannot tip."""
        out = np.zeros(self.n)
        for group, sl, _ in self._groups:
            t = group.tilt_rad()
            if t is not None:
                out[sl] = t
        return out

    def terrain_force_n(self) -> np.ndarray:
        """(N, 2) terrain force applied in the last step (NaN where a model does not report it)."""
        out = np.full((self.n, 2), np.nan)
        for group, sl, _ in self._groups:
            f = group.terrain_force_n()
            if f is not None:
                out[sl] = f
        return out
