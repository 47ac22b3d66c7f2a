"""The per-fleet compiled pieces of a control step: the leader's PI and its sensing of its
own motion, the followers' law from a received leader message, the convoy separation.

The mission loop (rover_mj.fleet_loop) calls them on each fleet's rows; the laws they
call live in rover_mj.laws (no mujoco here either).
"""

from __future__ import annotations

import math

import numpy as np

from .formations import _path_point
from .laws._jit import njit, njit_hot, njit_inline
from .laws.follower import (
    estimator_rates_into,
    follower_adaptive_into,
    lyapunov_into,
    tracking_errors_into,
)
from .laws.leader import leader_pi_row
from .laws.planar import norm2
from .laws.saturation import saturate_row
from .rovers.point_mass_kernels import REVERSE_HOLD_SPEED_M_S

#: below this speed the leader's turn rate f0.n0 / v0 is computed with v0 = this (m/s)
OMEGA_SPEED_GUARD_M_S = 0.05
#: a rover at most this fast is at rest: its friction is stiction, not Eq. 12's sliding
#: Coulomb term (the point mass's stiction law stops it at exactly 0) (m/s)
REST_SPEED_M_S = 1e-3
#: the commanded speed factor follows the regulator's lambda down at most this fast (1/s)
LAMBDA_DROP_PER_S = 2.0


@njit_inline
def leader_kernel(v_cmd: float, w_cmd: float, psi_cmd: float, v0: np.ndarray, psi0: float,
                   integral: np.ndarray, k_p: np.ndarray, k_i: np.ndarray,
                   f_max_per_kg: np.ndarray, dt: float, sense: np.ndarray,
                   f0d_out: np.ndarray, f0_out: np.ndarray, a0_out: np.ndarray,
                   yaw_rate: float, omega_filter_s: float = 0.0) -> bool:
    """Leader PI (Eqs. 26-30) and the leader's sensing of its own motion.

    Writes f_0d and f_0 (after saturation) per unit mass and the measured
    acceleration a_0 (backward difference) into (1, 2) outputs, the integral in
    place, and ``sense`` = [omega_0, omega_0_dot, v0x_prev, v0y_prev, at_rest]; returns
    whether the PI output is saturated.

    At rest (commanded v_0d = omega_0d = 0 and |v_0| <= REST_SPEED_M_S) the leader holds
    by stiction without a force: the PI's integral is released, f_0 = 0, and it senses
    omega_0 = omega_0_dot = 0 (docs/coordination.md, "A leader at rest").
    """
    a0_out[0, 0] = (v0[0, 0] - sense[2]) / dt
    a0_out[0, 1] = (v0[0, 1] - sense[3]) / dt
    sense[2], sense[3] = v0[0, 0], v0[0, 1]
    at_rest = (v_cmd == 0.0 and w_cmd == 0.0
               and norm2(v0[0, 0], v0[0, 1]) <= REST_SPEED_M_S)
    sense[4] = 1.0 if at_rest else 0.0
    if at_rest:
        integral[0, 0] = integral[0, 1] = 0.0  # released: stiction holds the rover
        f0d_out[0, 0] = f0d_out[0, 1] = f0_out[0, 0] = f0_out[0, 1] = 0.0
        sense[0] = sense[1] = 0.0  # omega_0 = omega_0_dot = 0: a rover at rest does not turn
        return False
    fx, fy, ix, iy, sat = leader_pi_row(v_cmd, psi_cmd, v0[0, 0], v0[0, 1], integral[0, 0],
                                        integral[0, 1], k_p[0], k_i[0], f_max_per_kg[0], dt)
    integral[0, 0], integral[0, 1] = ix, iy
    f0d_out[0, 0], f0d_out[0, 1] = fx, fy
    # F_0 = sat{m f_0d, F_0^max} u_0   (Eq. 30)
    f0_out[0, 0], f0_out[0, 1], _ = saturate_row(fx, fy, f_max_per_kg[0])
    speed = max(norm2(v0[0, 0], v0[0, 1]), OMEGA_SPEED_GUARD_M_S)
    # omega_0 = f_0 . n_0 / v_0: lateral acceleration over speed (lateral force dropped)
    omega0 = (-f0_out[0, 0] * math.sin(psi0) + f0_out[0, 1] * math.cos(psi0)) / speed
    if not math.isnan(yaw_rate):
        # a rover whose heading is a body's (wheeled): its measured yaw rate (a gyro) is
        # d psi_0 / dt exactly; the formula above assumes the heading is the velocity's
        omega0 = yaw_rate
    if omega_filter_s > 0.0:
        # a first-order filter (time constant tau, backward Euler) on a noisy omega_0 before
        # it is differentiated (docs/sensing.md, "Limits"); 0 = the paper's raw omega_0
        omega0 = sense[0] + dt / (omega_filter_s + dt) * (omega0 - sense[0])
    sense[1] = (omega0 - sense[0]) / dt  # omega_0_dot: backward difference
    sense[0] = omega0
    return sat


@njit_inline
def follower_kernel(r0: np.ndarray, v0: np.ndarray, f0: np.ndarray, psi0: np.ndarray,
                     rest0: bool, a0: np.ndarray, q: np.ndarray, q_d: np.ndarray, q_dd: np.ndarray,
                     rn: np.ndarray, vn: np.ndarray, psin: np.ndarray, theta: np.ndarray,
                     k: np.ndarray, c: np.ndarray, p: np.ndarray, g: float,
                     mu_n: np.ndarray, mu_0: np.ndarray, beta_n: np.ndarray, beta_0: np.ndarray,
                     f_nd_out: np.ndarray, e_out: np.ndarray, e_dot_out: np.ndarray,
                     v_out: np.ndarray, v_dot_out: np.ndarray, rates_out: np.ndarray,
                     e_norm_out: np.ndarray, scratch: np.ndarray) -> float:
    """Followers' law (Eq. 38) from a received leader message and their own sensing.

    Writes f_nd (F, 2, per unit mass), e, e_dot, V, V_dot and the estimator rates
    (Eqs. 45-48, applied after the step once saturation is known), and |e_n| into
    ``e_norm_out`` (F,); returns the formation error sum_n |e_n| (not yet divided by L,
    Eq. 36). ``scratch``: (>= F + 2, 2) work space (the heading vectors).

    ``rest0``: the message says the leader is at rest (leader_kernel). Its acceleration is
    then known, a_0 (``a0``, (1, 2)), and is the feed-forward in place of
    f_0 - (M_0n s_0 + B_0n v_0) g: the leader's friction is stiction, which Eq. 12 does not
    model, so its regressors are 0 and mu_hat_0n, beta_hat_0n hold (docs/coordination.md).
    """
    e, e_dot = e_out, e_dot_out
    tracking_errors_into(r0, v0, rn, vn, q, q_d, e, e_dot)
    s0, sn = scratch[:1], scratch[2:rn.shape[0] + 2]  # heading vectors (cos, sin psi)
    v0_reg = v0  # the leader's viscous regressor (Eq. 48)
    if rest0:
        f0 = a0  # the leader's acceleration, known at rest
        s0[0, 0] = s0[0, 1] = 0.0
        v0_reg = scratch[1:2]
        v0_reg[0, 0] = v0_reg[0, 1] = 0.0
    else:
        s0[0, 0], s0[0, 1] = math.cos(psi0[0]), math.sin(psi0[0])
    for f in range(sn.shape[0]):
        sn[f, 0], sn[f, 1] = math.cos(psin[f]), math.sin(psin[f])
    follower_adaptive_into(f0, s0, v0_reg, sn, vn, e, e_dot, q_dd, theta, k, c, g, f_nd_out)
    estimator_rates_into(e, e_dot, p, s0, v0_reg, sn, vn, rates_out)
    lyapunov_into(e, e_dot, theta, mu_n, mu_0, beta_n, beta_0, k, c, p, g, v_out, v_dot_out)
    total = 0.0
    for f in range(e.shape[0]):
        e_norm_out[f] = norm2(e[f, 0], e[f, 1])  # |e_n|
        total += e_norm_out[f]
    return total


@njit_hot
def travel_heading(v0x: float, v0y: float, psi0: float) -> float:
    """The direction the leader's tracked point travels (rad): atan2(v_0) above
    REVERSE_HOLD_SPEED_M_S, else its heading psi0. A convoy's path is the path of that point,
    so its tangent is this, not the chassis heading: a wheeled rover's look-ahead point
    p = P + d s moves at atan(d omega / v) off the chassis heading in a turn (4 deg in the
    paper mission's 4 m convoy turn). For a point mass the two are the same number: its
    heading is atan2(v) above that speed (Eq. 5, rover_mj.rovers.point_mass_kernels)."""
    if norm2(v0x, v0y) > REVERSE_HOLD_SPEED_M_S:
        return math.atan2(v0y, v0x)
    return psi0


@njit
def convoy_kernel(s: np.ndarray, xy: np.ndarray, psi: np.ndarray, r0: np.ndarray,
                  v0: np.ndarray, a0: np.ndarray, psi0: float, q_s: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convoy separation q, q_dot, q_ddot (F, 2): the tailgate point at arc distance Q_n
    behind the leader on its travelled path (recorded in ``s``, ``xy``, ``psi``)."""
    nf = q_s.shape[0]
    q, q_d, q_dd = np.empty((nf, 2)), np.empty((nf, 2)), np.empty((nf, 2))
    pos, hk = np.empty((nf, 2)), np.empty((nf, 2))
    convoy_into(s, xy, psi, r0, v0, a0, psi0, q_s, q, q_d, q_dd, pos, hk)
    return q, q_d, q_dd


@njit_hot
def convoy_into(s: np.ndarray, xy: np.ndarray, psi: np.ndarray, r0: np.ndarray,
                v0: np.ndarray, a0: np.ndarray, psi0: float, q_s: np.ndarray, q: np.ndarray,
                q_d: np.ndarray, q_dd: np.ndarray, pos: np.ndarray, hk: np.ndarray) -> None:
    """:func:`convoy_kernel` into ``q``, ``q_d``, ``q_dd`` (F, 2); ``pos``, ``hk`` (F, 2)
    are work space (the path points, their heading and curvature)."""
    n = s.shape[0] - 1
    head_arc = s[n] + norm2(r0[0, 0] - xy[n, 0], r0[0, 1] - xy[n, 1])
    head, kappa = hk[:, 0], hk[:, 1]
    nf = q_s.shape[0]
    for f in range(nf):
        _path_point(s, xy, psi, head_arc - q_s[f], 0.05, pos, head, kappa, f)
    speed = norm2(v0[0, 0], v0[0, 1])
    s0x, s0y = math.cos(psi0), math.sin(psi0)
    a_s = a0[0, 0] * s0x + a0[0, 1] * s0y  # the leader's acceleration along its heading
    for f in range(nf):
        tx, ty = math.cos(head[f]), math.sin(head[f])
        c = kappa[f] * speed * speed
        q[f, 0], q[f, 1] = pos[f, 0] - r0[0, 0], pos[f, 1] - r0[0, 1]
        # v_nd: along the path at the leader's path speed
        q_d[f, 0], q_d[f, 1] = speed * tx - v0[0, 0], speed * ty - v0[0, 1]
        # a_nd = v0_dot t + kappa v0^2 n (the path's curvature in the feed-forward)
        q_dd[f, 0] = a_s * tx + c * -ty - a0[0, 0]
        q_dd[f, 1] = a_s * ty + c * tx - a0[0, 1]


@njit_inline
def true_error_sum(r0: np.ndarray, psi0: float, rn: np.ndarray, q_n: np.ndarray,
                   q_s: np.ndarray, convoy: bool, s: np.ndarray, xy: np.ndarray,
                   psi: np.ndarray, pos: np.ndarray, hk: np.ndarray) -> float:
    """sum_n |r_0 - r_n + q_n| on true positions (Eq. 36 before dividing by L, m).

    ``r0`` (2,), ``psi0``: the leader's true position and heading; ``rn`` (F, 2) the
    followers'. Rigid formations: q_n = -Q_N n_0 - Q_S s_0 (Eq. 23) for the slots in force
    (``q_n``, ``q_s``, (F,)). A convoy (``convoy``): the point Q_S (``q_s``) behind the
    leader's true position along its recorded path (``s``, ``xy``, ``psi``; rover_mj.formations).
    ``pos``, ``hk`` (F, 2): work space.
    """
    total = 0.0
    nf = rn.shape[0]
    if convoy:
        n = s.shape[0] - 1
        head_arc = s[n] + norm2(r0[0] - xy[n, 0], r0[1] - xy[n, 1])
        for f in range(nf):
            _path_point(s, xy, psi, head_arc - q_s[f], 0.05, pos, hk[:, 0], hk[:, 1], f)
            total += norm2(pos[f, 0] - rn[f, 0], pos[f, 1] - rn[f, 1])
        return total
    c, sn = math.cos(psi0), math.sin(psi0)
    for f in range(nf):
        # e_n = r_0 - r_n + q_n,  q_n = -Q_N n_0 - Q_S s_0   (Eqs. 23, 32)
        ex = r0[0] - rn[f, 0] + q_n[f] * sn - q_s[f] * c
        ey = r0[1] - rn[f, 1] - q_n[f] * c - q_s[f] * sn
        total += norm2(ex, ey)
    return total
