"""Two-wheel differential-drive rovers of any MJCF, as one vectorized group.

Shared by the rover_mj wheeled rover (:mod:`.diff_drive`) and the adapter of a user's own
MJCF (:mod:`.external`). An adapter resolves its model's names into a :class:`WheelLayout`
(index arrays, geometry and the actuator-to-wheel map) and gets a :class:`WheeledGroup`.

**Controlled point.** The look-ahead point ``p = P + d s`` (P the axle midpoint, s the
heading = the chassis +X axis, n its left normal): position from the chassis pose,
velocity from MuJoCo's own free-joint velocity, ``p_dot = P_dot + d w n`` with
``P_dot = O_dot + w z x (R a)`` (O the chassis origin, a the axle midpoint in the chassis
frame; a = 0 for rover_mj's own model).

**Actuation: look-ahead feedback linearization** (WHEELED-NOTES). The desired planar force
F_d is limited on its norm to F_max (Eqs. 9-10), then ``a* = F / m`` and

    v_dot* = a* . s + d w^2,         w_dot* = (a* . n - v w) / d
    S = tau_R + tau_L = r (M_v v_dot* - M c w^2)
    D = tau_R - tau_L = (r / b) (I_P w_dot* + M c v w)

(tau_R, tau_L the wheel torques that drive forward; M_v, I_P the diagonal of J^T M J, MuJoCo's
mass matrix reduced to (v, w) under rolling without slip, wheel spin included; c the CoM
offset ahead of the axle). The torques reach the actuators through the 2 x 2 map of the
model's own actuators (``ctrl = A^-1 tau``, measured from MuJoCo at bind time: direct
wheel motors, or tendon "forward"/"turn" motors as in MuJoCo's car.xml). Clipping: the
differential torque D first, then the common S, against every limit at once (wheel torque
``|tau| <= F_max r / 2``, each actuator's ctrl/force range). Saturation is reported where
|F_d| >= F_max or clipping changed the torques; ``f_out`` is the force the clipped torques
realize at p.

**Terrain** acts at the wheel hinges, rewritten every step from the zone under *each wheel*
(the plant samples the map at the wheels' ground points, see :meth:`probe_points`):
``dof_frictionloss = mu m g r / 2`` (rolling resistance, Coulomb) and
``dof_damping = base + beta m g r^2 / 2`` (viscous), each on top of the model's own joint
friction loss and damping (``base``; 0 in rover_mj's model), so that straight ahead on one
zone the terrain's total is ``mu m g + beta m g v`` (Eqs. 12-13). They are written before
``mj_step2`` and act from the next step's constraint solve (``mj_step1`` of the plant's
loop): a one-step (1 ms) lag, like any sensor-to-actuator delay of a real rover.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from ..errors import InputError
from .base import RoverGroup
from .wheeled_kernels import (
    _actuate_kernel,
    _probe_kernel,
    _read_kernel,
    _terrain_kernel,
    _yaw_and_rate,
    _yaw_rate_kernel,
)


@dataclass
class WheelLayout:
    """Where a group's rovers live in the compiled model. Shapes: n rovers.

    ``dofs``/``act`` column 0 is the right wheel / first actuator, column 1 the left wheel /
    second actuator; ``sign`` is +1 where a positive hinge angle rolls the wheel forward.
    """

    root_joint: np.ndarray  # (n,) free joint ids of the chassis
    chassis: np.ndarray  # (n,) chassis body ids
    dofs: np.ndarray  # (n, 2) wheel hinge dof addresses (right, left)
    act: np.ndarray  # (n, 2) the two actuators that drive the wheels
    r_m: np.ndarray  # (n,) wheel radius
    b_m: np.ndarray  # (n,) half track
    axle_m: np.ndarray  # (n, 2) axle midpoint P in the chassis frame (x forward, y left)
    sign: np.ndarray  # (n, 2) hinge sign (right, left)


def wheel_geometry(model: Any, data: Any, chassis: int, wheel_bodies: tuple[int, int],
                   wheel_joints: tuple[int, int]) -> tuple[np.ndarray, float, np.ndarray]:
    """Axle midpoint (chassis frame, (2,)), half track b, hinge signs (2,) from the compiled
    model at ``data``'s pose (after ``mj_forward``); raises ValueError if the wheels' axes are
    not along the chassis' lateral axis or the wheels not side by side."""
    rot = data.xmat[chassis].reshape(3, 3)
    o = data.xpos[chassis]
    local = [rot.T @ (data.xpos[w] - o) for w in wheel_bodies]
    axle = 0.5 * (local[0] + local[1])[:2]
    b = 0.5 * float(local[1][1] - local[0][1])
    if not b > 0:
        raise ValueError(f"the left wheel must be to the left of the right one (y_left - y_right "
                         f"= {2 * b:.4g} m in the chassis frame)")
    if abs(local[1][0] - local[0][0]) > 1e-6 * max(1.0, b):
        raise ValueError("the two drive wheels are not on one axle (different chassis x)")
    sign = np.empty(2)
    for k, j in enumerate(wheel_joints):
        ax = rot.T @ data.xaxis[j]
        if abs(abs(ax[1]) - 1.0) > 1e-6:
            raise ValueError(f"wheel hinge {model.joint(j).name!r} does not turn about the "
                             f"chassis' lateral (y) axis (axis in the chassis frame: {ax.round(4)})")
        sign[k] = 1.0 if ax[1] > 0 else -1.0  # rotation about +y rolls forward
    return axle, b, sign


def actuator_map(model: Any, data: Any, act: Sequence[int], dofs: Sequence[int],
                 sign: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The 2 x 2 map A (forward wheel torques per unit ctrl) and the ctrl limits U (2,).

    Measured from MuJoCo: each actuator is driven with a small ctrl alone and the torques it
    puts on the two wheel dofs are read back. Only plain force/torque motors (fixed gain, no
    bias, no dynamics) are linear in ctrl; anything else is refused (``where`` names it).
    """
    for a in act:
        name = model.actuator(a).name
        if (model.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED
                or model.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_NONE
                or model.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE):
            raise InputError(where, f"actuator {name!r}", "must be a plain motor (torque or "
                             "tendon force; fixed gain, no bias, no dynamics); position/velocity "
                             "servos need an adapter of their own")
    probe = 1e-6
    a_map = np.zeros((2, 2))
    saved = data.ctrl.copy()
    for k, a in enumerate(act):
        data.ctrl[:] = 0.0
        data.ctrl[a] = probe
        mujoco.mj_forward(model, data)
        a_map[:, k] = sign * data.qfrc_actuator[list(dofs)] / probe
    data.ctrl[:] = saved
    mujoco.mj_forward(model, data)
    if abs(np.linalg.det(a_map)) < 1e-12 * max(1.0, np.abs(a_map).max() ** 2):
        raise InputError(where, "actuator", f"the actuators {[model.actuator(a).name for a in act]} "
                         "cannot set the two wheel torques independently")
    u_max = np.full(2, np.inf)
    for k, a in enumerate(act):
        if model.actuator_ctrllimited[a]:
            u_max[k] = min(u_max[k], float(np.min(np.abs(model.actuator_ctrlrange[a]))))
        if model.actuator_forcelimited[a]:
            gain = abs(float(model.actuator_gainprm[a, 0])) or 1.0
            u_max[k] = min(u_max[k], float(np.min(np.abs(model.actuator_forcerange[a]))) / gain)
    return a_map, u_max


#: a wheeled rover's driven wheels, in the order of its torques (tau_r, tau_l)
WHEELS = ("right", "left")


class WheeledGroup(RoverGroup):
    """All rovers of one two-wheel differential-drive model in a world, as arrays."""

    #: terrain is sampled at two points per rover: the right and left wheels' ground points
    terrain_probes = 2

    def __init__(self, model: Any, data: Any, layout: WheelLayout, rovers: Sequence[Any],
                 g_m_s2: float, mjcf: str, model_name: str, mass_kg: np.ndarray | None = None
                 ) -> None:
        lay = layout
        self.n = n = len(rovers)
        self.model, self.data = model, data
        ids = np.int64
        self._qadr = model.jnt_qposadr[lay.root_joint].astype(ids)
        self._dadr = model.jnt_dofadr[lay.root_joint].astype(ids)
        self._dofs = np.ascontiguousarray(lay.dofs, dtype=ids)
        self._act = np.ascontiguousarray(lay.act, dtype=ids)
        self._r = np.asarray(lay.r_m, dtype=float)
        self._b = np.asarray(lay.b_m, dtype=float)
        self._axle = np.ascontiguousarray(lay.axle_m, dtype=float)
        self.f_max_n = np.array([float(rv.f_max_n) for rv in rovers])
        self._d = np.array([float(rv.lookahead_m) for rv in rovers])
        self.g = float(g_m_s2)
        bid = lay.chassis
        self.mass_kg = model.body_subtreemass[bid].copy() if mass_kg is None else mass_kg
        self._m_g = self.mass_kg * self.g
        self._base_damping = model.dof_damping[self._dofs].copy()
        self._base_friction = model.dof_frictionloss[self._dofs].copy()
        mujoco.mj_forward(model, data)
        # actuators -> forward wheel torques; limits; the F_max rule tau_w = F_max r / 2
        self._minv = np.empty((n, 2, 2))
        self._alpha, self._gamma = np.empty((n, 2)), np.empty((n, 2))
        self._u_max = np.empty((n, 2))
        self._tau_w = 0.5 * self.f_max_n * self._r
        for i in range(n):  # (set_f_max keeps tau_w = F_max r / 2)
            who = f"rover model {model_name!r} ({rovers[i].name!r})"
            a_map, u_max = actuator_map(model, data, self._act[i], self._dofs[i], lay.sign[i], mjcf)
            minv = np.linalg.inv(a_map)
            minv[np.abs(minv) < 1e-12 * np.abs(minv).max()] = 0.0  # exact zeros off a diagonal map
            self._minv[i] = minv
            self._alpha[i] = 0.5 * (minv[:, 0] + minv[:, 1])  # u_k = alpha_k S + gamma_k D
            self._gamma[i] = 0.5 * (minv[:, 0] - minv[:, 1])
            self._u_max[i] = u_max
            need = self._tau_w[i]
            names = " / ".join(model.actuator(a).name for a in self._act[i])
            reach = np.inf  # largest S with D = 0 the actuators allow (straight ahead: F = S / r)
            for k in range(2):
                if self._alpha[i, k] != 0.0:
                    reach = min(reach, u_max[k] / abs(self._alpha[i, k]))
            for j in self._dofs[i]:
                jnt = model.dof_jntid[j]
                if model.jnt_actfrclimited[jnt]:
                    reach = min(reach, 2.0 * float(np.min(np.abs(model.jnt_actfrcrange[jnt]))))
            if not reach >= 2.0 * need * (1.0 - 1e-9):
                raise InputError(mjcf, f"actuator {names}",
                                 f"{who}: the torque limits deliver at most {reach / self._r[i]:.4g} N "
                                 f"straight ahead, less than F_max = {self.f_max_n[i]:g} N (needs "
                                 f"F_max r / 2 = {need:.4g} N m per wheel at r = {self._r[i]:g} m)")
        # M_v, I_P, M c from MuJoCo's mass matrix and CoM at the initial pose
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        self._m_v, self._i_p, self._m_c = np.empty(n), np.empty(n), np.empty(n)
        for i in range(n):
            idx = np.r_[np.arange(self._dadr[i], self._dadr[i] + 6), self._dofs[i]]
            psi = _yaw_and_rate(data.qpos, data.qvel, self._qadr[i], self._dadr[i])[0]
            cs, sn = math.cos(psi), math.sin(psi)
            ax, ay = self._axle[i]
            rx, ry = cs * ax - sn * ay, sn * ax + cs * ay
            r, b = self._r[i], self._b[i]
            jac = np.zeros((8, 2))
            jac[0] = (cs, ry)  # O_dot = v s - w z x (R a)
            jac[1] = (sn, -rx)
            jac[5, 1] = 1.0  # yaw rate (body frame, chassis level)
            jac[6] = lay.sign[i, 0] * np.array([1.0 / r, b / r])  # right wheel
            jac[7] = lay.sign[i, 1] * np.array([1.0 / r, -b / r])  # left wheel
            red = jac.T @ full[np.ix_(idx, idx)] @ jac
            self._m_v[i], self._i_p[i] = red[0, 0], red[1, 1]
            s = np.array([cs, sn])
            p_axle = data.xpos[bid[i], :2] + np.array([rx, ry])
            c = float((data.subtree_com[bid[i], :2] - p_axle) @ s)
            if not c > 0.0:
                raise InputError(mjcf, f"body {model.body(bid[i]).name}",
                                 f"{who}: the centre of mass is {c:.4g} m ahead of the axle; it must "
                                 "be ahead (> 0) or the rover is yaw-unstable driving forward")
            self._m_c[i] = self.mass_kg[i] * c
        self._saturated = np.zeros(n, dtype=bool)
        self._wz = np.zeros(n)
        self._wheel_gain = np.ones((n, 2))  # per (right, left) wheel: 1 alive, 0 dead

    #: this group steps inside the compiled loop (rover_mj.plant_kernel.KIND_WHEELED)
    kernel_kind = 2
    actuators = WHEELS

    def set_f_max(self, i: int, f_max_n: float) -> None:
        """F_max of rover i, and its wheel torque limit tau_w = F_max r / 2 with it."""
        self.f_max_n[i] = f_max_n
        self._tau_w[i] = 0.5 * f_max_n * self._r[i]

    def set_actuator_dead(self, i: int, axis: int) -> None:
        """Rover i's right (0) or left (1) wheel delivers no torque from now on."""
        self._wheel_gain[i, axis] = 0.0

    def kernel(self) -> tuple:
        """The group's arrays for the compiled step (rover_mj.plant_kernel.wheeled_*): views
        into MjData / MjModel and the adapter's own constants, as its methods use them."""
        data, model = self.data, self.model
        return (data.qpos, data.qvel, self._qadr, self._dadr, self._axle, self._d, self._b,
                self.f_max_n, self.mass_kg, self._m_v, self._i_p, self._m_c, self._r,
                self._tau_w, self._act, self._minv, self._alpha, self._gamma, self._u_max,
                data.ctrl, self._saturated, self._m_g, self._dofs, self._base_friction,
                self._base_damping, model.dof_frictionloss, model.dof_damping, self._wz,
                self._wheel_gain)

    @property
    def effective_mass_kg(self) -> np.ndarray:
        """(n,) M_v: the mass the rover accelerates with along its heading (wheels included)."""
        return self._m_v

    @property
    def yaw_inertia_kg_m2(self) -> np.ndarray:
        """(n,) I_P: yaw inertia about the axle midpoint, wheel spin included."""
        return self._i_p

    def read_state(self, xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray) -> None:
        _read_kernel(self.data.qpos, self.data.qvel, self._qadr, self._dadr, self._axle, self._d,
                     xy_m, v_m_s, heading_rad)

    def yaw_rate(self) -> np.ndarray:
        """(n,) chassis yaw rate about the world vertical (rad/s), as a gyro measures it."""
        _yaw_rate_kernel(self.data.qpos, self.data.qvel, self._qadr, self._dadr, self._wz)
        return self._wz

    def tilt_rad(self) -> np.ndarray:
        """(n,) chassis tilt from the vertical (rad): 0 level, pi/2 on its side."""
        q = self.data.qpos
        qx, qy = q[self._qadr + 4], q[self._qadr + 5]
        return np.arccos(np.clip(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0))

    def probe_points(self, out: np.ndarray) -> None:
        """Write the (n, 2, 2) ground points of the right and left wheels (world xy, m)."""
        _probe_kernel(self.data.qpos, self.data.qvel, self._qadr, self._dadr, self._axle, self._b,
                      out)

    def actuate(self, f_desired_n: np.ndarray, f_out_n: np.ndarray) -> np.ndarray:
        _actuate_kernel(np.ascontiguousarray(f_desired_n, dtype=np.float64), self.f_max_n,
                        self.data.qpos, self.data.qvel, self._qadr, self._dadr, self._axle,
                        self.mass_kg, self._m_v, self._i_p, self._m_c, self._r, self._b, self._d,
                        self._tau_w, self._act, self._minv, self._alpha, self._gamma,
                        self._u_max, self.data.ctrl, f_out_n, self._saturated, self._wheel_gain)
        return self._saturated

    def apply_terrain(self, mu: np.ndarray, beta_s_per_m: np.ndarray) -> None:
        """``mu``, ``beta_s_per_m``: (n, 2) under the (right, left) wheels, or (n,) for both."""
        mu = np.ascontiguousarray(mu, dtype=np.float64)
        beta = np.ascontiguousarray(beta_s_per_m, dtype=np.float64)
        if mu.ndim == 1:
            mu, beta = np.repeat(mu[:, None], 2, axis=1), np.repeat(beta[:, None], 2, axis=1)
        _terrain_kernel(mu, beta, self._m_g, self._r, self._dofs, self._base_friction,
                        self._base_damping, self.model.dof_frictionloss, self.model.dof_damping)
