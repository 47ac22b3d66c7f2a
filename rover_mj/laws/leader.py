"""Leader PI velocity controller (paper Sec. IV.A, Eqs. 26-30), over L leaders."""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit, njit_hot
from .planar import norm2


@njit
def leader_pi(
    v0d: np.ndarray,
    psi0d: np.ndarray,
    v0: np.ndarray,
    integral: np.ndarray,
    k_p: np.ndarray,
    k_i: np.ndarray,
    f_max_per_kg: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of the leader's PI law with vector anti-windup.

    Args:
        v0d: (L,) desired speed v_0d (m/s).
        psi0d: (L,) desired heading psi_0d (rad).
        v0: (L, 2) measured velocity v_0 (m/s).
        integral: (L, 2) integral of the velocity error (m), the controller state.
        k_p, k_i: (L,) gains k_P (1/s), k_I (1/s^2).
        f_max_per_kg: (L,) F_0^max / m_0 (N/kg).
        dt: step (s).

    Returns:
        (f0d, new_integral, saturated): desired force per unit mass (L, 2) before
        saturation, the updated integral, and (L,) True where |f0d| >= F_max/m.
        Conditional integration: while saturated, the integral is held whenever
        the error would push the output further out of the disc.
    """
    n = v0.shape[0]
    f0d = np.empty((n, 2))
    integral_new = np.empty((n, 2))
    saturated = np.empty(n, dtype=np.bool_)
    for i in range(n):
        fx, fy, ix, iy, sat = leader_pi_row(v0d[i], psi0d[i], v0[i, 0], v0[i, 1], integral[i, 0],
                                            integral[i, 1], k_p[i], k_i[i], f_max_per_kg[i], dt)
        f0d[i, 0], f0d[i, 1] = fx, fy
        integral_new[i, 0], integral_new[i, 1] = ix, iy
        saturated[i] = sat
    return f0d, integral_new, saturated


@njit_hot
def leader_pi_row(v0d: float, psi0d: float, v0x: float, v0y: float, ix0: float, iy0: float,
                  k_p: float, k_i: float, f_max_per_kg: float, dt: float
                  ) -> tuple[float, float, float, float, bool]:
    """:func:`leader_pi` for one leader, on scalars: (f0d_x, f0d_y, integral_x, integral_y,
    saturated) (no allocation: the fleet loop)."""
    # v_0d = v_0d s_0d,  s_0d = (cos psi_0d, sin psi_0d)   (Eqs. 26-27)
    ex = v0d * math.cos(psi0d) - v0x
    ey = v0d * math.sin(psi0d) - v0y
    ix = ix0 + ex * dt
    iy = iy0 + ey * dt
    # f_0d = k_P (v_0d - v_0) + k_I int (v_0d - v_0) dt   (Eq. 29)
    fx = k_p * ex + k_i * ix
    fy = k_p * ey + k_i * iy
    sat = norm2(fx, fy) >= f_max_per_kg  # sat{m_0 f_0d, F_0^max}   (Eq. 30)
    if sat and fx * ex + fy * ey > 0.0:
        # anti-windup (conditional integration): the error pushes the output further
        # out of the disc, so the integral is held and the output recomputed
        ix, iy = ix0, iy0
        fx = k_p * ex + k_i * ix
        fy = k_p * ey + k_i * iy
    return fx, fy, ix, iy, sat
