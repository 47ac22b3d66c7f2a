"""The paper's point-mass rover (Sec. II.B) behind the rover seam.

MJCF: ``models/rovers/point_mass.xml``: a body on planar slide joints ``x``, ``y``
with force motors ``fx``, ``fy`` (gear 1, N). Terrain acts as a per-step
generalized force on the two slide dofs (``qfrc_applied``):

* viscous  F_v = -beta m g v                                    (Eq. 13)
* Coulomb  F_c = -mu m g s with exact stiction                  (Eq. 12)

The Coulomb part is an implicit, velocity-level law (see docs/physics.md): the
velocity at the end of the step is predicted without Coulomb from everything
else acting in that step (clamped actuator force, viscous force) and the mass
MuJoCo integrates (body mass plus armature). If Coulomb friction can stop the
rover within the step, it cancels the predicted velocity exactly (the rover stops
and, after the step, its velocity is snapped to exactly 0); otherwise it acts
with magnitude mu m g against the predicted velocity. The force is overwritten,
never accumulated, every step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from ..errors import InputError
from ..laws.saturation import dead_axes_into, saturate_norm_into
from .base import RoverGroup, RoverModel
from .point_mass_kernels import (
    read_kernel,
    snap_kernel,
    terrain_kernel,
)


def _contiguous(idx: np.ndarray, what: str) -> slice:
    flat = idx.ravel()
    if not np.array_equal(flat, np.arange(flat[0], flat[0] + flat.size)):
        raise RuntimeError(f"point_mass group: {what} addresses are not contiguous: {flat}")
    return slice(int(flat[0]), int(flat[0] + flat.size))


#: the point mass's motors, one per slide axis (an actuator_dead fault names one)
AXES = ("x", "y")


class PointMassGroup(RoverGroup):
    """All point-mass rovers of a world, as views into MjData."""

    actuators = AXES

    def __init__(
        self, model: Any, data: Any, prefixes: Sequence[str], rovers: Sequence[Any], g_m_s2: float
    ) -> None:
        self.n = n = len(prefixes)
        self.model, self.data = model, data
        jid = np.array([[model.joint(p + a).id for a in ("x", "y")] for p in prefixes])
        aid = np.array([[model.actuator(p + a).id for a in ("fx", "fy")] for p in prefixes])
        bid = np.array([model.body(p + "base").id for p in prefixes])
        qsl = _contiguous(model.jnt_qposadr[jid], "qpos")
        dsl = _contiguous(model.jnt_dofadr[jid], "dof")
        asl = _contiguous(aid, "actuator")
        # Views: resolved once, no named access and no copies in the hot loop.
        self._qpos = data.qpos[qsl].reshape(n, 2)
        self._qvel = data.qvel[dsl].reshape(n, 2)
        self._ctrl = data.ctrl[asl].reshape(n, 2)
        self._qfrc = data.qfrc_applied[dsl].reshape(n, 2)
        self._offset = model.body_pos[bid, :2].copy()
        self.mass_kg = model.body_mass[bid].copy()
        self.f_max_n = np.array([float(r.f_max_n) for r in rovers])
        self.g = float(g_m_s2)
        self.dt = float(model.opt.timestep)
        # The mass MuJoCo integrates on each slide dof: body mass + armature.
        self._m_eff = self.mass_kg[:, None] + model.dof_armature[dsl].reshape(n, 2)
        _check_diagonal_mass(model, data, dsl, self._m_eff)
        self._heading = np.array([np.deg2rad(float(r.start_heading_deg)) for r in rovers])
        self._m_g = self.mass_kg * self.g
        self._stop = np.zeros(n, dtype=bool)
        self._saturated = np.zeros(n, dtype=bool)
        self._f_terrain = np.zeros((n, 2))
        self._gain = np.ones((n, 2))  # per axis: 1 alive, 0 dead (an actuator_dead fault)
        self._slope = np.zeros((n, 2))  # the ground's grade under each (see set_grade)
        self._cos = np.ones(n)

    def read_state(self, xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray) -> None:
        read_kernel(self._offset, self._qpos, self._qvel, self._heading, xy_m, v_m_s, heading_rad)

    def actuate(self, f_desired_n: np.ndarray, f_out_n: np.ndarray) -> np.ndarray:
        # F = sat{|F_d|, F_max} u   (Eqs. 9-10, 30, 39); |F_j| <= |F| <= F_max, so the
        # per-axis ctrlrange/forcerange (+-F_max) never clip: they are the outer guard.
        saturate_norm_into(f_desired_n, self.f_max_n, f_out_n, self._saturated)
        dead_axes_into(f_out_n, self._gain, self.f_max_n, self._saturated)  # docs/faults.md
        self._ctrl[...] = f_out_n
        return self._saturated

    def set_actuator_dead(self, i: int, axis: int) -> None:
        """Rover i's motor on axis 0 (x) or 1 (y) delivers nothing from now on."""
        self._gain[i, axis] = 0.0

    def set_grade(self, slope: np.ndarray, cos_t: np.ndarray) -> None:
        """The ground's grade under each rover for the next ``apply_terrain``: ``slope``
        (n, 2) = -grad h / sqrt(1 + |grad h|^2), ``cos_t`` (n,) = cos theta (docs/physics.md,
        "Slopes"): gravity along the slope, and the normal load that scales friction."""
        self._slope[...] = slope
        self._cos[...] = cos_t

    def apply_terrain(self, mu: np.ndarray, beta_s_per_m: np.ndarray) -> None:
        terrain_kernel(mu, beta_s_per_m, self._m_g, self._m_eff, self.dt, self._ctrl, self._qvel,
                        self._qfrc, self._f_terrain, self._stop, self._slope, self._cos)

    def after_step(self) -> None:
        snap_kernel(self._qvel, self._stop)

    def terrain_force_n(self) -> np.ndarray:
        return self._f_terrain

    #: this group steps inside the compiled loop (rover_mj.plant_kernel.KIND_POINT_MASS)
    kernel_kind = 1

    def kernel(self) -> tuple:
        """The group's arrays for the compiled step (rover_mj.plant_kernel.point_mass_*):
        views into MjData and the adapter's own state, so both paths share one state."""
        return (self._offset, self._qpos, self._qvel, self._ctrl, self._qfrc, self._heading,
                self._m_g, self._m_eff, self.f_max_n, self._stop, self._f_terrain, self.dt,
                self._gain, self._slope, self._cos)


def _check_diagonal_mass(model: Any, data: Any, dsl: slice, m_eff: np.ndarray) -> None:
    """The stiction law assumes M is diagonal on the slide dofs and equals m + armature."""
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    block = full[dsl, dsl]
    if not np.allclose(block, np.diag(m_eff.ravel()), rtol=1e-12, atol=1e-12):
        raise RuntimeError("point_mass: the slide-dof mass matrix is not diag(m + armature)")


class PointMass(RoverModel):
    """Adapter of ``models/rovers/point_mass.xml``."""

    name = "point_mass"
    actuators = AXES
    mjcf_file = "point_mass.xml"
    required_names = {
        "body": ("base",),
        "joint": ("x", "y"),
        "actuator": ("fx", "fy"),
        "geom": ("hull",),
    }

    def validate(self, rover: Any, file: str, key: str) -> None:
        for field in ("mass_kg", "f_max_n", "radius_m"):
            value = float(getattr(rover, field))
            if not np.isfinite(value) or value <= 0.0:
                raise InputError(file, f"{key}.{field}", f"must be a finite number > 0, got {value!r}")

    def configure(self, spec: Any, prefix: str, rover: Any) -> None:
        body = spec.body(prefix + "base")
        body.mass = float(rover.mass_kg)
        # a solid sphere's inertia; irrelevant to the slide dofs but kept physical
        i = 0.4 * float(rover.mass_kg) * float(rover.radius_m) ** 2
        body.inertia = [i, i, i]
        body.pos = [body.pos[0], body.pos[1], float(rover.radius_m)]
        geom = spec.geom(prefix + "hull")
        geom.size = [float(rover.radius_m), 0.0, 0.0]
        f_max = float(rover.f_max_n)
        for a in ("fx", "fy"):
            act = spec.actuator(prefix + a)
            act.ctrlrange = [-f_max, f_max]
            act.forcerange = [-f_max, f_max]

    def bind(
        self,
        model: Any,
        data: Any,
        prefixes: Sequence[str],
        rovers: Sequence[Any],
        g_m_s2: float,
    ) -> PointMassGroup:
        return PointMassGroup(model, data, prefixes, rovers, g_m_s2)
