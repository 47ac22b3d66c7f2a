"""Leader PI velocity controller (paper Sec. IV.A, Eqs. 26-30), over L leaders."""

from __future__ import annotations

import numpy as np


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
    # v_0d = v_0d s_0d,  s_0d = (cos psi_0d, sin psi_0d)   (Eqs. 26-27)
    err = np.empty_like(v0)
    np.multiply(v0d, np.cos(psi0d), out=err[:, 0])
    np.multiply(v0d, np.sin(psi0d), out=err[:, 1])
    err -= v0
    integral_new = integral + err * dt
    # f_0d = k_P (v_0d - v_0) + k_I int (v_0d - v_0) dt   (Eq. 29)
    f0d = k_p[:, None] * err + k_i[:, None] * integral_new
    norm = np.hypot(f0d[:, 0], f0d[:, 1])
    saturated = norm >= f_max_per_kg  # sat{m_0 f_0d, F_0^max}   (Eq. 30)
    if saturated.max():
        # anti-windup (conditional integration): hold the integral where the error
        # pushes the output further out of the disc, and recompute the output
        winding = saturated & ((f0d * err).sum(axis=1) > 0.0)
        integral_new[winding] = integral[winding]
        f0d = k_p[:, None] * err + k_i[:, None] * integral_new
    return f0d, integral_new, saturated
