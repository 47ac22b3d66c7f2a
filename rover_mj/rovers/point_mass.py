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

import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from ..errors import InputError
from ..laws._jit import njit
from ..laws.saturation import saturate_norm_into
from .base import RoverGroup, RoverModel

#: speed below which a rover keeps its last heading (m/s)
HEADING_HOLD_SPEED_M_S = 1e-3
#: below this speed a velocity pointing backwards (a stopping rover creeping back) does
#: not turn the heading round (m/s)
REVERSE_HOLD_SPEED_M_S = 0.05


def _contiguous(idx: np.ndarray, what: str) -> slice:
    flat = idx.ravel()
    if not np.array_equal(flat, np.arange(flat[0], flat[0] + flat.size)):
        raise RuntimeError(f"point_mass group: {what} addresses are not contiguous: {flat}")
    return slice(int(flat[0]), int(flat[0] + flat.size))


class PointMassGroup(RoverGroup):
    """All point-mass rovers of a world, as views into MjData."""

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

    def read_state(self, xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray) -> None:
        _read_kernel(self._offset, self._qpos, self._qvel, self._heading, xy_m, v_m_s, heading_rad)

    def actuate(self, f_desired_n: np.ndarray, f_out_n: np.ndarray) -> np.ndarray:
        # F = sat{|F_d|, F_max} u   (Eqs. 9-10, 30, 39); |F_j| <= |F| <= F_max, so the
        # per-axis ctrlrange/forcerange (+-F_max) never clip: they are the outer guard.
        saturate_norm_into(f_desired_n, self.f_max_n, f_out_n, self._saturated)
        self._ctrl[...] = f_out_n
        return self._saturated

    def apply_terrain(self, mu: np.ndarray, beta_s_per_m: np.ndarray) -> None:
        _terrain_kernel(mu, beta_s_per_m, self._m_g, self._m_eff, self.dt, self._ctrl, self._qvel,
                        self._qfrc, self._f_terrain, self._stop)

    def after_step(self) -> None:
        _snap_kernel(self._qvel, self._stop)

    def terrain_force_n(self) -> np.ndarray:
        return self._f_terrain


@njit
def _read_kernel(offset: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, heading: np.ndarray,
                 xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray) -> None:
    for i in range(qpos.shape[0]):
        vx, vy = qvel[i, 0], qvel[i, 1]
        xy_m[i, 0] = offset[i, 0] + qpos[i, 0]
        xy_m[i, 1] = offset[i, 1] + qpos[i, 1]
        v_m_s[i, 0], v_m_s[i, 1] = vx, vy
        speed = math.hypot(vx, vy)
        forward = vx * math.cos(heading[i]) + vy * math.sin(heading[i]) > 0.0
        if speed > HEADING_HOLD_SPEED_M_S and (forward or speed > REVERSE_HOLD_SPEED_M_S):
            # psi = atan2(v_Y, v_X)   (Eq. 5, argument order as in the notes); held at rest
            heading[i] = math.atan2(vy, vx)
        heading_rad[i] = heading[i]


@njit
def _terrain_kernel(mu: np.ndarray, beta: np.ndarray, m_g: np.ndarray, m_eff: np.ndarray,
                    dt: float, ctrl: np.ndarray, qvel: np.ndarray, qfrc: np.ndarray,
                    f_terrain: np.ndarray, stop: np.ndarray) -> None:
    """Viscous (Eq. 13) + implicit Coulomb with stiction (Eq. 12) as qfrc_applied."""
    for i in range(qvel.shape[0]):
        vx, vy = qvel[i, 0], qvel[i, 1]
        # F_viscous = -beta m g v   (Eq. 13)
        fvx, fvy = -beta[i] * m_g[i] * vx, -beta[i] * m_g[i] * vy
        # predicted end-of-step velocity without Coulomb: v + dt (F_act + F_visc) / m_eff
        # (F_act = ctrl: gear 1, within both ranges, see actuate)
        px = vx + dt * (ctrl[i, 0] + fvx) / m_eff[i, 0]
        py = vy + dt * (ctrl[i, 1] + fvy) / m_eff[i, 1]
        coulomb = mu[i] * m_g[i]  # |F_Coulomb| = mu m g   (Eq. 12)
        speed = math.hypot(px, py)
        if speed * m_eff[i, 0] <= dt * coulomb:
            # Coulomb can stop the rover within this step: cancel the predicted velocity
            stop[i] = True
            fcx, fcy = -m_eff[i, 0] / dt * px, -m_eff[i, 1] / dt * py
        else:
            # F_Coulomb = -mu m g s, s along the predicted velocity   (Eq. 12)
            stop[i] = False
            fcx, fcy = -coulomb * px / speed, -coulomb * py / speed
        f_terrain[i, 0], f_terrain[i, 1] = fvx + fcx, fvy + fcy
        qfrc[i, 0], qfrc[i, 1] = f_terrain[i, 0], f_terrain[i, 1]  # overwrite, never accumulate


@njit
def _snap_kernel(qvel: np.ndarray, stop: np.ndarray) -> None:
    """Exact stop: the stopped rovers' velocity is set to exactly 0 after the step."""
    for i in range(qvel.shape[0]):
        if stop[i]:
            qvel[i, 0] = 0.0
            qvel[i, 1] = 0.0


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
