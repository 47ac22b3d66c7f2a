"""Compiled kernels of the two-wheel differential-drive rovers (rover_mj.rovers.wheeled),
without mujoco: the adapter's Python methods and the compiled mission loop
(rover_mj.plant_kernel) run the very same arithmetic on views into MjData / MjModel.
See rover_mj.rovers.wheeled for the model (look-ahead feedback linearization, terrain at
the wheel hinges).
"""

from __future__ import annotations

import math

import numpy as np

from ..laws._jit import njit_hot
from ..laws.saturation import DEAD_SAT_FRACTION

#: torques are kept this far inside their limits so that MuJoCo's own clamps never act
_ULP_GUARD = 1.0 - 4.0 * np.finfo(np.float64).eps


@njit_hot
def _yaw_and_rate(qpos: np.ndarray, qvel: np.ndarray, a: int, b: int) -> tuple[float, float]:
    """Heading (the chassis +X axis on the ground plane) and yaw rate from the free joint."""
    qw, qx, qy, qz = qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6]
    psi = math.atan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))
    # world z of the angular velocity (free-joint qvel[3:6] is in the body frame)
    wz = (2.0 * (qx * qz - qw * qy) * qvel[b + 3] + 2.0 * (qy * qz + qw * qx) * qvel[b + 4]
          + (1.0 - 2.0 * (qx * qx + qy * qy)) * qvel[b + 5])
    return psi, wz


@njit_hot
def _axle(qpos: np.ndarray, qvel: np.ndarray, a: int, b: int, ax: float, ay: float
          ) -> tuple[float, float, float, float, float, float]:
    """Axle midpoint P, its velocity, heading and yaw rate (chassis levelled)."""
    psi, wz = _yaw_and_rate(qpos, qvel, a, b)
    c, s = math.cos(psi), math.sin(psi)
    rx, ry = c * ax - s * ay, s * ax + c * ay  # R a (planar)
    return (qpos[a] + rx, qpos[a + 1] + ry, qvel[b] - wz * ry, qvel[b + 1] + wz * rx, psi, wz)


@njit_hot
def _read_kernel(qpos: np.ndarray, qvel: np.ndarray, qadr: np.ndarray, dadr: np.ndarray,
                 axle: np.ndarray, d: np.ndarray, xy_m: np.ndarray, v_m_s: np.ndarray,
                 heading_rad: np.ndarray) -> None:
    """Planar state of the look-ahead point p = P + d s."""
    for i in range(qadr.shape[0]):
        px, py, pvx, pvy, psi, wz = _axle(qpos, qvel, qadr[i], dadr[i], axle[i, 0], axle[i, 1])
        c, s = math.cos(psi), math.sin(psi)
        xy_m[i, 0] = px + d[i] * c
        xy_m[i, 1] = py + d[i] * s
        v_m_s[i, 0] = pvx - d[i] * wz * s  # p_dot = P_dot + d w n
        v_m_s[i, 1] = pvy + d[i] * wz * c
        heading_rad[i] = psi


@njit_hot
def _yaw_rate_kernel(qpos: np.ndarray, qvel: np.ndarray, qadr: np.ndarray, dadr: np.ndarray,
                     out: np.ndarray) -> None:
    for i in range(qadr.shape[0]):
        out[i] = _yaw_and_rate(qpos, qvel, qadr[i], dadr[i])[1]


@njit_hot
def _probe_kernel(qpos: np.ndarray, qvel: np.ndarray, qadr: np.ndarray, dadr: np.ndarray,
                  axle: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """Ground points of the right (column 0) and left (column 1) wheels, (n, 2, 2)."""
    for i in range(qadr.shape[0]):
        px, py, _, _, psi, _ = _axle(qpos, qvel, qadr[i], dadr[i], axle[i, 0], axle[i, 1])
        c, s = math.cos(psi), math.sin(psi)
        out[i, 0, 0], out[i, 0, 1] = px + b[i] * s, py - b[i] * c  # right: P - b n
        out[i, 1, 0], out[i, 1, 1] = px - b[i] * s, py + b[i] * c  # left:  P + b n


@njit_hot
def _clip_sd(t_sum: float, t_diff: float, tau_w: float, alpha: np.ndarray, gamma: np.ndarray,
             u_max: np.ndarray) -> tuple[float, float, bool]:
    """Clip D first, then S, into |S +- D| <= 2 tau_w and |alpha_k S + gamma_k D| <= U_k."""
    clipped = False
    d_lim = 2.0 * tau_w * _ULP_GUARD
    for k in range(2):
        if gamma[k] != 0.0:
            d_lim = min(d_lim, u_max[k] * _ULP_GUARD / abs(gamma[k]))
    if t_diff > d_lim:
        t_diff, clipped = d_lim, True
    elif t_diff < -d_lim:
        t_diff, clipped = -d_lim, True
    hi = 2.0 * tau_w * _ULP_GUARD - abs(t_diff)
    lo = -hi
    for k in range(2):  # alpha_k S within [-U_k - gamma_k D, U_k - gamma_k D]
        if alpha[k] != 0.0:
            u = u_max[k] * _ULP_GUARD
            e1 = (-u - gamma[k] * t_diff) / alpha[k]
            e2 = (u - gamma[k] * t_diff) / alpha[k]
            lo = max(lo, min(e1, e2))
            hi = min(hi, max(e1, e2))
    if t_sum > hi:
        t_sum, clipped = hi, True
    elif t_sum < lo:
        t_sum, clipped = lo, True
    return t_sum, t_diff, clipped


@njit_hot
def _actuate_kernel(f_desired: np.ndarray, f_max: np.ndarray, qpos: np.ndarray,
                    qvel: np.ndarray, qadr: np.ndarray, dadr: np.ndarray, axle: np.ndarray,
                    mass: np.ndarray, m_v: np.ndarray, i_p: np.ndarray, m_c: np.ndarray,
                    r: np.ndarray, b: np.ndarray, d: np.ndarray, tau_w: np.ndarray,
                    act: np.ndarray, minv: np.ndarray, alpha: np.ndarray, gamma: np.ndarray,
                    u_max: np.ndarray, ctrl: np.ndarray, f_out: np.ndarray,
                    saturated: np.ndarray, wheel_gain: np.ndarray) -> None:
    """Look-ahead feedback linearization with differential-first clipping, per rover;
    ``wheel_gain`` (n, 2): per (right, left) wheel 1 alive, 0 dead (docs/faults.md)."""
    for i in range(qadr.shape[0]):
        _, _, pvx, pvy, psi, w = _axle(qpos, qvel, qadr[i], dadr[i], axle[i, 0], axle[i, 1])
        c, s = math.cos(psi), math.sin(psi)
        v = pvx * c + pvy * s  # forward speed of the axle midpoint P
        # F = sat{|F_d|, F_max} u   (Eqs. 9-10)
        fx, fy = f_desired[i, 0], f_desired[i, 1]
        norm = math.hypot(fx, fy)
        sat = norm >= f_max[i]
        if norm > 0.0:
            scale = min(1.0, f_max[i] * _ULP_GUARD / norm)
            fx, fy = fx * scale, fy * scale
        a_s = (fx * c + fy * s) / mass[i]  # desired acceleration of p along s and n
        a_n = (-fx * s + fy * c) / mass[i]
        vdot = a_s + d[i] * w * w
        wdot = (a_n - v * w) / d[i]
        t_sum = r[i] * (m_v[i] * vdot - m_c[i] * w * w)
        t_diff = r[i] / b[i] * (i_p[i] * wdot + m_c[i] * v * w)
        t_sum, t_diff, clipped = _clip_sd(t_sum, t_diff, tau_w[i], alpha[i], gamma[i], u_max[i])
        tau_r, tau_l = 0.5 * (t_sum + t_diff), 0.5 * (t_sum - t_diff)
        g_r, g_l = wheel_gain[i, 0], wheel_gain[i, 1]
        if g_r != 1.0 or g_l != 1.0:  # a dead wheel delivers nothing: saturated if that
            withheld = math.hypot(tau_r * (1.0 - g_r), tau_l * (1.0 - g_l))  # withholds
            clipped = clipped or withheld > DEAD_SAT_FRACTION * tau_w[i]  # more than 1 %
            tau_r, tau_l = tau_r * g_r, tau_l * g_l
            t_sum, t_diff = tau_r + tau_l, tau_r - tau_l
        ctrl[act[i, 0]] = minv[i, 0, 0] * tau_r + minv[i, 0, 1] * tau_l  # ctrl = A^-1 tau
        ctrl[act[i, 1]] = minv[i, 1, 0] * tau_r + minv[i, 1, 1] * tau_l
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


@njit_hot
def _terrain_kernel(mu: np.ndarray, beta: np.ndarray, m_g: np.ndarray, r: np.ndarray,
                    dofs: np.ndarray, base_friction: np.ndarray, base_damping: np.ndarray,
                    frictionloss: np.ndarray, damping: np.ndarray) -> None:
    """Rolling resistance and viscous drag at each wheel hinge from the zone under it."""
    for i in range(mu.shape[0]):
        for w in range(2):
            j = dofs[i, w]
            # mu m g r / 2   (Coulomb, Eq. 12)
            frictionloss[j] = base_friction[i, w] + 0.5 * mu[i, w] * m_g[i] * r[i]
            damping[j] = base_damping[i, w] + 0.5 * beta[i, w] * m_g[i] * r[i] * r[i]  # (Eq. 13)
