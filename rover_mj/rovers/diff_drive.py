"""A two-wheel differential-drive rover with a front caster behind the rover seam.

MJCF: ``models/rovers/diff_drive.xml`` (names listed in its header comment): a chassis on
a free joint, two sphere-collision wheels on hinges with torque motors, a frictionless
caster. See ``../shared/WHEELED-NOTES.md`` for the trial findings behind the choices.

**Controlled point.** The formation layer controls the look-ahead point
``p = P + d s`` (P the axle midpoint, s the heading, n = its left normal, d the
look-ahead distance): position from the chassis pose, velocity from MuJoCo's own
free-joint velocity ``p_dot = P_dot + d w n``, heading psi from the chassis orientation.

**Actuation: look-ahead feedback linearization.** The desired planar force F_d is
first limited on its norm to F_max (Eqs. 9-10, as for the point mass), then
turned into a desired acceleration of p, ``a* = F / m``, and

    v_dot* = a* . s + d w^2,         w_dot* = (a* . n - v w) / d
    tau_R + tau_L = r (M_v v_dot* - M c w^2)
    tau_R - tau_L = (r / b) (I_P w_dot* + M c v w)

with v the forward speed of P, w the yaw rate, M the rover's total mass, c its CoM offset
ahead of the axle, and M_v, I_P the diagonal of J^T M J (MuJoCo's mass matrix reduced to
(v, w) under rolling without slip: M_v includes the wheels' spin inertia). The
differential torque is clipped first (to +-2 tau_max), then the common one (to what is
left, 2 tau_max - |tau_R - tau_L|), tau_max = F_max r / 2. Saturation is reported where
|F_d| >= F_max or where clipping changed the torques; ``f_out`` holds the force the
clipped torques realize at p (m times the achieved acceleration of p, no terrain).

Because M_v > M, a command of F_max straight ahead asks for r M_v F_max / M > 2 tau_max and
is clipped: the rover accelerates at F_max / M_v, a little less than the point mass.

**Terrain** acts at the wheel hinges, rewritten every step: rolling resistance as joint
Coulomb friction ``dof_frictionloss = mu m g r / 2`` and viscous drag as joint damping
``dof_damping = beta m g r^2 / 2`` per wheel (so that straight ahead the total is
``mu m g + beta m g v``, as Eqs. 12-13). First version: the plant gives one (mu, beta)
per rover, looked up at the look-ahead point p, and both wheels use it (a wheel on a zone
border sees the zone under p, up to ~d away). Terrain is not compensated here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from ..errors import InputError
from ..laws._jit import njit
from .base import RoverGroup, RoverModel

#: wheel mass as a fraction of the rover's total mass (each wheel)
WHEEL_MASS_FRACTION = 0.05
#: caster sphere radius (m), at most half the wheel radius
CASTER_RADIUS_M = 0.03
#: caster position ahead of the axle, as a fraction of the hull half-length (radius_m)
CASTER_X_FRACTION = 0.9
#: hull box half-height (m) and lateral clearance to the wheels (m)
HULL_HALF_HEIGHT_M = 0.05
HULL_WHEEL_CLEARANCE_M = 0.07
#: torques are kept this far inside +-tau_max so that MuJoCo's own clamp never acts
_ULP_GUARD = 1.0 - 4.0 * np.finfo(np.float64).eps


@njit
def _yaw_and_rate(qpos: np.ndarray, qvel: np.ndarray, a: int, b: int) -> tuple[float, float]:
    """Heading (the chassis +X axis on the ground plane) and yaw rate from the free joint."""
    qw, qx, qy, qz = qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]
    psi = math.atan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))
    # world z of the angular velocity (free-joint qvel[3:6] is in the body frame)
    wz = (2.0 * (qx * qz - qw * qy) * qvel[b + 3] + 2.0 * (qy * qz + qw * qx) * qvel[b + 4]
          + (1.0 - 2.0 * (qx * qx + qy * qy)) * qvel[b + 5])
    return psi, wz


@njit
def _read_kernel(qpos: np.ndarray, qvel: np.ndarray, qadr: np.ndarray, dadr: np.ndarray,
                 d: np.ndarray, xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray
                 ) -> None:
    """Planar state of the look-ahead point p = P + d s from the chassis free joint."""
    for i in range(qadr.shape[0]):
        a, b = qadr[i], dadr[i]
        psi, wz = _yaw_and_rate(qpos, qvel, a, b)
        c, s = math.cos(psi), math.sin(psi)
        xy_m[i, 0] = qpos[a] + d[i] * c
        xy_m[i, 1] = qpos[a + 1] + d[i] * s
        # p_dot = P_dot + d w n   (free-joint qvel[0:3]: velocity of the body origin P, world)
        v_m_s[i, 0] = qvel[b] - d[i] * wz * s
        v_m_s[i, 1] = qvel[b + 1] + d[i] * wz * c
        heading_rad[i] = psi


@njit
def _actuate_kernel(f_desired: np.ndarray, f_max: np.ndarray, qpos: np.ndarray,
                    qvel: np.ndarray, qadr: np.ndarray, dadr: np.ndarray, mass: np.ndarray,
                    m_v: np.ndarray, i_p: np.ndarray, m_c: np.ndarray, r: np.ndarray,
                    b: np.ndarray, d: np.ndarray, tau_max: np.ndarray, ctrl: np.ndarray,
                    a_right: np.ndarray, a_left: np.ndarray, f_out: np.ndarray,
                    saturated: np.ndarray) -> None:
    """Look-ahead feedback linearization with differential-first torque clipping."""
    for i in range(qadr.shape[0]):
        a, k = qadr[i], dadr[i]
        psi, w = _yaw_and_rate(qpos, qvel, a, k)
        c, s = math.cos(psi), math.sin(psi)
        v = qvel[k] * c + qvel[k + 1] * s  # forward speed of the axle midpoint P
        # F = sat{|F_d|, F_max} u   (Eqs. 9-10)
        fx, fy = f_desired[i, 0], f_desired[i, 1]
        norm = math.hypot(fx, fy)
        sat = norm >= f_max[i]
        if norm > 0.0:
            scale = min(1.0, f_max[i] * _ULP_GUARD / norm)
            fx, fy = fx * scale, fy * scale
        # desired acceleration of p, along s and n
        a_s = (fx * c + fy * s) / mass[i]
        a_n = (-fx * s + fy * c) / mass[i]
        vdot = a_s + d[i] * w * w
        wdot = (a_n - v * w) / d[i]
        t_sum = r[i] * (m_v[i] * vdot - m_c[i] * w * w)
        t_diff = r[i] / b[i] * (i_p[i] * wdot + m_c[i] * v * w)
        # clip the differential torque first, then the common one
        lim = 2.0 * tau_max[i] * _ULP_GUARD
        clipped = False
        if t_diff > lim:
            t_diff, clipped = lim, True
        elif t_diff < -lim:
            t_diff, clipped = -lim, True
        rest = lim - abs(t_diff)
        if t_sum > rest:
            t_sum, clipped = rest, True
        elif t_sum < -rest:
            t_sum, clipped = -rest, True
        ctrl[a_right[i]] = 0.5 * (t_sum + t_diff)
        ctrl[a_left[i]] = 0.5 * (t_sum - t_diff)
        saturated[i] = sat or clipped
        if clipped:
            # the force the clipped torques realize at p (achieved acceleration times m)
            vdot_a = (t_sum / r[i] + m_c[i] * w * w) / m_v[i]
            wdot_a = (b[i] / r[i] * t_diff - m_c[i] * v * w) / i_p[i]
            acc_s = vdot_a - d[i] * w * w
            acc_n = v * w + d[i] * wdot_a
            f_out[i, 0] = mass[i] * (acc_s * c - acc_n * s)
            f_out[i, 1] = mass[i] * (acc_s * s + acc_n * c)
        else:
            f_out[i, 0], f_out[i, 1] = fx, fy


@njit
def _terrain_kernel(mu: np.ndarray, beta: np.ndarray, m_g: np.ndarray, r: np.ndarray,
                    dof_right: np.ndarray, dof_left: np.ndarray, frictionloss: np.ndarray,
                    damping: np.ndarray) -> None:
    """Rolling resistance and viscous drag at the wheel hinges, overwritten every step."""
    for i in range(mu.shape[0]):
        fl = 0.5 * mu[i] * m_g[i] * r[i]  # mu m g r / n_wheels   (Coulomb, Eq. 12)
        dm = 0.5 * beta[i] * m_g[i] * r[i] * r[i]  # beta m g r^2 / n_wheels   (viscous, Eq. 13)
        frictionloss[dof_right[i]] = fl
        frictionloss[dof_left[i]] = fl
        damping[dof_right[i]] = dm
        damping[dof_left[i]] = dm


class DiffDriveGroup(RoverGroup):
    """All diff-drive rovers of a world: index arrays into MjData/MjModel, numba kernels."""

    def __init__(self, model: Any, data: Any, prefixes: Sequence[str], rovers: Sequence[Any],
                 g_m_s2: float, mjcf: str) -> None:
        self.n = n = len(prefixes)
        self.model, self.data = model, data
        ids = np.int64
        root = np.array([model.joint(p + "root").id for p in prefixes], dtype=ids)
        self._qadr = model.jnt_qposadr[root].astype(ids)
        self._dadr = model.jnt_dofadr[root].astype(ids)
        self._dof_r = np.array([model.jnt_dofadr[model.joint(p + "right_spin").id]
                                for p in prefixes], dtype=ids)
        self._dof_l = np.array([model.jnt_dofadr[model.joint(p + "left_spin").id]
                                for p in prefixes], dtype=ids)
        self._act_r = np.array([model.actuator(p + "right_motor").id for p in prefixes], dtype=ids)
        self._act_l = np.array([model.actuator(p + "left_motor").id for p in prefixes], dtype=ids)
        bid = np.array([model.body(p + "chassis").id for p in prefixes], dtype=ids)
        self.f_max_n = np.array([float(rv.f_max_n) for rv in rovers])
        self._d = np.array([float(rv.lookahead_m) for rv in rovers])
        self.g = float(g_m_s2)
        # geometry from the compiled model
        self._r = np.array([model.geom(p + "right_tire").size[0] for p in prefixes])
        left_y = np.array([model.body(p + "left_wheel").pos[1] for p in prefixes])
        right_y = np.array([model.body(p + "right_wheel").pos[1] for p in prefixes])
        self._b = 0.5 * (left_y - right_y)
        self.mass_kg = model.body_subtreemass[bid].copy()
        self._m_g = self.mass_kg * self.g
        # torque limits: straight ahead 2 tau_max / r must reach F_max
        self._tau_max = np.empty(n)
        for i, p in enumerate(prefixes):
            lims = []
            for a in (self._act_r[i], self._act_l[i]):
                gear = float(model.actuator_gear[a, 0])
                lim = np.inf
                if model.actuator_ctrllimited[a]:
                    lim = min(lim, abs(gear) * float(np.min(np.abs(model.actuator_ctrlrange[a]))))
                if model.actuator_forcelimited[a]:
                    lim = min(lim, float(np.min(np.abs(model.actuator_forcerange[a]))))
                lims.append(lim)
            tau = min(lims)
            need = 0.5 * self.f_max_n[i] * self._r[i]
            if not tau >= need * (1.0 - 1e-9):
                raise InputError(mjcf, f"actuator {p}right_motor/{p}left_motor",
                                 f"rover model 'diff_drive': wheel torque limit {tau:.4g} N m cannot "
                                 f"deliver F_max = {self.f_max_n[i]:g} N (needs F_max r / 2 = "
                                 f"{need:.4g} N m at r = {self._r[i]:g} m)")
            self._tau_max[i] = need
            if not np.all(np.abs(model.actuator_gear[[self._act_r[i], self._act_l[i]], 0] - 1.0)
                          < 1e-12):
                raise InputError(mjcf, f"actuator {p}right_motor", "rover model 'diff_drive': "
                                 "the wheel motors must have gear 1 (torque in N m)")
        # M_v, I_P, M c from MuJoCo's mass matrix and CoM at the initial pose
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        self._m_v, self._i_p, self._m_c = np.empty(n), np.empty(n), np.empty(n)
        for i, p in enumerate(prefixes):
            idx = np.r_[np.arange(self._dadr[i], self._dadr[i] + 6), self._dof_r[i], self._dof_l[i]]
            q = data.qpos[self._qadr[i] + 3:self._qadr[i] + 7]
            psi = math.atan2(2 * (q[1] * q[2] + q[0] * q[3]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
            jac = np.zeros((8, 2))
            jac[0, 0], jac[1, 0] = math.cos(psi), math.sin(psi)  # linear velocity of P (world)
            jac[5, 1] = 1.0  # yaw rate (body frame, chassis level)
            jac[6, :] = (1.0 / self._r[i], self._b[i] / self._r[i])  # right wheel
            jac[7, :] = (1.0 / self._r[i], -self._b[i] / self._r[i])  # left wheel
            red = jac.T @ full[np.ix_(idx, idx)] @ jac
            self._m_v[i], self._i_p[i] = red[0, 0], red[1, 1]
            s = np.array([math.cos(psi), math.sin(psi)])
            c = float((data.subtree_com[bid[i], :2] - data.xpos[bid[i], :2]) @ s)
            if not c > 0.0:
                raise InputError(mjcf, f"body {p}chassis",
                                 f"rover model 'diff_drive': the centre of mass is {c:.4g} m ahead "
                                 "of the axle; it must be ahead (> 0) or the rover is yaw-unstable "
                                 "driving forward")
            self._m_c[i] = self.mass_kg[i] * c
        self._saturated = np.zeros(n, dtype=bool)

    @property
    def effective_mass_kg(self) -> np.ndarray:
        """(n,) M_v: the mass the rover accelerates with along its heading (wheels included)."""
        return self._m_v

    @property
    def yaw_inertia_kg_m2(self) -> np.ndarray:
        """(n,) I_P: yaw inertia about the axle midpoint, wheel spin included."""
        return self._i_p

    def read_state(self, xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray) -> None:
        _read_kernel(self.data.qpos, self.data.qvel, self._qadr, self._dadr, self._d,
                     xy_m, v_m_s, heading_rad)

    def actuate(self, f_desired_n: np.ndarray, f_out_n: np.ndarray) -> np.ndarray:
        _actuate_kernel(np.ascontiguousarray(f_desired_n, dtype=np.float64), self.f_max_n,
                        self.data.qpos, self.data.qvel, self._qadr, self._dadr, self.mass_kg,
                        self._m_v, self._i_p, self._m_c, self._r, self._b, self._d,
                        self._tau_max, self.data.ctrl, self._act_r, self._act_l, f_out_n,
                        self._saturated)
        return self._saturated

    def apply_terrain(self, mu: np.ndarray, beta_s_per_m: np.ndarray) -> None:
        _terrain_kernel(np.ascontiguousarray(mu, dtype=np.float64),
                        np.ascontiguousarray(beta_s_per_m, dtype=np.float64), self._m_g, self._r,
                        self._dof_r, self._dof_l, self.model.dof_frictionloss,
                        self.model.dof_damping)


class DiffDrive(RoverModel):
    """Adapter of ``models/rovers/diff_drive.xml``."""

    name = "diff_drive"
    mjcf_file = "diff_drive.xml"
    required_names = {
        "body": ("chassis", "left_wheel", "right_wheel"),
        "joint": ("root", "left_spin", "right_spin"),
        "actuator": ("left_motor", "right_motor"),
        "geom": ("hull", "caster", "left_tire", "right_tire"),
    }

    def validate(self, rover: Any, file: str, key: str) -> None:
        who = f"rover model 'diff_drive' ({rover.name!r})"
        for field in ("mass_kg", "f_max_n", "radius_m", "wheel_radius_m", "track_m", "lookahead_m"):
            value = float(getattr(rover, field))
            if not np.isfinite(value) or value <= 0.0:
                raise InputError(file, f"{key}.{field}", f"{who}: must be a finite number > 0, "
                                 f"got {value!r}")
        c = float(rover.com_offset_m)
        if not np.isfinite(c) or c <= 0.0:
            raise InputError(file, f"{key}.com_offset_m",
                             f"{who}: the centre of mass must be ahead of the axle (> 0), got {c!r}; "
                             "behind it the rover is yaw-unstable driving forward")
        caster_x = CASTER_X_FRACTION * float(rover.radius_m)
        if not c < caster_x:
            raise InputError(file, f"{key}.com_offset_m",
                             f"{who}: the centre of mass ({c} m) must lie between the axle and the "
                             f"caster ({caster_x:.3g} m = {CASTER_X_FRACTION} radius_m)")
        if not float(rover.track_m) / 2.0 > HULL_WHEEL_CLEARANCE_M:
            raise InputError(file, f"{key}.track_m",
                             f"{who}: track must exceed {2 * HULL_WHEEL_CLEARANCE_M} m, "
                             f"got {rover.track_m}")

    def configure(self, spec: Any, prefix: str, rover: Any) -> None:
        m = float(rover.mass_kg)
        r = float(rover.wheel_radius_m)
        b = 0.5 * float(rover.track_m)
        c = float(rover.com_offset_m)
        hx = float(rover.radius_m)
        hy = b - HULL_WHEEL_CLEARANCE_M
        hz = HULL_HALF_HEIGHT_M
        m_w = WHEEL_MASS_FRACTION * m
        m_ch = m - 2.0 * m_w
        body = spec.body(prefix + "chassis")
        body.pos = [body.pos[0], body.pos[1], r]
        h = math.radians(float(rover.start_heading_deg))
        body.quat = [math.cos(h / 2), 0.0, 0.0, math.sin(h / 2)]
        body.mass = m_ch
        body.ipos = [c * m / m_ch, 0.0, 0.0]  # total CoM c ahead of the axle (wheels at x = 0)
        body.inertia = [m_ch * (4 * hy * hy + 4 * hz * hz) / 12, m_ch * (4 * hx * hx + 4 * hz * hz) / 12,
                        m_ch * (4 * hx * hx + 4 * hy * hy) / 12]
        hull = spec.geom(prefix + "hull")
        hull.size = [hx, hy, hz]
        hull.pos = [0.0, 0.0, hz]
        rc = min(CASTER_RADIUS_M, 0.5 * r)
        caster = spec.geom(prefix + "caster")
        caster.size = [rc, 0.0, 0.0]
        caster.pos = [CASTER_X_FRACTION * hx, 0.0, -(r - rc)]
        for side, y in (("left", b), ("right", -b)):
            wheel = spec.body(prefix + f"{side}_wheel")
            wheel.pos = [0.0, y, 0.0]
            wheel.mass = m_w
            i_axis = 0.5 * m_w * r * r  # solid disc
            wheel.inertia = [0.5 * i_axis, i_axis, 0.5 * i_axis]
            spec.geom(prefix + f"{side}_tire").size = [r, 0.0, 0.0]
            tau = 0.5 * float(rover.f_max_n) * r  # straight ahead: 2 tau / r = F_max
            act = spec.actuator(prefix + f"{side}_motor")
            act.ctrlrange = [-tau, tau]
            act.forcerange = [-tau, tau]

    def bind(self, model: Any, data: Any, prefixes: Sequence[str], rovers: Sequence[Any],
             g_m_s2: float) -> DiffDriveGroup:
        return DiffDriveGroup(model, data, prefixes, rovers, g_m_s2, str(self.mjcf_path()))
