"""The plant's step as one compiled call: what :meth:`rover_mj.plant.Plant.step` does, in
numba, with ``mj_step2``/``mj_step1`` called by address (rover_mj.cabi).

The compiled mission loop (rover_mj.fleet_loop) calls :func:`physics_step` between the
controllers' halves of a control step, so a run goes on for many steps without Python.
It reads and writes MjData only through the views and addresses the plant handed over
(:meth:`rover_mj.plant.Plant.kernel`): the plant stays the one place that owns MuJoCo
state, and this module imports no mujoco.

The order is Plant.step's, operation for operation (the same kernels, the same rounding):
actuate (norm saturation, Eqs. 9-10) and terrain forces (Eqs. 12-13) per group, mj_step2,
the stiction snap, mj_step1, then the read: planar state, speed, the zone map's lookup at
each rover (and a batch's per-fleet friction table), and which rovers touch an obstacle.
"""

from __future__ import annotations

import numpy as np

from .cabi import call_mj, load_f64, load_i32, load_i64
from .elevation import elevation_kernel, grade_kernel, normal_load_kernel
from .laws._jit import njit_hot, njit_inline
from .laws.planar import norm2
from .laws.saturation import dead_axes_row, saturate_row
from .rovers.point_mass_kernels import read_kernel, snap_kernel, terrain_kernel
from .rovers.wheeled_kernels import (
    _actuate_kernel,
    _probe_kernel,
    _read_kernel,
    _yaw_rate_kernel,
)
from .rovers.wheeled_kernels import _terrain_kernel as _wheel_terrain_kernel
from .terrain import _lookup_kernel

#: RoverGroup.kernel_kind of the point-mass adapter and of the wheeled group
KIND_POINT_MASS, KIND_WHEELED = 1, 2
#: indices into the ABI array (rover_mj.mjc)
_STEP1, _STEP2, _MODEL, _DATA, _OFF_TIME, _OFF_NCON, _OFF_CONTACT = 0, 1, 2, 3, 4, 5, 6
_STRIDE, _OFF_G1, _OFF_G2 = 7, 8, 9
_OFF_WARNING, _WARNING_STRIDE, _N_WARNING = 10, 11, 12


@njit_hot
def data_time(abi: np.ndarray) -> float:
    """mjData.time (s)."""
    return load_f64(abi[_DATA] + abi[_OFF_TIME])


@njit_hot
def warning_count(abi: np.ndarray) -> int:
    """MuJoCo's warnings so far, all kinds (mjData.warning[].number summed)."""
    d = abi[_DATA]
    total = 0
    for i in range(abi[_N_WARNING]):
        total += load_i32(d + abi[_OFF_WARNING] + i * abi[_WARNING_STRIDE])
    return total


@njit_hot
def obstacle_contacts(abi: np.ndarray, geom_rover: np.ndarray, geom_obstacle: np.ndarray,
                      now: np.ndarray) -> bool:
    """Which rovers touch an obstacle now, into ``now`` (N,) (Plant.contacts); returns
    whether any contact of any kind exists."""
    d = abi[_DATA]
    ncon = load_i32(d + abi[_OFF_NCON])
    now[:] = False
    if ncon == 0:
        return False
    ptr, stride = load_i64(d + abi[_OFF_CONTACT]), abi[_STRIDE]
    for c in range(ncon):
        g1 = load_i32(ptr + c * stride + abi[_OFF_G1])
        g2 = load_i32(ptr + c * stride + abi[_OFF_G2])
        if geom_obstacle[g2] and geom_rover[g1] >= 0:
            now[geom_rover[g1]] = True
        if geom_obstacle[g1] and geom_rover[g2] >= 0:
            now[geom_rover[g2]] = True
    return True


@njit_hot
def _point_mass_actuate(idx: np.ndarray, pm: tuple, f_desired: np.ndarray, mu: np.ndarray,
                        beta: np.ndarray, f_applied: np.ndarray, saturated: np.ndarray,
                        g_mu: np.ndarray, g_beta: np.ndarray, grade: np.ndarray,
                        cos_t: np.ndarray, graded: bool) -> None:
    """PointMassGroup.actuate, .set_grade (``graded``: the map has elevation; ``grade``,
    ``cos_t`` per plant rover) then .apply_terrain."""
    (offset, qpos, qvel, ctrl, qfrc, heading, m_g, m_eff, fmax, stop, f_terrain, dt, gain,
     slope_g, cos_g) = pm
    for g in range(idx.shape[0]):
        i = idx[g]
        # F = sat{|F_d|, F_max} u   (Eqs. 9-10)
        fx, fy, sat = saturate_row(f_desired[i, 0], f_desired[i, 1], fmax[g])
        # ... through its actuators, one of which may be dead (docs/faults.md)
        fx, fy, sat = dead_axes_row(fx, fy, gain[g, 0], gain[g, 1], fmax[g], sat)
        f_applied[i, 0], f_applied[i, 1], saturated[i] = fx, fy, sat
        ctrl[g, 0], ctrl[g, 1] = fx, fy
        g_mu[g], g_beta[g] = mu[i], beta[i]
        if graded:
            slope_g[g, 0], slope_g[g, 1], cos_g[g] = grade[i, 0], grade[i, 1], cos_t[i]
    terrain_kernel(g_mu, g_beta, m_g, m_eff, dt, ctrl, qvel, qfrc, f_terrain, stop, slope_g,
                   cos_g)


@njit_hot
def _point_mass_read(idx: np.ndarray, pm: tuple, xy: np.ndarray, v: np.ndarray,
                     heading_out: np.ndarray, g_xy: np.ndarray, g_v: np.ndarray,
                     g_h: np.ndarray) -> None:
    """PointMassGroup.read_state into the plant's (N, ...) arrays."""
    offset, qpos, qvel, heading = pm[0], pm[1], pm[2], pm[5]
    read_kernel(offset, qpos, qvel, heading, g_xy, g_v, g_h)
    for g in range(idx.shape[0]):
        i = idx[g]
        xy[i, 0], xy[i, 1] = g_xy[g, 0], g_xy[g, 1]
        v[i, 0], v[i, 1] = g_v[g, 0], g_v[g, 1]
        heading_out[i] = g_h[g]


@njit_hot
def _wheeled_actuate(idx: np.ndarray, wh: tuple, probe: tuple, f_desired: np.ndarray,
                     f_applied: np.ndarray, saturated: np.ndarray, zones: tuple,
                     tables: tuple, elev: tuple) -> None:
    """WheeledGroup.actuate, then the terrain under each wheel (Plant.step's probes) and
    WheeledGroup.apply_terrain."""
    (qpos, qvel, qadr, dadr, axle, d, b, fmax, mass, m_v, i_p, m_c, r, tau_w, act, minv, alpha,
     gamma, u_max, ctrl, sat_g, m_g, dofs, base_friction, base_damping, frictionloss, damping,
     wz, wheel_gain) = wh
    pxy, pmu, pbeta, pzone, pfleet, g_fd, g_fo, ph, pgrad = probe
    for g in range(idx.shape[0]):
        g_fd[g, 0], g_fd[g, 1] = f_desired[idx[g], 0], f_desired[idx[g], 1]
    _actuate_kernel(g_fd, fmax, qpos, qvel, qadr, dadr, axle, mass, m_v, i_p, m_c, r, b, d,
                    tau_w, act, minv, alpha, gamma, u_max, ctrl, g_fo, sat_g, wheel_gain)
    for g in range(idx.shape[0]):
        i = idx[g]
        f_applied[i, 0], f_applied[i, 1], saturated[i] = g_fo[g, 0], g_fo[g, 1], sat_g[g]
    _probe_kernel(qpos, qvel, qadr, dadr, axle, b, pxy)
    shape, bbox, circle, edge_start, edges, mu_z, beta_z = zones
    k = pmu.shape[1]
    _lookup_kernel(pxy.reshape(-1, 2), shape, bbox, circle, edge_start, edges, mu_z, beta_z,
                   pmu.reshape(-1), pbeta.reshape(-1), pzone.reshape(-1))
    use, fleet, mu_tab, beta_tab = tables
    if use[0]:
        for g in range(idx.shape[0]):
            for w in range(k):
                pmu[g, w] = mu_tab[pfleet[g, w], pzone[g, w]]
                pbeta[g, w] = beta_tab[pfleet[g, w], pzone[g, w]]
    if elev[0][0]:  # on a map with elevation: under the normal load at each wheel
        normal_load_kernel(pxy.reshape(-1, 2), elev[1], elev[2], elev[3], pmu.reshape(-1),
                           pbeta.reshape(-1), ph, pgrad)
    _wheel_terrain_kernel(pmu, pbeta, m_g, r, dofs, base_friction, base_damping, frictionloss,
                          damping)


@njit_hot
def _wheeled_read(idx: np.ndarray, wh: tuple, xy: np.ndarray, v: np.ndarray,
                  heading: np.ndarray, yaw_rate: np.ndarray, g_xy: np.ndarray,
                  g_v: np.ndarray, g_h: np.ndarray) -> None:
    """WheeledGroup.read_state and .yaw_rate into the plant's (N, ...) arrays."""
    qpos, qvel, qadr, dadr, axle, d = wh[0], wh[1], wh[2], wh[3], wh[4], wh[5]
    wz = wh[27]
    _read_kernel(qpos, qvel, qadr, dadr, axle, d, g_xy, g_v, g_h)
    _yaw_rate_kernel(qpos, qvel, qadr, dadr, wz)
    for g in range(idx.shape[0]):
        i = idx[g]
        xy[i, 0], xy[i, 1] = g_xy[g, 0], g_xy[g, 1]
        v[i, 0], v[i, 1] = g_v[g, 0], g_v[g, 1]
        heading[i], yaw_rate[i] = g_h[g], wz[g]


@njit_inline
def physics_step(abi: np.ndarray, pm_idx: np.ndarray, pm: tuple, wh_idx: np.ndarray,
                 wh: tuple, probe: tuple, scratch: tuple, f_desired: np.ndarray, obs: tuple,
                 yaw_rate: np.ndarray, zones: tuple, tables: tuple, geoms: tuple,
                 elev: tuple) -> bool:
    """One Plant.step of a world whose groups all have compiled kernels (at most one
    point-mass group, ``pm``, and one wheeled group, ``wh``; either may be empty).

    ``obs`` = (xy, v, heading, speed, mu, beta, zone, f_applied, saturated), the plant's own
    (N, ...) arrays, updated in place, and ``yaw_rate`` (N,); ``zones`` the map's packed
    lookup arrays; ``tables`` = (use (1,) bool, fleet_of_rover (N,), mu (K, Z), beta (K, Z));
    ``geoms`` = (geom_rover, geom_obstacle, touching_now (N,)); ``elev`` = (on (1,) bool,
    ramps, grid, meta, z (N,), grad (N, 2), grade (N, 2), cos_t (N,)): the map's elevation
    (rover_mj.elevation) and the plant's arrays of it. Returns whether any contact exists.
    """
    on, ramps, grid, meta, z, grad, grade, cos_t = elev
    xy, v, heading, speed, mu, beta, zone, f_applied, saturated = obs
    g_mu, g_beta, g_xy, g_v, g_h, w_xy, w_v, w_h = scratch
    m, d = abi[_MODEL], abi[_DATA]
    if pm_idx.shape[0]:
        _point_mass_actuate(pm_idx, pm, f_desired, mu, beta, f_applied, saturated, g_mu, g_beta,
                            grade, cos_t, on[0])
    if wh_idx.shape[0]:
        _wheeled_actuate(wh_idx, wh, probe, f_desired, f_applied, saturated, zones, tables,
                         elev)
    call_mj(abi[_STEP2], m, d)
    if pm_idx.shape[0]:
        snap_kernel(pm[2], pm[9])  # exact stops of the stiction law
    call_mj(abi[_STEP1], m, d)
    if pm_idx.shape[0]:
        _point_mass_read(pm_idx, pm, xy, v, heading, g_xy, g_v, g_h)
    if wh_idx.shape[0]:
        _wheeled_read(wh_idx, wh, xy, v, heading, yaw_rate, w_xy, w_v, w_h)
    for i in range(xy.shape[0]):
        speed[i] = norm2(v[i, 0], v[i, 1])
    if on[0]:  # the ground's height and grade under each rover (Plant._read)
        elevation_kernel(xy, ramps, grid, meta, z, grad)
        grade_kernel(grad, grade, cos_t)
    shape, bbox, circle, edge_start, edges, mu_z, beta_z = zones
    _lookup_kernel(xy, shape, bbox, circle, edge_start, edges, mu_z, beta_z, mu, beta, zone)
    use, fleet, mu_tab, beta_tab = tables
    if use[0]:
        for i in range(xy.shape[0]):
            mu[i] = mu_tab[fleet[i], zone[i]]
            beta[i] = beta_tab[fleet[i], zone[i]]
    return obstacle_contacts(abi, geoms[0], geoms[1], geoms[2])
