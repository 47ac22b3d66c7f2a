"""Compiled kernels of the point-mass rover (rover_mj.rovers.point_mass), without mujoco.

They work on views into MjData handed over by the adapter, so the adapter's Python methods
and the compiled mission loop (rover_mj.plant_kernel) run the very same arithmetic.
"""

from __future__ import annotations

import math

import numpy as np

from ..laws._jit import njit_hot
from ..laws.planar import norm2

#: speed below which a rover keeps its last heading (m/s)
HEADING_HOLD_SPEED_M_S = 1e-3
#: below this speed a velocity pointing backwards (a stopping rover creeping back) does
#: not turn the heading round (m/s)
REVERSE_HOLD_SPEED_M_S = 0.05


@njit_hot
def read_kernel(offset: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, heading: np.ndarray,
                 xy_m: np.ndarray, v_m_s: np.ndarray, heading_rad: np.ndarray) -> None:
    for i in range(qpos.shape[0]):
        vx, vy = qvel[i, 0], qvel[i, 1]
        xy_m[i, 0] = offset[i, 0] + qpos[i, 0]
        xy_m[i, 1] = offset[i, 1] + qpos[i, 1]
        v_m_s[i, 0], v_m_s[i, 1] = vx, vy
        speed = norm2(vx, vy)
        # (whether it moves forward matters only between the two speeds: no cos, sin above)
        if speed > HEADING_HOLD_SPEED_M_S and (
                speed > REVERSE_HOLD_SPEED_M_S
                or vx * math.cos(heading[i]) + vy * math.sin(heading[i]) > 0.0):
            # psi = atan2(v_Y, v_X)   (Eq. 5, argument order as in the notes); held at rest
            heading[i] = math.atan2(vy, vx)
        heading_rad[i] = heading[i]


@njit_hot
def terrain_kernel(mu: np.ndarray, beta: np.ndarray, m_g: np.ndarray, m_eff: np.ndarray,
                    dt: float, ctrl: np.ndarray, qvel: np.ndarray, qfrc: np.ndarray,
                    f_terrain: np.ndarray, stop: np.ndarray, slope: np.ndarray,
                    cos_t: np.ndarray) -> None:
    """Viscous (Eq. 13) and Coulomb with stiction (Eq. 12), both implicit, as qfrc_applied,
    and on a slope gravity along it.

    ``slope`` (n, 2): -grad h / sqrt(1 + |grad h|^2), so m g slope is gravity's pull along
    the ground in the plane (|.| = m g sin theta); ``cos_t`` (n,): cos theta, which scales
    the normal load and with it both friction terms (docs/physics.md, "Slopes"). Flat
    ground: slope 0 and cos_t 1, the same arithmetic bit for bit.

    MuJoCo integrates qfrc_applied explicitly: v' = v + dt F / m. An explicit viscous force
    -beta m g v is unstable above beta g dt = 2 (beta > 540 s/m on Mars at 1 ms), so the
    forces are those of the implicit step v' (1 + k) = v + dt (F_act + F_c) / m,
    k = dt beta m g / m, with the viscous force taken at v': stable for any beta, and at
    steady state exactly Eq. 68 (docs/physics.md).
    """
    for i in range(qvel.shape[0]):
        # end-of-step velocity from the actuator alone: q = v + dt F_act / m
        # (F_act = ctrl: gear 1, within both ranges, see actuate)
        # (and gravity along the slope: F_s = m g slope, which Coulomb may hold)
        fsx, fsy = m_g[i] * slope[i, 0], m_g[i] * slope[i, 1]
        qx = qvel[i, 0] + dt * (ctrl[i, 0] + fsx) / m_eff[i, 0]
        qy = qvel[i, 1] + dt * (ctrl[i, 1] + fsy) / m_eff[i, 1]
        m_g_n = m_g[i] * cos_t[i]  # the normal load m g cos(theta)
        coulomb = mu[i] * m_g_n  # |F_Coulomb| = mu m g cos(theta)   (Eq. 12)
        speed = norm2(qx, qy)
        if speed * m_eff[i, 0] <= dt * coulomb:
            # Coulomb can stop the rover within this step: cancel q, no viscous force left
            stop[i] = True
            fcx, fcy = -m_eff[i, 0] / dt * qx, -m_eff[i, 1] / dt * qy
            fvx = fvy = 0.0
        else:
            # F_Coulomb = -mu m g s, s along the motion   (Eq. 12)
            stop[i] = False
            fcx, fcy = -coulomb * qx / speed, -coulomb * qy / speed
            # F_viscous = -beta m g v' (Eq. 13) at v' = (q + dt F_c / m) / (1 + k): written
            # as -(m / dt) (k / (1 + k)) (q + dt F_c / m), which never overflows
            kx = dt * beta[i] * m_g_n / m_eff[i, 0]  # (beta m g cos(theta), Eq. 13)
            ky = dt * beta[i] * m_g_n / m_eff[i, 1]
            fvx = -m_eff[i, 0] / dt * (kx / (1.0 + kx)) * (qx + dt * fcx / m_eff[i, 0])
            fvy = -m_eff[i, 1] / dt * (ky / (1.0 + ky)) * (qy + dt * fcy / m_eff[i, 1])
        f_terrain[i, 0], f_terrain[i, 1] = fvx + fcx + fsx, fvy + fcy + fsy
        qfrc[i, 0], qfrc[i, 1] = f_terrain[i, 0], f_terrain[i, 1]  # overwrite, never accumulate


@njit_hot
def snap_kernel(qvel: np.ndarray, stop: np.ndarray) -> None:
    """Exact stop: the stopped rovers' velocity is set to exactly 0 after the step."""
    for i in range(qvel.shape[0]):
        if stop[i]:
            qvel[i, 0] = 0.0
            qvel[i, 1] = 0.0
