"""Followers' direct adaptive law (Eq. 38) and estimators (Eqs. 45-48), over F followers.

Estimates are kept as an (F, 4, 2) array ``theta``: index 0 mu_hat_n, 1 mu_hat_0n,
2 beta_hat_n, 3 beta_hat_0n; last axis the inertial direction j = X, Y (Eq. 40).

The paper's lateral-force terms (omega_0 v_0 n_0 - omega_n v_n n_n in Eq. 38)
are dropped together with the plant's lateral force (Eq. 15): see docs/physics.md.
"""

from __future__ import annotations

import numpy as np

MU_N, MU_0N, BETA_N, BETA_0N = 0, 1, 2, 3


def tracking_errors(r0: np.ndarray, v0: np.ndarray, rn: np.ndarray, vn: np.ndarray,
                    q: np.ndarray, q_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """e_n and e_n-dot, (F, 2) each (m, m/s)."""
    e = r0 - rn + q  # e_n = r_0 - r_n + q_n   (Eq. 32)
    e_dot = v0 - vn + q_dot  # e_n_dot = v_0 - v_n + q_n_dot   (Eq. 33)
    return e, e_dot


def follower_adaptive(
    f0: np.ndarray,
    s0: np.ndarray,
    v0: np.ndarray,
    sn: np.ndarray,
    vn: np.ndarray,
    e: np.ndarray,
    e_dot: np.ndarray,
    q_dd: np.ndarray,
    theta: np.ndarray,
    k: np.ndarray,
    c: np.ndarray,
    g: float,
) -> np.ndarray:
    """Desired control force per unit mass f_nd (F, 2), in N/kg (Eq. 38, lateral terms dropped).

    Args:
        f0: (F, 2) leader's force per unit mass after saturation, as received.
        s0, v0: (F, 2) leader's heading vector and velocity, as received.
        sn, vn: (F, 2) follower's own heading vector and velocity.
        e, e_dot: (F, 2) tracking errors (Eqs. 32-33).
        q_dd: (F, 2) second derivative of the separation vector.
        theta: (F, 4, 2) estimates (see module doc).
        k, c: (F,) gains k_n (1/s^2), c_n (1/s).
        g: gravity (m/s^2).
    """
    # (M_n s_n - M_0n s_0 + B_n v_n - B_0n v_0) g, with diagonal estimate matrices   (Eq. 40)
    friction = (theta[:, MU_N] * sn - theta[:, MU_0N] * s0
                + theta[:, BETA_N] * vn - theta[:, BETA_0N] * v0) * g
    # f_nd = f_0 + friction + q_dd + c_n e_dot + k_n e   (Eq. 38)
    return f0 + friction + q_dd + c[:, None] * e_dot + k[:, None] * e


def estimator_rates(e: np.ndarray, e_dot: np.ndarray, p: np.ndarray, s0: np.ndarray,
                    v0: np.ndarray, sn: np.ndarray, vn: np.ndarray) -> np.ndarray:
    """theta_dot (F, 4, 2) from Eqs. 45-48 (leader arrays (1, 2) broadcast)."""
    sigma = e_dot + p[:, None] * e  # [e_dot_nj + p_n e_nj]
    rates = np.empty((e.shape[0], 4, 2))
    np.multiply(sigma, sn, out=rates[:, MU_N])  # mu_hat_nj_dot = sigma_j (cos, sin psi_n)_j  (Eq. 45)
    np.multiply(sigma, s0, out=rates[:, MU_0N])  # mu_hat_0nj_dot = -sigma_j (cos, sin psi_0)_j (Eq. 46)
    np.multiply(sigma, vn, out=rates[:, BETA_N])  # beta_hat_nj_dot = sigma_j v_nj   (Eq. 47)
    np.multiply(sigma, v0, out=rates[:, BETA_0N])  # beta_hat_0nj_dot = -sigma_j v_0j   (Eq. 48)
    rates[:, MU_0N::2] *= -1.0  # the minus signs of Eqs. 46 and 48
    return rates


def estimators(theta: np.ndarray, rates: np.ndarray, frozen: np.ndarray, dt: float) -> np.ndarray:
    """Euler step of the estimates; halted where ``frozen`` (F,) (saturated, Sec. VI.A).

    Frozen estimates are returned bit-identical (their increment is exactly 0).
    """
    step = rates * (dt * ~frozen)[:, None, None]
    return theta + step


def lyapunov(e: np.ndarray, e_dot: np.ndarray, theta: np.ndarray, mu_n: np.ndarray,
             mu_0: np.ndarray, beta_n: np.ndarray, beta_0: np.ndarray, k: np.ndarray,
             c: np.ndarray, p: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray]:
    """V_n (Eqs. 54-55) from the true terrain, and its analytic rate (Eq. 59), both (F,).

    Args:
        mu_n, beta_n: (F,) true coefficients under each follower.
        mu_0, beta_0: (F,) (or (1,)) true coefficients under its leader.
    """
    ee = (e * e).sum(axis=1)
    dd = (e_dot * e_dot).sum(axis=1)
    ed = (e * e_dot).sum(axis=1)
    # sum_j 0.5 E_j^T Gamma E_j, Gamma = [[k + p c, p], [p, 1]]   (Eqs. 53-55)
    quad = 0.5 * ((k + p * c) * ee + 2.0 * p * ed + dd)
    # M_tilde = mu I - M_hat, ... (Eqs. 41-44): squared estimate errors, both directions
    t = theta
    est = ((mu_n[:, None] - t[:, MU_N]) ** 2 + (mu_0[:, None] - t[:, MU_0N]) ** 2
           + (beta_n[:, None] - t[:, BETA_N]) ** 2 + (beta_0[:, None] - t[:, BETA_0N]) ** 2)
    v = quad + 0.5 * g * est.sum(axis=1)
    # V_dot = -(c - p)|e_dot|^2 - k p |e|^2   (Eq. 59)
    v_dot = -(c - p) * dd - k * p * ee
    return v, v_dot


def formation_error(e: np.ndarray, fleet_of: np.ndarray, size_m: np.ndarray) -> np.ndarray:
    """e_formation = sum_n |e_n| / L per fleet (Eqs. 36-37), a fraction.

    Args:
        e: (F, 2) follower errors; fleet_of: (F,) fleet index; size_m: (K,) L = max Q_n.
    """
    total = np.bincount(fleet_of, weights=np.hypot(e[:, 0], e[:, 1]), minlength=size_m.size)
    return total / size_m
